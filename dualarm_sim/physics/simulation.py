"""The MuJoCo backend of the cell interface (`dualarm_sim.cell.interface.Cell`), one pick-and-place at a time.

`PhysicsCell` owns one MjData of the compiled cell, both arms' servo state and
the block. The interface's `pick_and_place` (open loop or camera-guided, the
same code the real cell runs) sends each segment to the servos (`go`), MuJoCo's
position actuators follow the setpoint ramps, and the cell measures what the
block did: where it settled, its yaw, its tilt, how far the toothpick slid in
the fingers while carried, and whether it fell (`MoveResult`, for scoring).
The grasp is contact friction only; nothing welds the block to a hand.

A simulation that blows up (NaN or runaway velocities) raises `PhysicsError`
naming the move and the segment, never a NaN pose.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from dualarm_sim.cell.interface import Cell, Move, Senses
from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.errors import PhysicsError
from dualarm_sim.perception.markers import grasp_offset
from dualarm_sim.physics.cell_scene import CellScene, compile_cell
from dualarm_sim.physics.randomization import Variation, apply_to_model, true_config
from dualarm_sim.physics.servo import ArmServos
from dualarm_sim.task import moves
from dualarm_sim.task.kinematics import wrap

if TYPE_CHECKING:
    from dualarm_sim.perception.eye import Look

MAX_SPEED = 1000.0  # m/s or rad/s: a diverging integration passes it within steps; a 7 g block flicked
# out of a pinch can spin at ~100 rad/s without anything being wrong
MIN_TIMESTEP = 0.25e-3  # s: a move that diverges even at this step is reported, not retried
CHECK_EVERY = 50  # steps between stability checks inside a segment
FALLEN_TILT = math.radians(30.0)  # a block tilted this far lies on its side: no gripper can take it again


class NoisySenses(Senses, Protocol):
    """What a PhysicsCell looks by (`physics.sensing`'s senses, which build on this module): the cell
    interface's senses and the generator their noise is drawn from, which a move run again restores."""

    @property
    def rng(self) -> np.random.Generator: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class BlockPose:
    xy: np.ndarray  # (2,) m, the bottom face's centre
    yaw: float  # rad, about z
    tilt: float  # rad between the block's z axis and the world's
    height: float  # m of the bottom face's centre above the table


@dataclass(frozen=True)
class MoveResult(Move):
    """A move as the MuJoCo cell made it, and what the block truly did (for scoring and diagnostics)."""

    before: BlockPose
    after: BlockPose
    slip: float  # m the toothpick slid down the fingers between the grasp and the release
    lifted: bool  # the block left the table with the gripper (else the grasp failed)
    fallen: bool  # it lies on its side, or rests on something other than the table
    sim_time: float  # s simulated
    grasp_height: float = 0.0  # m of the grasp point over the table as the fingers closed
    timestep: float = 0.0  # s MuJoCo integrated the move with (halved from the cell's after a divergence)

    @property
    def placement_error(self) -> float:
        """m between where the block settled and where it was sent."""
        return float(np.linalg.norm(self.after.xy - self.place_xy))

    @property
    def yaw_error(self) -> float:
        """rad the block really turned beyond the kinematic model's turn."""
        return float(wrap(self.after.yaw - self.before.yaw - self.turn))


@dataclass
class _Carry:
    """What the block did during a move, taken as its segments pass (PhysicsCell.go)."""

    grip: float | None = None  # the toothpick's depth in the fingers as they closed
    release: float | None = None  # ... as the block was lowered to the place point
    lifted: bool = False
    grasp_height: float = 0.0


class PhysicsCell(Cell):
    """The MuJoCo backend of the cell interface. `config` is the cell the controller believes in (its IK,
    its pulse map); `truth`, the cell as it really is (a domain-randomization variation; default: the
    same). The MuJoCo model and the servos' behaviour are the truth's."""

    def __init__(self, config: CellConfig, scene: CellScene | None = None, truth: CellConfig | None = None):
        self.config = config
        self.truth = truth if truth is not None else config
        self.scene = scene if scene is not None else compile_cell(self.truth)
        self.model = self.scene.model
        self.data = mujoco.MjData(self.model)
        self._block = slice(self.scene.block_qpos, self.scene.block_qpos + 7)
        self._table = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "table")
        self._rng = np.random.default_rng()
        self.servos: list[ArmServos] = []
        self.release_delay = 0.0  # s the gripper waits, closed, before it opens at the place point
        # f(data) after every mj_step, for a recorder's frames (experiments/recording.py); None: no cost
        self.on_step: Callable[[mujoco.MjData], None] | None = None
        self.on_look: Callable[[Look], None] | None = None  # f(look) after every look of rendered senses
        self.senses: NoisySenses | None = None  # the rendered camera's, or the fitted model's
        self._carry: _Carry | None = None  # set while a move runs

    def copy_model(self) -> mujoco.MjModel:
        """A private copy of the model, for changing its fields (friction, masses) in place."""
        self.model = copy.deepcopy(self.model)
        return self.model

    # -- state --------------------------------------------------------------------------------

    def reset(self, block_xy: np.ndarray | tuple[float, float], block_yaw: float, seed: int | None = None) -> BlockPose:
        """Both arms parked with the gripper open, the block standing at (xy, yaw); settled."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        mujoco.mj_resetData(self.model, self.data)
        c, d = self.scene, self.data
        self.servos = []
        for arm in range(len(ARMS)):
            park = moves.park_pose(self.config, arm)
            self.servos.append(ArmServos(self.truth, arm, park))
            d.qpos[c.joint_qpos[arm]] = d.ctrl[c.joint_actuators[arm]] = self.servos[arm].output
            d.qpos[c.finger_qpos[arm]] = self.config.arm.gripper_opening / 2
            d.ctrl[c.gripper_actuator[arm]] = self.config.arm.gripper_opening
        self.place_block(block_xy, block_yaw)
        self._run(self.config.physics.settle_time, "reset")
        return self.block_pose()

    def place_block(self, xy: np.ndarray | tuple[float, float], yaw: float) -> None:
        """Put the block down at (xy, yaw), at rest (the perturbation a user makes by hand)."""
        d = self.data
        table_z = self.model.geom_pos[self._table, 2]
        d.qpos[self._block] = [xy[0], xy[1], table_z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        d.qvel[self.scene.block_dof : self.scene.block_dof + 6] = 0.0
        mujoco.mj_forward(self.model, d)

    def goal_pose(self) -> tuple[np.ndarray, float]:
        """Where the goal card lies: (its centre's xy, the yaw of its +x)."""
        c, d = self.scene, self.data
        w, _, _, z = d.mocap_quat[c.goal_mocap]
        return d.mocap_pos[c.goal_mocap][:2].copy(), 2.0 * math.atan2(z, w)

    def goal_height(self) -> float:
        """The height of the goal card's printed face (the table's, as it really is, and the card's)."""
        return float(self.data.site_xpos[self.scene.sites["goal_card"]][2])

    def fiducial_pose(self, arm: int) -> tuple[np.ndarray, float]:
        """The arm's fiducial card as it really is: (its printed face's centre, xyz; the yaw of its +x)."""
        site = self.scene.site(arm, "fiducial")
        x_axis = self.data.site_xmat[site].reshape(3, 3)[:, 0]
        return self.data.site_xpos[site].copy(), math.atan2(x_axis[1], x_axis[0])

    def set_arm(self, arm: int, q: ArrayLike) -> None:
        """Put `arm`'s joints at q at once (a pose, not a move: for pictures of the cell, not for tasks)."""
        self.data.qpos[self.scene.joint_qpos[arm]] = q
        mujoco.mj_forward(self.model, self.data)

    def block_pose(self) -> BlockPose:
        q = self.data.qpos[self._block]
        w, x, y, z = q[3:]
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        up = 1 - 2 * (x * x + y * y)  # the block's z axis, its world z component
        return BlockPose(
            xy=q[:2].copy(),
            yaw=yaw,
            tilt=math.acos(min(1.0, max(-1.0, up))),
            height=float(q[2] - self.model.geom_pos[self._table, 2]),
        )

    @property
    def time(self) -> float:
        return float(self.data.time)

    # -- moves --------------------------------------------------------------------------------

    def pick_and_place(self, arm: int, pick_xy: np.ndarray, place_xy: np.ndarray) -> MoveResult:
        """Run one move of `arm` (the other stays parked) and measure the block once it settled.

        A move whose integration diverges (a stiff pinch in an unlucky variation) is run again from the
        state it started in at half the timestep, down to MIN_TIMESTEP; only then is it a PhysicsError.
        Everything random restarts from where it was, so the result is still the seed's alone."""
        saved = self._snapshot()
        timestep = self.model.opt.timestep
        try:
            while True:
                try:
                    return self._pick_and_place(arm, pick_xy, place_xy)
                except PhysicsError:
                    if self.model.opt.timestep / 2 < MIN_TIMESTEP:
                        raise
                    self._restore(saved)
                    self.model.opt.timestep /= 2
        finally:
            self.model.opt.timestep = timestep

    def _snapshot(self) -> tuple:
        state = np.empty(mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        senses = None if self.senses is None else self.senses.rng.bit_generator.state
        return state, copy.deepcopy(self.servos), self._rng.bit_generator.state, senses

    def _restore(self, saved: tuple) -> None:
        state, servos, rng, senses = saved
        mujoco.mj_resetData(self.model, self.data)  # clears the divergence warning too
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)
        self.servos = copy.deepcopy(servos)
        self._rng.bit_generator.state = rng
        if senses is not None:
            self.senses.rng.bit_generator.state = senses  # type: ignore[union-attr]  # saved with senses

    def _pick_and_place(self, arm: int, pick_xy: np.ndarray, place_xy: np.ndarray) -> MoveResult:
        """One try at the move (`Cell.pick_and_place`), and what the block did."""
        before, t0 = self.block_pose(), self.time
        self._carry = carry = _Carry()
        try:
            move = super().pick_and_place(arm, pick_xy, place_xy)
        finally:
            self._carry = None
        self._run(self.config.physics.settle_time, f"{ARMS[arm]} arm, settling")
        after = self.block_pose()
        slip = 0.0 if carry.grip is None or carry.release is None else float(carry.release - carry.grip)
        fallen = after.tilt > FALLEN_TILT or not self._on_table(after)
        return MoveResult(
            **{f.name: getattr(move, f.name) for f in dataclasses.fields(move)},
            before=before,
            after=after,
            slip=slip,
            lifted=carry.lifted,
            fallen=bool(fallen),
            sim_time=self.time - t0,
            grasp_height=carry.grasp_height,
            timestep=self.model.opt.timestep,
        )

    def go(self, arm: int, segment: moves.Segment, label: str) -> None:
        self._segment(arm, segment, label)
        carry = self._carry
        if carry is None:
            return
        if segment.name == "close":
            carry.grip = self._toothpick_in_hand(arm)
            carry.grasp_height = float(self.grasp_point(arm)[2])
        elif segment.name == "rise" and carry.grip is not None and carry.release is None:
            carry.lifted = self.block_pose().height > self.config.task.approach_height
        elif segment.name == "lower" and carry.grip is not None:
            carry.release = self._toothpick_in_hand(arm)  # before the block meets the table

    def still(self, seconds: float, label: str) -> None:
        self._run(seconds, label)

    def place_goal(self, xy: np.ndarray | None, yaw: float = 0.0) -> bool:
        """Lay the goal card on the table, its centre at xy, its +x at `yaw`; `xy` None takes it away
        (stowed under the table, out of every camera's sight, as after `reset`)."""
        c, d = self.scene, self.data
        if xy is None:
            d.mocap_pos[c.goal_mocap] = self.model.body_pos[c.goal_body]
            d.mocap_quat[c.goal_mocap] = self.model.body_quat[c.goal_body]
        else:
            d.mocap_pos[c.goal_mocap] = [xy[0], xy[1], self.model.geom_pos[self._table, 2]]
            d.mocap_quat[c.goal_mocap] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        mujoco.mj_forward(self.model, d)
        return True

    def true_block(self) -> tuple[np.ndarray, float]:
        pose = self.block_pose()
        return pose.xy, pose.yaw

    def gripper_reading(self, arm: int) -> np.ndarray:
        """What a perfect camera reads of the arm's grasp point from its fiducial card (`Eye.gripper`): the
        card's centre plus cell.toml's `fiducial_to_grasp` turned by the card's yaw, z over the table. The
        grasp point itself where the gripper is level; off it where the gripper pitches."""
        centre, yaw = self.fiducial_pose(arm)
        offset = grasp_offset(self.config.markers.fiducial_to_grasp, yaw)
        offset[2] -= self.model.geom_pos[self._table, 2]  # over the table
        return centre + offset

    def grasp_point(self, arm: int) -> np.ndarray:
        """Where the arm's grasp point (between the finger pads) truly is: x, y and its height over the table."""
        return self.data.site_xpos[self.scene.site(arm, "grasp")] - [0.0, 0.0, self.model.geom_pos[self._table, 2]]

    def _segment(self, arm: int, segment: moves.Segment, label: str) -> None:
        c, d = self.scene, self.data
        ramp = self.servos[arm].command(segment.q, self._rng)
        gap0, gap1 = float(d.ctrl[c.gripper_actuator[arm]]), segment.gap
        gripper_time = moves.GRIPPER_TIME if gap1 != gap0 else 0.0
        delay = self.release_delay if gap1 > gap0 and segment.name == "open" else 0.0
        # The controller's time (hardware.real_cell, the SSC-32 path): the move, joints and fingers, then the
        # segment's hold, then moves.SETTLE for the servos to catch up, before the next segment is sent.
        duration = max(ramp.duration, gripper_time) + delay + segment.hold + moves.SETTLE
        dt = self.model.opt.timestep
        for k in range(1, int(math.ceil(duration / dt)) + 1):
            t = k * dt
            d.ctrl[c.joint_actuators[arm]] = ramp.at(t)
            s = 1.0 if gripper_time == 0 else min(max(t - delay, 0.0) / gripper_time, 1.0)
            d.ctrl[c.gripper_actuator[arm]] = gap0 + s * (gap1 - gap0)
            mujoco.mj_step(self.model, d)
            if self.on_step is not None:
                self.on_step(d)
            if k % CHECK_EVERY == 0:
                self._check(label)
        self._check(label)

    def advance(self, seconds: float, label: str = "advance") -> None:
        """Step the physics `seconds` on, the actuators holding the setpoints the caller left in data.ctrl.

        For a driver that ramps the setpoints itself, frame by frame (hardware.virtual_cell).
        """
        self._run(seconds, label)

    def _run(self, seconds: float, label: str) -> None:
        for _ in range(int(round(seconds / self.model.opt.timestep))):
            mujoco.mj_step(self.model, self.data)
            if self.on_step is not None:
                self.on_step(self.data)
        self._check(label)

    def _check(self, label: str) -> None:
        d = self.data
        # MuJoCo resets a diverged state to the model's rest pose by itself and only counts a warning:
        # that reset would pass for a real pose, so the warning counts as the instability it is.
        reset = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0
        bad = reset or not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())
        if bad or np.abs(d.qvel).max() > MAX_SPEED:
            raise PhysicsError(
                f"physics went unstable during the move ({label}) at t = {d.time:.3f} s: "
                f"{'NaN state' if bad else f'velocity {np.abs(d.qvel).max():.0f} (m|rad)/s'}; "
                f"try a smaller [physics] timestep"
            )

    def _toothpick_in_hand(self, arm: int) -> float:
        """Height of the block's bottom below the grasp site: it grows when the toothpick slides down."""
        grasp = self.data.site_xpos[self.scene.site(arm, "grasp")]
        return float(grasp[2] - self.data.qpos[self._block][2])

    @staticmethod
    def _on_table(pose: BlockPose) -> bool:
        return abs(pose.height) < 0.01  # not left lying on a finger or the other arm


def randomized_cell(
    config: CellConfig, v: Variation, pristine: CellScene | None = None, base: CellConfig | None = None
) -> PhysicsCell:
    """The true cell of variation `v` drawn around `base` (default `config`), the controller believing `config`.

    A separate `base` keeps a virtual cell the same when the controller's file changes (an identified
    cell.toml meets the cell it was identified on). What the MJCF holds (geometry, the servos' stiffness
    and torque) recomposes it; without such changes a fresh copy of `pristine`'s model (`config`'s cell,
    compiled once) takes the field changes instead. The servo model (calibration, deadband, speed, ...) is
    the truth's either way."""
    truth = true_config(base if base is not None else config, v)
    if v.recompose or pristine is None or (base is not None and base != config):
        cell = PhysicsCell(config, truth=truth)
    else:
        cell = PhysicsCell(
            config, scene=dataclasses.replace(pristine, model=copy.deepcopy(pristine.model)), truth=truth
        )
    apply_to_model(cell.model, cell.data, cell.scene, v)
    cell.release_delay = v.first("contact.release_delay_s")
    return cell
