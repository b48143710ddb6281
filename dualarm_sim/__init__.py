"""dualarm: two AL5A arms handing a DUPLO block over to reach any pose.

Importing the package registers the Gymnasium envs under the `dualarm/` namespace.
It never imports torch, training, hardware or MuJoCo: the envs register by
entry-point string, and their modules load when one is made.
"""

import gymnasium as gym
from gymnasium.envs.registration import WrapperSpec

from dualarm_sim.config import CellConfig, load_config
from dualarm_sim.errors import ConfigError, DualarmError

__all__ = ["CellConfig", "ConfigError", "DualarmError", "load_config"]

# The spec's step cap is the default cell's (cell.toml task.max_steps), the cap each env already
# ends its episodes at itself (outcome nf); an env made with another cap needs max_episode_steps too.
_cap = load_config().task.max_steps
_time_limit_outcome = WrapperSpec("TimeLimitOutcome", "dualarm_sim.envs.time_limit:TimeLimitOutcome", {})
for _id, _entry in (
    ("dualarm/HandoverA-v0", "dualarm_sim.envs.handover:HandoverAEnv"),
    ("dualarm/HandoverB-v0", "dualarm_sim.envs.handover:HandoverBEnv"),
    ("dualarm/HandoverPhysicsA-v0", "dualarm_sim.envs.physics:HandoverPhysicsAEnv"),
    ("dualarm/HandoverPhysicsB-v0", "dualarm_sim.envs.physics:HandoverPhysicsBEnv"),
):
    # Outside gym.make's TimeLimit: a shorter max_episode_steps cuts an episode that says nf (envs.time_limit).
    gym.register(id=_id, entry_point=_entry, max_episode_steps=_cap, additional_wrappers=(_time_limit_outcome,))
