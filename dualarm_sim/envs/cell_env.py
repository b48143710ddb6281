"""The hand-over task on a cell (`dualarm_sim.cell.interface.Cell`): the kinematic env's spaces and rules, every
decision on what the cell's camera sees. The one env of the physics evaluation and of `dualarm deploy`.

A step that asks for a feasible move makes it on the cell (`Cell.pick_and_place`: open loop, or guided by
the camera with `closed_loop`); the policy then observes the block where the camera sees it (the pick is
made there too). A block the camera does not see is a `VisionError`, on every cell (the real cell's run
stops and parks; an evaluation counts the episode a vision fault); only a dry run, which looks at each
episode's start alone, takes where the controller's last move put it, turned by the kinematic model. A
block seen where the controller did not put it (the start, a miss, a person's hand: more than one grid
spacing from where its move put it) is placed on the grid point nearest where it was seen, moved by no
arm. The goal is the goal card's: on a simulated cell the card is laid at the task's goal and read; on
the real cell it lies where a person put it (`read_goal`), and `follow_goal` reads it again before every
decision, so a goal moved between steps is followed. A card not seen at the start is a `VisionError` (as
deploy refuses it on the real cell); one not seen later leaves the goal last read. With `read_goal` off
the goal is the task's (a user's --goal).

Where the cell knows the truth (MuJoCo's, `Cell.true_block`), the task state follows the block as it truly
lies and the truth scores the episode; nothing decides on it. On the real cell the state is what the
camera saw.

`self_calibrate=N`: before the episode, a cell not yet calibrated shows each gripper to the camera at N
points (`Cell.calibrate_hand_eye`) and aims every move through the fitted correction.

`perturb=P`: after each step, with probability P, a person moves the block to another point of M' (any
yaw) or moves the goal card (`info["perturbed"]`; the block only, where the goal is typed), and the policy
carries on from what it then sees: the controller is told nothing, so it reads the card before every
decision (`follow_goal`); on the real cell a person does it themselves, so P must stay 0 there.

`info` adds `corrections` (the guide's, in the move), `block_seen`, `goal_seen` and `at_goal` (the block lies
within one grid spacing of the task's goal: a final move whose block stayed behind, its grasp failed, ends
`crwa` but is not "at the goal position with the wrong orientation", and has no orientation error to report).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dualarm_sim.cell.interface import Cell, Guide, Move
from dualarm_sim.envs.core import ConfigSource
from dualarm_sim.envs.handover import HandoverEnv
from dualarm_sim.envs.tasks import goal_region
from dualarm_sim.errors import UnreachableError
from dualarm_sim.perception.block import VisionError
from dualarm_sim.task import dynamics
from dualarm_sim.task.kinematics import angle_error, wrap

Pose = tuple[np.ndarray, float]
GOAL_NOT_SEEN = (
    "the goal card is not in view: lay it where the block should go, inside both the camera's view and the "
    "arms' reach (or give the goal with --goal)"
)


class CellEnv(HandoverEnv):
    """Set `cell` before the first reset (or in `_prepare`, which every reset calls first)."""

    cell: Cell

    def __init__(
        self,
        config: ConfigSource = None,
        encoding: str = "raw",
        max_steps: int | None = None,
        *,
        perturb: float = 0.0,
        self_calibrate: int = 0,
        closed_loop: bool = False,
        read_goal: bool = True,
        follow_goal: bool = False,
        render_mode: str | None = None,
        **core_options: Any,
    ) -> None:
        super().__init__(config, encoding, max_steps, render_mode=render_mode, **core_options)
        if not 0.0 <= perturb <= 1.0:
            raise ValueError(f"perturb is a probability per step, got {perturb}")
        if self_calibrate < 0:
            raise ValueError(f"self_calibrate is a number of points per arm, got {self_calibrate}")
        self.perturb, self.self_calibrate, self.closed_loop = perturb, int(self_calibrate), bool(closed_loop)
        # A person may move the card at any step: only a look before every decision finds it.
        self.read_goal, self.follow_goal = bool(read_goal), bool(follow_goal) or self.perturb > 0
        self._last: Move | None = None
        self._look: Pose | None = None  # the block as the transition saw it, for the observation that follows
        self._looked = False
        self._goal_laid = False  # whether the cell lays the goal card itself (a simulated cell)
        self._belief: tuple[int, float, float] | None = None  # the goal as the controller knows it

    # -- the episode -------------------------------------------------------------------------------

    def _prepare(self, seed: int) -> None:
        """Set the episode's cell up: a simulated one lays the block at the task's start."""

    def _begin(self) -> None:
        seed = int(self.np_random.integers(2**31))
        self._prepare(seed)
        cell = self.cell
        cell.guide = Guide() if self.closed_loop else None
        if self.self_calibrate and cell.hand_eye is None:  # before the task: the cell learns where its grippers go
            cell.calibrate_hand_eye(self.self_calibrate, np.random.default_rng([seed, 1]))
        truth = cell.true_block()
        if truth is not None:
            self._offset, self._theta = truth[0] - self.core.ws.points[self._pos], truth[1]
        self._last, self._block_seen, self._looked, self._at_goal = None, False, False, False
        self._seen = None  # (xy, yaw, site) last seen
        self._expected: Pose | None = None
        self._belief = None
        self._read_goal(place=True)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        try:
            return super().reset(seed=seed, options=options)
        except VisionError:
            self._done = True  # the episode stopped where the camera failed: reset again
            raise

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        try:
            return self._step(action)
        except VisionError:
            self._done = True
            raise

    def _step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = super().step(action)
        if terminated or truncated:
            return obs, reward, terminated, truncated, info
        if self.perturb and self.np_random.random() < self.perturb:
            changed = self._perturb()
            obs, info = self._observe(), {**self._info(dynamics.RUNNING, info["moved"]), "perturbed": changed}
            if self.render_mode == "human":
                self.render()  # the window shows the step's move, then what the person changed
        return obs, reward, terminated, truncated, info

    def _perturb(self) -> str:
        """A person moves the block to another point of M' (any yaw), or the goal card (where it is read): the
        controller is told nothing, and carries on from what it then sees (the paper's claim for a
        time-invariant policy). The task state follows the truth, the controller's grid point kept."""
        ws, rng = self.core.ws, self.np_random
        if rng.random() < 0.5 or not self.read_goal:  # a typed goal has no card to move
            point, yaw = int(rng.integers(ws.size)), float(rng.uniform(-math.pi, math.pi))
            self.cell.place_block(ws.points[point], yaw)
            self.cell.still(self.core.cell.physics.settle_time, "perturbation: block moved by hand")
            truth = self.cell.true_block()
            if truth is not None:
                self._offset, self._theta = truth[0] - ws.points[self._pos], truth[1]
            return "block"
        goals = goal_region(ws, self.arch, self.core.final_arm)
        self._goal, self._goal_theta = int(goals[rng.integers(len(goals))]), float(rng.uniform(-math.pi, math.pi))
        self._goal_rel = self.core.goal_rel(self._goal, self._goal_theta)
        self.cell.place_goal(ws.points[self._goal], self._goal_theta)
        return "goal"

    def _read_goal(self, place: bool) -> None:
        """The goal the controller reads off the goal card (laid at the task's goal where the cell lays it
        itself, `place`); `read_goal` off, the task's goal (a user's --goal). A card not seen leaves the goal
        last read, and is a VisionError before any was (deploy's refusal on the real cell): never the task's.
        On a cell where a person lays the card, what is read is the goal."""
        ws = self.core.ws
        laid = self.cell.place_goal(ws.points[self._goal], self._goal_theta) if place else self._goal_laid
        self._goal_laid, self._goal_fresh = laid, True
        seen = self._senses().goal() if self.read_goal else None
        self._goal_seen = seen is not None
        if not self.read_goal:
            self._belief = (int(self._goal), float(self._goal_theta), float(self._goal_rel))
        elif seen is not None:
            goal, theta = ws.nearest(seen[0]), float(seen[1])
            self._belief = (int(goal), theta, self.core.goal_rel(goal, theta))
            if not laid:
                self._goal, self._goal_theta, self._goal_rel = self._belief
        elif self._belief is None:
            raise VisionError(GOAL_NOT_SEEN)

    def _senses(self) -> Any:
        assert self.cell.senses is not None  # a cell the env drives has senses
        return self.cell.senses

    # -- what the controller knows ---------------------------------------------------------------

    def believed_goal(self) -> tuple[int, float, float]:
        """The goal the controller read off the goal card (the typed one where it reads none)."""
        assert self._belief is not None  # every reset reads it, or stops
        return self._belief

    def _observe(self) -> np.ndarray:
        # One look per state (the transition's, when it looked); a block not seen is the senses' VisionError.
        # Only a dry run makes no look (None) past the start: the block is where its last move put it, or,
        # where nothing moved, where it was last seen.
        if self.follow_goal and not self._goal_fresh:  # a person may have moved the card since
            self._read_goal(place=False)
        self._goal_fresh = False
        seen = self._look if self._looked else self._senses().block()
        self._looked, self._look = False, None
        self._block_seen = seen is not None
        if seen is None:
            seen = self._expected
        elif self._expected is not None and np.linalg.norm(seen[0] - self._expected[0]) > self.core.ws.spacing:
            # Not where its move put it (a miss, a person's hand): it learns so by looking, and no arm of its
            # own put it there.
            self._expected, self._arm = None, dynamics.NO_ARM
        if seen is not None:
            xy, yaw = seen
            if self._expected is None:  # not where a move of the controller put it: it knows what it sees
                self._anchor(xy, yaw)
            self._seen = (xy, yaw, self.core.site(self._pos, xy - self.core.ws.points[self._pos]))
        goal, theta, rel = self.believed_goal()
        assert self._seen is not None  # seen now, or kept from an earlier look (a dry run)
        return self.core.encode(self._pos, self._seen, self._arm, goal, theta, rel)

    def _anchor(self, xy: np.ndarray, yaw: float) -> None:
        """The block's grid point (the task state's `pos`) becomes the one nearest where it was seen; the
        state follows the block as it truly lies where that is known, else as it was seen."""
        points = self.core.ws.points
        truth = self.cell.true_block()
        self._pos = self.core.ws.nearest(xy)
        if truth is None:
            truth = (np.asarray(xy, float), float(yaw))
            self._theta = truth[1]
        self._offset = truth[0] - points[self._pos]

    # -- one step ----------------------------------------------------------------------------------

    def _transition(self, action: int) -> tuple[dynamics.Transition, int, np.ndarray | None]:
        c, ws = self.core, self.core.ws
        assert self._seen is not None  # set by the first observation
        xy, yaw, site = self._seen  # the controller decides on what it saw
        assert site is not None  # a look lies off the grid
        goal, goal_theta, goal_rel = self.believed_goal()
        move = c.move(self._pos, yaw, goal, goal_rel, action, site)
        result = None
        if move.feasible:
            try:
                result = self.cell.pick_and_place(int(move.arm), xy, ws.points[int(move.dst)])
            except UnreachableError:
                # The reach map (1 mm cells) said yes at M''s very edge; the exact IK says no.
                site = site._replace(reach=site.reach.copy())
                site.reach[int(move.arm)] = False
        self._last = result
        if result is None:  # refused, as in the kinematic env: nothing moves
            tr = c.apply(self._pos, yaw, self._arm, goal, goal_theta, goal_rel, action, site)
            return tr._replace(theta=self._theta), int(tr.outcome), self._offset
        after = self.cell.true_block()
        if after is None:  # the camera's look is all the controller has: the state is what it sees
            self._look, self._looked = self._senses().block(), True
            after = self._look
        expected: list[float] = []

        # The cell turned the block to `after`'s yaw; the model expects yaw + turn.
        def yaw_error(mover: np.ndarray, turn: np.ndarray) -> np.ndarray:
            expected.append(float(wrap(yaw + turn)))
            return wrap(after[1] - yaw - turn) if after is not None else np.zeros_like(turn)

        tr = c.apply(self._pos, yaw, self._arm, goal, goal_theta, goal_rel, action, site, yaw_error)
        self._expected = (ws.points[int(tr.pos)], expected[-1])
        after_xy = after[0] if after is not None else ws.points[int(tr.pos)]
        offset = after_xy - ws.points[int(tr.pos)]
        placement_error = float(np.linalg.norm(after_xy - result.place_xy))
        self._at_goal = bool(np.linalg.norm(after_xy - ws.points[self._goal]) <= ws.spacing)
        outcome = c.settled_outcome(tr, placement_error, self._fallen(result))
        if outcome == dynamics.CR and after is not None:
            outcome = self._scored(after)
        return tr, outcome, offset

    def _fallen(self, result: Move) -> bool:
        """Whether the move left the block where no gripper can take it again (known only to a simulation)."""
        return False

    def _scored(self, after: Pose) -> int:
        """A final move the controller counts a success, judged at the task's goal: the block within one grid
        spacing of it and within the tolerance of its yaw (the goal it read may be off)."""
        rules, goal_xy = self.core.rules, self.core.ws.points[self._goal]
        placed = np.linalg.norm(after[0] - goal_xy) <= self.core.ws.spacing
        turned = angle_error(after[1], self._goal_theta, rules.period) <= rules.tolerance
        return dynamics.CR if placed and turned else dynamics.CRWA

    def _info(self, outcome: int, moved: bool) -> dict:
        info = super()._info(outcome, moved)
        r = self._last if moved else None
        info.update(
            {
                "corrections": r.looks if r else 0,
                "block_seen": self._block_seen,
                "goal_seen": self._goal_seen,
                "at_goal": self._at_goal,
            }
        )
        return info
