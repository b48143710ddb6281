"""The paper's two environments as Gymnasium envs (one task at a time).

- `HandoverAEnv` (architecture a, `dualarm/HandoverA-v0`): the final arm is
  fixed (`final_robot`), goals lie in M'_final - M'_m, actions are {L, R} x M'_m,
  and a rule makes the final move as soon as it would succeed. Reward 0 for
  the step that makes it, -1 otherwise.
- `HandoverBEnv` (architecture b, `dualarm/HandoverB-v0`): goals anywhere in
  M', actions {L, R} x M'_m plus the two final moves (last), reward
  10 / -C*|dtheta| / -1 / -25.

Every step is one move (or a refused request that moves nothing). `info`:
`outcome` ("" while running, then cr / crwa / wr / nf), `orientation_error`
(radians), `moves` (pick-and-places so far, the final one included),
`moved` and `action_mask`.

`noise=PROFILE` (a `NoiseProfile`, a file, or a name in assets/noise/) turns
on the stochastic mode: placements land off the grid point with a yaw error,
the next pick is where the block really lies, and the observation is a noisy
measurement, which every decision is made on: the action mask, architecture a's
rule, where the gripper goes. `info` then adds `block_xy` (m), the block's true
position. A block seen where no arm reaches it ends the episode (`nf`,
truncated), as the physics env ends it.

The Gymnasium conventions other libraries look for: `info["is_success"]`
(the episode ended with the block at the goal pose: outcome cr), the
`action_masks()` method (the mask of `info["action_mask"]`, for the current
state: sb3-contrib's MaskablePPO calls it through any wrapper), and
`render_mode`: "rgb_array" makes `render()` return a top view of the cell,
(480, 640, 3) uint8; "human" shows it in a window at every reset and step
and needs a display; None (the default) draws nothing.
"""

from __future__ import annotations

import os
import sys
from typing import TYPE_CHECKING, Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dualarm_sim.envs.core import ConfigSource, HandoverCore, Measurement, NoiseSource
from dualarm_sim.envs.tasks import sample_tasks
from dualarm_sim.errors import ActionError, DualarmError, ResetNeededError
from dualarm_sim.task import dynamics, noise
from dualarm_sim.task.workspace import Workspace

if TYPE_CHECKING:
    from dualarm_sim.envs.top_view import TopView, Window


RENDER_MODES = ("rgb_array", "human")


class TaskState(NamedTuple):
    pos: int  # index into M'
    theta: float
    arm: int  # last arm to move the block, dynamics.NO_ARM before the first move
    goal: int
    goal_theta: float
    goal_rel: float  # architecture a: theta_g^rel for the final arm (0 in b)
    offset: tuple[float, float] | None = None  # stochastic mode: the block's offset (m) from pos


def check_render_mode(mode: str | None) -> str | None:
    """`mode`, once it is one the envs render and, for "human", one this machine can show."""
    if mode is not None and mode not in RENDER_MODES:
        raise ValueError(f"unknown render_mode {mode!r}; choose one of {RENDER_MODES} or None")
    if mode == "human":
        why = _no_window()
        if why:
            raise DualarmError(
                f"render_mode='human' shows the cell in a window, and {why}; use "
                f"render_mode='rgb_array' and show or save the frames render() returns"
            )
    return mode


