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
believing the nominal cell), and the observation gets that variation's
sensing noise and dropped observations. The preset's sensing noise is the
camera's on one frame; an observation is the mean of `OBSERVATION_FRAMES`
frames of the settled block, as the deployed cell takes it, so its noise is
that over the square root of their number. `info["variation"]` holds it.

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
off it is, and the arm corrects before it descends (with the variation's
camera noise). Off, the cell runs open loop, as the paper's cell and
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

import dataclasses
import math

import numpy as np

from dualarm_sim import dynamics
from dualarm_sim.envs.handover import HandoverEnv
from dualarm_sim.envs.tasks import goal_region
from dualarm_sim.errors import UnreachableError
from dualarm_sim.kinematics import wrap
from dualarm_sim.noise import NoiseProfile, Placement, PlacementPerArm, Sensor
from dualarm_sim.physics.hand_eye import self_calibrate
from dualarm_sim.physics.rendering import TopCamera
from dualarm_sim.physics.simulation import OBSERVATION_FRAMES, Guide, MoveResult, PhysicsCell, randomized_cell
from dualarm_sim.randomization import Preset, Variation, load_preset


class HandoverPhysicsEnv(HandoverEnv):
    def __init__(self, config=None, encoding: str = "raw", max_steps: int | None = None,
                 randomize: str | Preset | None = None, perturb: float = 0.0, self_calibrate: int = 0,
                 closed_loop: bool = False, render_mode: str | None = None, **core_options):
        super().__init__(config, encoding, max_steps, render_mode=render_mode, **core_options)
        if not 0.0 <= perturb <= 1.0:
            raise ValueError(f"perturb is a probability per step, got {perturb}")
        if self_calibrate < 0:
            raise ValueError(f"self_calibrate is a number of points per arm, got {self_calibrate}")
        self.perturb, self.self_calibrate, self.closed_loop = perturb, int(self_calibrate), bool(closed_loop)
        self.preset = randomize if randomize is None or isinstance(randomize, Preset) else load_preset(randomize)
        self._nominal_core = self.core
        self.cell = PhysicsCell(self.core.cell)
        self._pristine = self.cell.cell  # the nominal cell compiled once; variations copy its model
        self._last: MoveResult | None = None
        self.variation: Variation | None = None
        self._camera: TopCamera | None = None  # made at the first frame: a GL context costs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.core = self._nominal_core  # no state of the last episode's variation reaches this one
        return super().reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        if self.perturb and not (terminated or truncated) and self.np_random.random() < self.perturb:
            what = self._perturb()
            obs, info = self._observe(), {**self._info(dynamics.RUNNING, info["moved"]), "perturbed": what}
            if self.render_mode == "human":
                self.render()  # the window shows the step's move, then what the person changed
        return obs, reward, terminated, truncated, info

    def _frame(self) -> np.ndarray:
        """The top camera's frame of the true cell, the goal card at the goal pose (it touches nothing)."""
        camera = self.cell.config.camera
        if self._camera is None:
            self._camera = TopCamera(camera.width, camera.height)
        self.cell.place_goal(self.core.ws.points[self._goal], self._goal_theta)
        return self._camera.frames(self.cell.model, self.cell.data, self.cell.cell.camera)[0]

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None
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
            return "block"
        goals = goal_region(ws, self.arch, self.core.final_arm)
        self._goal, self._goal_theta = int(goals[rng.integers(len(goals))]), float(rng.uniform(-math.pi, math.pi))
        self._goal_rel = self.core.goal_rel(self._goal, self._goal_theta)
        return "goal"

    def _begin(self) -> None:
        seed = int(self.np_random.integers(2**31))
        if self.preset is not None:
            self._randomize(np.random.default_rng(seed))
        start = self.core.ws.points[self._pos]
        pose = self.cell.reset(start, self._theta, seed=seed)
        noise = self.variation.camera_noise if self.variation else 0.0
        self.cell.guide = Guide(noise) if self.closed_loop else None
        if self.self_calibrate:  # before the task: the cell learns where its grippers really go
            self_calibrate(self.cell, self.self_calibrate, np.random.default_rng([seed, 1]), noise)
            pose = self.cell.block_pose()
        self._offset, self._theta = pose.xy - start, pose.yaw
        self._last, self._sim_time, self._seen = None, 0.0, None

    def _randomize(self, rng: np.random.Generator) -> None:
        """The true cell of this episode, and the sensing noise its observations get."""
        v = self.variation = self.preset.draw(rng)
        self.cell = randomized_cell(self._nominal_core.cell, v, self._pristine)
        arm = Placement(0.0, 0.0, 0.0)  # the physics places the block; only the camera is noisy here
        frame = Sensor(v.first("sensing.position_noise_mm"), v.first("sensing.yaw_noise_deg"))
        sensing = NoiseProfile(PlacementPerArm(arm, arm), frame.averaged(OBSERVATION_FRAMES), "sensing")
        self.core = dataclasses.replace(self._nominal_core, noise=sensing)
        self._drop = v.first("sensing.drop_probability")
        self._draw = self._new_draw()

    def measured(self):
        """(xy, yaw, site) the last observation was made of."""
        return self._seen

    def _observe(self) -> np.ndarray:
        # One observation per state; a dropped one (randomized sensing: the block not found) leaves the one before.
        if self._seen is None or self.preset is None or self.np_random.random() >= self._drop:
            self._seen = self.core.measure(self._pos, self._theta, self._offset, self._draw)
        return self.core.encode(self._pos, self._seen, self._arm, self._goal, self._goal_theta, self._goal_rel)

    def _transition(self, action: int):
        c, ws = self.core, self.core.ws
        site = c.site(self._pos, self._offset)
        move = c.move(self._pos, self._theta, self._goal, self._goal_rel, action, site)
        here = ws.points[self._pos] + self._offset
        result = None
        if move.feasible:
            try:
                result = self.cell.pick_and_place(int(move.arm), here, ws.points[int(move.dst)])
            except UnreachableError:
                # The reach map (1 mm cells) said yes at M''s very edge; the exact IK says no.
                site = site._replace(reach=site.reach.copy())
                site.reach[int(move.arm)] = False
        self._last = result
        if result is None:  # refused, as in the kinematic env: nothing moves
            tr = c.apply(self._pos, self._theta, self._arm, self._goal, self._goal_theta, self._goal_rel,
                         action, site)
            return tr, int(tr.outcome), self._offset
        self._draw = self._new_draw()
        self._sim_time += result.sim_time
        measured, theta = result.after.yaw, self._theta
        tr = c.apply(self._pos, theta, self._arm, self._goal, self._goal_theta, self._goal_rel, action, site,
                     lambda mover, turn: wrap(measured - theta - turn))
        outcome = int(tr.outcome)
        offset = result.after.xy - ws.points[int(tr.pos)]
        return tr, c.settled_outcome(tr, self._goal, offset, result.placement_error, result.fallen), offset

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
        })
        if self.variation is not None:
            info["variation"] = self.variation.changed()
        return info


class HandoverPhysicsAEnv(HandoverPhysicsEnv):
    """Architecture a in physics: the final robot fixed, the rule makes the final move."""

    arch = "a"

    def __init__(self, final_robot: str = "left", config=None, encoding: str = "raw", max_steps: int | None = None,
                 randomize=None, perturb: float = 0.0, self_calibrate: int = 0, closed_loop: bool = False,
                 render_mode: str | None = None):
        super().__init__(config, encoding, max_steps, randomize, perturb, self_calibrate, closed_loop, render_mode,
                         final_robot=final_robot)


class HandoverPhysicsBEnv(HandoverPhysicsEnv):
    """Architecture b in physics: the policy decides the final move too."""

    arch = "b"

    def __init__(self, config=None, encoding: str = "raw", max_steps: int | None = None,
                 orientation_cost: float | None = None, randomize=None, perturb: float = 0.0,
                 self_calibrate: int = 0, closed_loop: bool = False, render_mode: str | None = None):
        super().__init__(config, encoding, max_steps, randomize, perturb, self_calibrate, closed_loop, render_mode,
                         orientation_cost=orientation_cost)
