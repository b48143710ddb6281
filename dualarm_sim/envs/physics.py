"""The hand-over task in the MuJoCo cell: the kinematic envs' spaces, every move simulated.

`HandoverPhysicsAEnv` / `HandoverPhysicsBEnv` (`dualarm/HandoverPhysicsA-v0`,
`-B-v0`) observe and act exactly as the kinematic envs, so any policy runs in
both. A step that asks for a feasible move runs the whole pick-and-place in
MuJoCo (`physics.simulation.PhysicsCell`); the next state is the block's
measured pose once it settled, off the grid (the task state's `offset` from
the grid point it was sent to), and the next pick is where it really lies.
The task's rules (rewards, outcomes, feasibility) are the kinematic env's,
fed with the measured yaw.

`randomize=PRESET` (a name in assets/randomization/, a path, or a `Preset`)
draws one domain-randomization variation per episode from the env's seed:
the true cell is recomposed and its fields changed (the controller keeps
believing the nominal cell). `info["variation"]` holds it.

Everything the controller decides on comes from its senses (`physics.sensing`):
the block's pose it observes once the arms are parked, the goal (the goal
card, laid on the table at the task's goal and read at the start and after a
person changes it), the closed loop's and self-calibration's sightings of the
gripper. `sensing="rendered"` renders the true cell's camera and runs the
perception library on the frames, after calibrating the camera as a user
does (once per cell); `sensing="model"` (the default, fast) adds to the truth
the errors of a model fitted to the rendered path (`sensing_model`, from
assets/sensing/<preset>.toml). The pick is made where the block was seen.
A look that finds nothing leaves the last one's pose (`info["block_seen"]`);
a goal card not seen leaves the goal as the task typed it. The truth only
scores: a final move succeeds when the block lies at the true goal's pose.

Beyond the rules, physics can drop the block: a block lying on its side, or,
before the final move, where no arm reaches it, ends the episode (`nf`); a
final move that leaves the block more than one grid spacing from the goal
does not count as reaching it (`crwa`) — `HandoverCore.settled_outcome`, as
`dualarm deploy` judges the real cell.

`self_calibrate=N`: before each episode, each arm shows its gripper to the
camera at N points and every move is aimed through the fitted correction
(`physics.hand_eye`): the cell calibrates itself as it is set up.

`closed_loop=True`: every move is guided by the camera (`physics.simulation.Guide`):
the gripper hovers over the pick and the place point, the camera sees how far
off it is, and the arm corrects before it descends. Off, the cell runs open loop, as the paper's cell and
`dualarm deploy` do.

`perturb=P`: after each step, with probability P, a person moves the block
to another point of M' or changes the goal (`info["perturbed"]`), and the
policy carries on from what it then observes.

`info` adds `placement_error_mm` (settled position against the commanded
point), `placement_yaw_error_deg` (measured turn against the kinematic
model's), `grasp_slip_mm`, `corrections` (the closed loop's, in the move),
`fell`, `sim_time_s` (simulated time of the episode so far) and `block_xy`.

`render_mode="rgb_array"`: `render()` returns the frame of the cell's top
camera (the true cell, the goal card laid at the goal pose), without the
camera's noise; "human" shows it in a window.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dualarm_sim import dynamics
from dualarm_sim.envs.core import ConfigSource
from dualarm_sim.envs.handover import HandoverEnv
from dualarm_sim.envs.tasks import goal_region
from dualarm_sim.errors import UnreachableError
from dualarm_sim.kinematics import angle_error, wrap
from dualarm_sim.physics.hand_eye import self_calibrate
from dualarm_sim.physics.rendering import TopCamera
from dualarm_sim.physics.sensing import Senses, check_sensing, seen_goal, senses_for
from dualarm_sim.physics.simulation import Guide, MoveResult, PhysicsCell, randomized_cell
from dualarm_sim.randomization import Preset, Variation, load_preset
from dualarm_sim.sensing_model import SensingModel


class HandoverPhysicsEnv(HandoverEnv):
    def __init__(self, config: ConfigSource = None, encoding: str = "raw", max_steps: int | None = None,
                 randomize: str | Preset | None = None, perturb: float = 0.0, self_calibrate: int = 0,
                 closed_loop: bool = False, render_mode: str | None = None, sensing: str = "model",
                 **core_options: Any) -> None:
        super().__init__(config, encoding, max_steps, render_mode=render_mode, **core_options)
        if not 0.0 <= perturb <= 1.0:
            raise ValueError(f"perturb is a probability per step, got {perturb}")
        if self_calibrate < 0:
            raise ValueError(f"self_calibrate is a number of points per arm, got {self_calibrate}")
        self.perturb, self.self_calibrate, self.closed_loop = perturb, int(self_calibrate), bool(closed_loop)
        self.sensing = check_sensing(sensing)
        self.preset = randomize if randomize is None or isinstance(randomize, Preset) else load_preset(randomize)
        self.sensing_model = SensingModel.for_preset(self.preset)
        self.cell = PhysicsCell(self.core.cell)
        self._pristine = self.cell.cell  # the nominal cell compiled once; variations copy its model
        self._last: MoveResult | None = None
        self.variation: Variation | None = None
        self.senses: Senses | None = None
        self._camera: TopCamera | None = None  # made at the first frame: a GL context costs

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = super().step(action)
        if self.perturb and not (terminated or truncated) and self.np_random.random() < self.perturb:
            what = self._perturb()
            obs, info = self._observe(), {**self._info(dynamics.RUNNING, info["moved"]), "perturbed": what}
            if self.render_mode == "human":
                self.render()  # the window shows the step's move, then what the person changed
        return obs, reward, terminated, truncated, info

    def _frame(self) -> np.ndarray:
        """The top camera's frame of the true cell, the goal card where the task laid it (it touches nothing)."""
        camera = self.cell.config.camera
        if self._camera is None:
            self._camera = TopCamera(camera.width, camera.height)
        return self._camera.frames(self.cell.model, self.cell.data, self.cell.cell.camera)[0]

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None
        if self.senses is not None:
            self.senses.close()
            self.senses = None
        super().close()

    def _perturb(self) -> str:
        """A person moves the block to another point of M' (any yaw), or changes the goal: the closed
        loop must carry on from what it sees (the paper's claim for a time-invariant policy)."""
        ws, rng = self.core.ws, self.np_random
        if rng.random() < 0.5:
            self._pos, yaw = int(rng.integers(ws.size)), float(rng.uniform(-math.pi, math.pi))
            self.cell.place_block(ws.points[self._pos], yaw)
            self.cell.advance(self.cell.config.physics.settle_time, "perturbation: block moved by hand")
            pose = self.cell.block_pose()
            self._offset, self._theta, self._arm = pose.xy - ws.points[self._pos], pose.yaw, dynamics.NO_ARM
            # The controller did not move it: it knows only what it then sees.
            self._expected: tuple[np.ndarray, float] | None = None
            return "block"
        goals = goal_region(ws, self.arch, self.core.final_arm)
        self._goal, self._goal_theta = int(goals[rng.integers(len(goals))]), float(rng.uniform(-math.pi, math.pi))
        self._goal_rel = self.core.goal_rel(self._goal, self._goal_theta)
        self._read_goal()
        return "goal"

    def _begin(self) -> None:
        seed = int(self.np_random.integers(2**31))
        if self.preset is not None:
            self.variation = self.preset.draw(np.random.default_rng(seed))
            self.cell = randomized_cell(self.core.cell, self.variation, self._pristine)
        if self.senses is not None:
            self.senses.close()
        # Before the block is placed: rendered senses calibrate the camera with it first.
        self.senses = self.cell.senses = senses_for(self.sensing, self.cell, self.core.cell, self.variation, seed,
                                                    self.sensing_model)
        start = self.core.ws.points[self._pos]
        pose = self.cell.reset(start, self._theta, seed=seed)
        self.cell.guide = Guide() if self.closed_loop else None
        if self.self_calibrate:  # before the task: the cell learns where its grippers really go
            self_calibrate(self.cell, self.self_calibrate, np.random.default_rng([seed, 1]))
            pose = self.cell.block_pose()
        self._offset, self._theta = pose.xy - start, pose.yaw
        self._last, self._sim_time, self._block_seen = None, 0.0, False
        self._seen: tuple[np.ndarray, float, dynamics.Site] | None = None  # (xy, yaw, site) last seen
        self._expected = None
        self._read_goal()

    def _read_goal(self) -> None:
        """The goal card laid at the task's goal, and the goal the controller reads off it; a card it does not
        see leaves the goal as the task typed it (a user's --goal)."""
        ws = self.core.ws
        self.cell.place_goal(ws.points[self._goal], self._goal_theta)
        assert self.senses is not None  # made in reset
        seen = self.senses.goal()
        goal, theta = (self._goal, self._goal_theta) if seen is None else seen_goal(ws, seen)
        self._belief = (goal, theta, self.core.goal_rel(goal, theta))
        self._goal_seen = seen is not None

    def measured(self) -> tuple[np.ndarray, float, dynamics.Site] | None:  # type: ignore[override]  # None: not yet
        """(xy, yaw, site) the last observation was made of."""
        return self._seen

    def believed_goal(self) -> tuple[int, float, float]:
        """The goal the controller read off the goal card (the typed one where it saw no card)."""
        return self._belief

    def action_masks(self) -> np.ndarray:
        """The moves the controller can ask for: from where it saw the block, to the goal it read."""
        assert self._seen is not None  # every reset and step observes before it reports
        xy = self._seen[0]
        return self.core.action_mask(self._pos, self._belief[0], xy - self.core.ws.points[self._pos]).copy()

    def _observe(self) -> np.ndarray:
        # One observation per state. A look that finds nothing (the block out of the camera's view, or
        # hidden) leaves where the controller expects it: where its last move put it and turned it by the
        # kinematic model, or at the start where the task says it was put; else the last pose seen.
        assert self.senses is not None  # made in reset
        seen = self.senses.block()
        self._block_seen = seen is not None
        if seen is None and self._expected is not None:
            seen = self._expected
        elif seen is None and self._seen is None:
            seen = (self.core.ws.points[self._pos], float(self.task.theta[0]))
        if seen is not None:
            xy, yaw = seen
            if self._expected is None:  # not where a move of the controller put it: it knows what it sees
                self._anchor(xy)
            self._seen = (xy, yaw, self.core.site(self._pos, xy - self.core.ws.points[self._pos]))
        goal, theta, rel = self._belief
        assert self._seen is not None  # seen now, or kept from an earlier look, or the task's start
        return self.core.encode(self._pos, self._seen, self._arm, goal, theta, rel)

    def _anchor(self, xy: np.ndarray) -> None:
        """The block's grid point (the task state's `pos`) becomes the one nearest where it was seen; its true
        offset from it follows (as deploy places a block it finds)."""
        points = self.core.ws.points
        assert self._offset is not None  # the physics env's blocks lie off the grid
        true_xy = points[self._pos] + self._offset
        self._pos = int(np.argmin(np.linalg.norm(points - xy, axis=1)))
        self._offset = true_xy - points[self._pos]

    def _transition(self, action: int) -> tuple[dynamics.Transition, int, np.ndarray | None]:
        c, ws = self.core, self.core.ws
        assert self._seen is not None  # set by the first observation
        xy, yaw, site = self._seen  # the controller decides on what it saw; the physics runs on the truth
        goal, goal_theta, goal_rel = self._belief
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
        self._sim_time += result.sim_time
        measured, expected = result.after.yaw, []

        # The physics turned the block to `measured`; the model expects yaw + turn.
        def yaw_error(mover: np.ndarray, turn: np.ndarray) -> np.ndarray:
            expected.append(float(wrap(yaw + turn)))
            return wrap(measured - yaw - turn)

        tr = c.apply(self._pos, yaw, self._arm, goal, goal_theta, goal_rel, action, site, yaw_error)
        self._expected = (ws.points[int(tr.pos)], expected[-1])
        offset = result.after.xy - ws.points[int(tr.pos)]
        outcome = c.settled_outcome(tr, self._goal, offset, result.placement_error, result.fallen)
        return tr, self._scored(outcome, result), offset

    def _scored(self, outcome: int, result: MoveResult) -> int:
        """A final move the controller counts a success, judged at the true goal: the block within one grid
        spacing of it and within the tolerance of its yaw (the goal it read may be off)."""
        if outcome != dynamics.CR:
            return outcome
        rules, goal_xy = self.core.rules, self.core.ws.points[self._goal]
        placed = np.linalg.norm(result.after.xy - goal_xy) <= self.core.ws.spacing
        turned = angle_error(result.after.yaw, self._goal_theta, rules.period) <= rules.tolerance
        return dynamics.CR if placed and turned else dynamics.CRWA

    def _info(self, outcome: int, moved: bool) -> dict:
        info = super()._info(outcome, moved)
        r = self._last if moved else None
        info.update({
            "placement_error_mm": 1e3 * r.placement_error if r else 0.0,
            "placement_yaw_error_deg": math.degrees(r.yaw_error) if r else 0.0,
            "grasp_slip_mm": 1e3 * r.slip if r else 0.0,
            "corrections": r.looks if r else 0,
            "fell": bool(r.fallen or not r.lifted) if r else False,
            "sim_time_s": self._sim_time,
            "block_seen": self._block_seen,
            "goal_seen": self._goal_seen,
        })
        if self.variation is not None:
            info["variation"] = self.variation.changed()
        return info