def _no_window() -> str | None:
    """Why no window can open here, or None."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "this machine has no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    import matplotlib
    from matplotlib.backends import BackendFilter, backend_registry

    backend = matplotlib.get_backend()  # resolves the automatic choice: Agg where no GUI toolkit is installed
    if backend.lower() not in backend_registry.list_builtin(BackendFilter.INTERACTIVE):
        return f"matplotlib's backend {backend!r} opens no windows"
    return None


class HandoverEnv(gym.Env):
    # A step is one pick-and-place: two a second is slow enough to follow each in a window.
    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 2}
    arch: str = ""

    def __init__(
        self,
        config: ConfigSource = None,
        encoding: str = "raw",
        max_steps: int | None = None,
        noise: NoiseSource = None,
        render_mode: str | None = None,
        **core_options: Any,
    ) -> None:
        self.render_mode = check_render_mode(render_mode)
        self.core = HandoverCore.build(config, self.arch, encoding, max_steps=max_steps, noise=noise, **core_options)
        self.observation_space = self.core.encoder.space()
        self.action_space = spaces.Discrete(self.core.n_actions)
        self._view: TopView | None = None  # made at the first frame
        self._window: Window | None = None
        self._done: bool | None = None  # None before the first reset
        self._seen: Measurement | None = None  # what the last observation was made of

    @property
    def workspace(self) -> Workspace:
        return self.core.ws

    @property
    def moves(self) -> int:
        """The moves made so far this episode (hand-overs and the final move)."""
        return self._moves

    @property
    def state(self) -> TaskState:
        """The true task state (what a planner or a recorder needs, whatever the encoding)."""
        offset = None if self._offset is None else (float(self._offset[0]), float(self._offset[1]))
        return TaskState(
            int(self._pos),
            float(self._theta),
            int(self._arm),
            int(self._goal),
            float(self._goal_theta),
            float(self._goal_rel),
            offset,
        )

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Draw a task, or take `options["task"]` (a one-element `Tasks`)."""
        super().reset(seed=seed)
        task = (options or {}).get("task")
        if task is None:
            task = sample_tasks(self.core.ws, self.arch, self.np_random, 1, self.core.final_arm)
        if len(task) != 1:
            raise ValueError(f"options['task'] must hold exactly one task, got {len(task)}")
        self.task = t = task
        self._pos, self._theta = t.start[0], t.theta[0]
        self._goal, self._goal_theta = t.goal[0], t.goal_theta[0]
        self._goal_rel = self.core.goal_rel(self._goal, self._goal_theta)
        self._arm, self._steps, self._moves, self._done = dynamics.NO_ARM, 0, 0, False
        self._offset = np.zeros(2) if self.core.stochastic else None
        self._draw = self._new_draw()
        if self._draw is not None:  # the stochastic mode: the start is looked at until seen within reach
            seen = self.core.measure(self._pos, self._theta, self._offset, self._draw)
            self._draw, _ = self.core.first_look(
                self._pos, self._theta, self._goal, self._offset, self._draw, seen, True, self._new_draw
            )
        self._begin()
        obs, info = self._observe(), self._info(dynamics.RUNNING, True)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _begin(self) -> None:
        """Set the episode's first state up beyond the task's numbers (the physics env places its block)."""

    def _new_draw(self) -> noise.Draw | None:
        return noise.draw(self.np_random) if self.core.stochastic else None

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._require_episode("step()")
        if self._done:
            raise ResetNeededError("step() called on a finished episode; call reset() first")
        tr, outcome, self._offset = self._transition(self._checked(action))
        self._pos, self._theta, self._arm = tr.pos, tr.theta, int(tr.arm)
        self._steps += 1
        self._moves += bool(tr.moved)
        terminated = bool(tr.terminated)
        obs = self._observe()
        stranded = bool(self.core.stranded(terminated, self.action_masks()))  # seen where no arm reaches
        truncated = not terminated and (self._steps >= self.core.rules.max_steps or outcome == dynamics.NF or stranded)
        outcome = dynamics.NF if truncated else outcome
        self._done = terminated or truncated
        info = self._info(outcome, bool(tr.moved))
        if self.render_mode == "human":
            self.render()
        return obs, float(tr.reward), terminated, truncated, info

    def _checked(self, action: Any) -> int:
        """`action` as an index, once the action space contains it (an int, a numpy integer, a 0-d array)."""
        if not self.action_space.contains(action):
            raise ActionError(
                f"action {action!r} is not in {type(self).__name__}'s action space: "
                f"one integer in [0, {self.action_space.n - 1}]"
            )
        return int(action)

    def _require_episode(self, what: str) -> None:
        if self._done is None:
            raise ResetNeededError(f"{what} called before reset(); call reset() first")

    def action_masks(self) -> np.ndarray:
        """Which actions the controller can ask for now (`info["action_mask"]`), from where it saw the block
        to the goal it aims at: the method sb3-contrib's masking calls."""
        self._require_episode("action_masks()")
        assert self._seen is not None  # every reset and step observes before it reports
        return self.core.seen_mask(self._pos, self.believed_goal()[0], self._seen).copy()

    def render(self) -> np.ndarray | None:
        """The cell seen from above, (H, W, 3) uint8, in "rgb_array" mode; "human" shows it instead."""
        if self.render_mode is None:
            return None
        frame = self._frame()
        if self.render_mode == "rgb_array":
            return frame
        if self._window is None:
            from dualarm_sim.envs.top_view import Window

            self._window = Window(self.spec.id if self.spec else type(self).__name__, self.metadata["render_fps"])
        self._window.show(frame)
        return None

    def _frame(self) -> np.ndarray:
        """The top view: the cell drawn, the block where it truly lies."""
        if self._view is None:
            from dualarm_sim.envs.top_view import TopView  # matplotlib loads only once an env renders

            self._view = TopView(self.core.ws, self.core.cell)
        ws = self.core.ws
        xy = ws.points[self._pos] if self._offset is None else ws.points[self._pos] + self._offset
        return self._view.draw(xy, self._theta, ws.points[self._goal], self._goal_theta)

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None

    def _transition(self, action: int) -> tuple[dynamics.Transition, int, np.ndarray | None]:
        """(transition, outcome code, the block's new offset) of one step, decided on the last observation's
        measurement; NF ends the episode early."""
        self._draw = self._new_draw()
        tr, offset = self.core.step(
            self._pos,
            self._theta,
            self._arm,
            self._goal,
            self._goal_theta,
            self._goal_rel,
            action,
            self._offset,
            self._draw,
            self._seen,
        )
        return tr, int(tr.outcome), offset

    def _observe(self) -> np.ndarray:
        self._seen = self.core.measure(self._pos, self._theta, self._offset, self._draw)
        return self.core.encode(self._pos, self._seen, self._arm, self._goal, self._goal_theta, self._goal_rel)

    def believed_goal(self) -> tuple[int, float, float]:
        """(goal, goal_theta, goal_rel) the controller aims at: the task's; the physics env's is what it read."""
        return int(self._goal), float(self._goal_theta), float(self._goal_rel)

    def measured(self) -> Measurement | None:
        """(xy, yaw, site) of the block as the last observation saw it (None before the first): without
        noise, the true pose and site None."""
        return self._seen

    def _info(self, outcome: int, moved: bool) -> dict:
        c = self.core
        info = {
            "outcome": dynamics.OUTCOMES[outcome],
            "orientation_error": float(
                c.orientation_error(self._pos, self._theta, self._goal_theta, self._goal_rel, self._offset)
            ),
            "moves": self._moves,
            "moved": moved,
            "action_mask": self.action_masks(),
            "is_success": outcome == dynamics.CR,
        }
        if self._offset is not None:
            info["block_xy"] = c.ws.points[self._pos] + self._offset
        return info


class HandoverAEnv(HandoverEnv):
    """Architecture a: final robot fixed; the final move is made by the rule on theta^rel (`final_margin`,
    rad: only where it would land that far inside the tolerance)."""

    arch = "a"

    def __init__(
        self,
        final_robot: str = "left",
        config: ConfigSource = None,
        encoding: str = "raw",
        max_steps: int | None = None,
        noise: NoiseSource = None,
        render_mode: str | None = None,
        final_margin: float = 0.0,
    ) -> None:
        super().__init__(
            config, encoding, max_steps, noise, render_mode, final_robot=final_robot, final_margin=final_margin
        )


class HandoverBEnv(HandoverEnv):
    """Architecture b: the policy learns the final move as well."""

    arch = "b"

    def __init__(
        self,
        config: ConfigSource = None,
        encoding: str = "raw",
        max_steps: int | None = None,
        orientation_cost: float | None = None,
        noise: NoiseSource = None,
        render_mode: str | None = None,
    ):
        super().__init__(config, encoding, max_steps, noise, render_mode, orientation_cost=orientation_cost)
