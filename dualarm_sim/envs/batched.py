"""N hand-over tasks stepped at once with numpy, for training throughput.

The same `HandoverCore` as the single env, on arrays. Finished tasks are
reset in the same step (Gymnasium's SAME_STEP autoreset): the returned
observation is the new task's first one, and `infos["final_obs"]` holds the
observation each task ended with (equal to the returned one for tasks that
go on); a task no action can leave (stochastic mode: the block was seen where no arm
reaches it) ends as `nf`, as in the single env. `infos` holds arrays: `outcome` (codes into `dynamics.OUTCOMES`),
`orientation_error` and `moves` (for finished tasks: of the episode that just
ended), `moved`, `action_mask` (N, n_actions) of the returned states, and
`final_action_mask` of the states each task ended the step in.

With `noise` the envs run in the stochastic mode (see `handover`); the draw
each step used is `last_draw`, so a recorder can replay the step exactly, and
`seen_draw` the one each task's current observation was measured with (the
step's, but for a fresh start looked at again: `HandoverCore.first_look`).
`calm_share` of the tasks (drawn as each starts) meet no noise at all: a policy
fine-tuned on noise alone never sees a block exactly on its grid point, which is
where a noise-free cell leaves it.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike

from dualarm_sim.envs.core import ConfigSource, HandoverCore, NoiseSource
from dualarm_sim.envs.tasks import Tasks, sample_tasks
from dualarm_sim.errors import ActionError
from dualarm_sim.task import dynamics, noise
from dualarm_sim.task.workspace import Workspace


class BatchedHandoverEnv(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        arch: str,
        num_envs: int,
        config: ConfigSource = None,
        encoding: str = "raw",
        final_robot: str | int | None = None,
        max_steps: int | None = None,
        orientation_cost: float | None = None,
        goal_at_start: bool = False,
        noise: NoiseSource = None,
        calm_share: float = 0.0,
        final_margin: float = 0.0,
    ) -> None:
        """`goal_at_start`: the paper's one-step pretraining env, where the goal is the start itself;
        `final_margin`: architecture a's rule's (rad, `HandoverAEnv`)."""
        if not 0.0 <= calm_share <= 1.0:
            raise ValueError(f"calm_share is a share of the tasks, in [0, 1]; got {calm_share}")
        self.goal_at_start, self.calm_share = goal_at_start, calm_share
        self.core = HandoverCore.build(
            config,
            arch,
            encoding,
            final_robot=final_robot,
            max_steps=max_steps,
            orientation_cost=orientation_cost,
            noise=noise,
            final_margin=final_margin,
        )
        self.arch = arch
        self.num_envs = int(num_envs)
        self.single_observation_space = self.core.encoder.space()
        self.single_action_space = spaces.Discrete(self.core.n_actions)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rng = np.random.default_rng()
        self._calm = np.zeros(self.num_envs, bool)  # the tasks meeting no noise (calm_share)

    @property
    def workspace(self) -> Workspace:
        return self.core.ws

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Draw N tasks from `seed`, or take `options["tasks"]` (a `Tasks` of length N)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        tasks = (options or {}).get("tasks")
        if tasks is None:
            tasks = self._draw(self.num_envs)
        if len(tasks) != self.num_envs:
            raise ValueError(f"options['tasks'] must hold {self.num_envs} tasks, got {len(tasks)}")
        self.tasks = Tasks(*(np.array(getattr(tasks, f)) for f in ("start", "theta", "goal", "goal_theta")))
        self._begin(np.ones(self.num_envs, dtype=bool))
        self.last_draw = self._new_draw()
        obs = self._observe(fresh=np.ones(self.num_envs, dtype=bool))
        return obs, self._infos(
            np.zeros(self.num_envs, np.int8),
            self._error(),
            self._moves.copy(),
            np.zeros(self.num_envs, bool),
            obs.copy(),
            self._mask(),
        )

    def _new_draw(self) -> noise.Draw | None:
        if not self.core.stochastic:
            return None
        d = noise.draw(self._rng, self.num_envs)
        return noise.calmed(d, self._calm) if self.calm_share else d

    def _draw(self, n: int) -> Tasks:
        tasks = sample_tasks(self.core.ws, self.arch, self._rng, n, self.core.final_arm)
        if self.goal_at_start:
            return Tasks(tasks.start, tasks.theta, tasks.start.copy(), tasks.theta.copy())
        return tasks

    def _begin(self, which: np.ndarray) -> None:
        """(Re)start the tasks in `which` from `self.tasks`."""
        t = self.tasks
        if self.calm_share and self.core.stochastic:  # drawn only where they count: other runs' streams stay
            calm = self._rng.random(self.num_envs) < self.calm_share
            self._calm = np.where(which, calm, self._calm)
        if which.all():
            self._pos, self._theta = t.start.copy(), t.theta.copy()
            self._arm = np.full(self.num_envs, dynamics.NO_ARM)
            self._steps = np.zeros(self.num_envs, np.int64)
            self._moves = np.zeros(self.num_envs, np.int64)
            self._offset = np.zeros((self.num_envs, 2)) if self.core.stochastic else None
        else:
            self._pos[which], self._theta[which] = t.start[which], t.theta[which]
            self._arm[which] = dynamics.NO_ARM
            self._steps[which] = 0
            self._moves[which] = 0
            if self._offset is not None:
                self._offset[which] = 0.0
        self._goal_rel = self.core.goal_rel(t.goal, t.goal_theta)

    def step(self, actions: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        c, t = self.core, self.tasks
        actions = np.asarray(actions)
        n = self.single_action_space.n
        if (
            actions.shape != (self.num_envs,)
            or actions.dtype.kind not in "iu"
            or not (0 <= actions).all()
            or (actions >= n).any()
        ):
            raise ActionError(
                f"actions must be {self.num_envs} integers in [0, {n - 1}], one an env; got "
                f"{np.array2string(actions, threshold=8)} ({actions.dtype}, shape {actions.shape})"
            )
        actions = actions.astype(np.int64, copy=False)
        self.last_draw = self._new_draw()
        tr, offset = c.step(
            self._pos,
            self._theta,
            self._arm,
            t.goal,
            t.goal_theta,
            self._goal_rel,
            actions,
            self._offset,
            self.last_draw,
            self._seen,
        )
        self._pos, self._theta, self._arm, self._offset = tr.pos, tr.theta, tr.arm, offset
        self._steps += 1
        self._moves += tr.moved
        terminated = tr.terminated
        final_obs = self._observe()
        final_mask = self._mask()
        truncated = ~terminated & (self._steps >= c.rules.max_steps) | c.stranded(terminated, final_mask)
        outcome = np.where(truncated, dynamics.NF, tr.outcome).astype(np.int8)
        error = self._error()
        moves = self._moves.copy()
        obs, mask = final_obs, final_mask
        done = terminated | truncated
        if done.any():
            fresh = self._draw(int(done.sum()))
            for f in ("start", "theta", "goal", "goal_theta"):
                getattr(t, f)[done] = getattr(fresh, f)
            self._begin(done)
            obs = self._observe(fresh=done)
            mask = self._mask()
        infos = self._infos(outcome, error, moves, tr.moved, final_obs, mask)
        infos["final_action_mask"] = final_mask
        return obs, tr.reward.astype(np.float32), terminated, truncated, infos

    def _observe(self, fresh: np.ndarray | None = None) -> np.ndarray:
        """Every task's observation, measured with the step's draw, and its measurement kept: the next step
        is decided on it. The `fresh` tasks' starts are looked at until seen within an arm's reach."""
        t = self.tasks
        self.seen_draw = self.last_draw
        self._seen = self.core.measure(self._pos, self._theta, self._offset, self.last_draw)
        if fresh is not None and self.last_draw is not None:  # the stochastic mode
            self.seen_draw, self._seen = self.core.first_look(
                self._pos, self._theta, t.goal, self._offset, self.last_draw, self._seen, fresh, self._new_draw
            )
        return self.core.encode(self._pos, self._seen, self._arm, t.goal, t.goal_theta, self._goal_rel)

    def _mask(self) -> np.ndarray:
        """The moves each task's controller can ask for, from where it saw the block (`_observe`'s)."""
        return self.core.seen_mask(self._pos, self.tasks.goal, self._seen)

    def _error(self) -> np.ndarray:
        return self.core.orientation_error(self._pos, self._theta, self.tasks.goal_theta, self._goal_rel, self._offset)

    def _infos(
        self,
        outcome: np.ndarray,
        error: np.ndarray,
        moves: np.ndarray,
        moved: np.ndarray,
        final_obs: np.ndarray,
        mask: np.ndarray,
    ) -> dict:
        return {
            "outcome": outcome,
            "orientation_error": error,
            "moves": moves,
            "moved": moved,
            "final_obs": final_obs,
            "action_mask": mask,
        }

    def state_arrays(self) -> tuple:
        """Copies of the true (position index, yaw, last arm, offset or None) of every task, whatever the encoding."""
        return (
            self._pos.copy(),
            self._theta.copy(),
            self._arm.copy(),
            None if self._offset is None else self._offset.copy(),
        )

    def goal_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of every task's goal (index, yaw) and architecture a's theta_g^rel."""
        return self.tasks.goal.copy(), self.tasks.goal_theta.copy(), np.array(self._goal_rel, copy=True)
