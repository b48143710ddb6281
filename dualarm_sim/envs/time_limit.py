"""How an episode Gymnasium's `TimeLimit` cut ended: `nf`, as the env's own step cap says.

`gym.make(id, max_episode_steps=N)` puts a `TimeLimit` around the env, which cuts the episode after N steps
without the env knowing it; every id's spec adds this wrapper outside it (Gymnasium applies a spec's
`additional_wrappers` after its time limit), so the step it cuts says `info["outcome"] == "nf"` too.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from dualarm_sim.task import dynamics


class TimeLimitOutcome(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """A truncated step whose outcome is still running ("") says nf: the episode did not finish."""

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if truncated and not terminated and info.get("outcome") == dynamics.OUTCOMES[dynamics.RUNNING]:
            info = {**info, "outcome": dynamics.OUTCOMES[dynamics.NF]}
        return obs, reward, terminated, truncated, info