class HandoverPhysicsAEnv(HandoverPhysicsEnv):
    """Architecture a in physics: the final robot fixed, the rule makes the final move."""

    arch = "a"

    def __init__(self, final_robot: str = "left", config: ConfigSource = None, encoding: str = "raw",
                 max_steps: int | None = None, randomize: str | Preset | None = None, perturb: float = 0.0,
                 self_calibrate: int = 0, closed_loop: bool = False, render_mode: str | None = None,
                 sensing: str = "model") -> None:
        super().__init__(config, encoding, max_steps, randomize, perturb, self_calibrate, closed_loop, render_mode,
                         sensing, final_robot=final_robot)


class HandoverPhysicsBEnv(HandoverPhysicsEnv):
    """Architecture b in physics: the policy decides the final move too."""

    arch = "b"

    def __init__(self, config: ConfigSource = None, encoding: str = "raw", max_steps: int | None = None,
                 orientation_cost: float | None = None, randomize: str | Preset | None = None, perturb: float = 0.0,
                 self_calibrate: int = 0, closed_loop: bool = False, render_mode: str | None = None,
                 sensing: str = "model") -> None:
        super().__init__(config, encoding, max_steps, randomize, perturb, self_calibrate, closed_loop, render_mode,
                         sensing, orientation_cost=orientation_cost)
