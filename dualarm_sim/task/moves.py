"""One pick-and-place as the real cell makes it: a list of joint-space segments, open loop.

Approach above the pick point, descend, close on the toothpick, lift, transfer
(linear in joint space: two level poses interpolate to level poses, since
levelness is shoulder + elbow + wrist_pitch = 0), descend, open, lift, and
retreat to the park pose, turned away from the mutual space so the arms cannot
meet. Joint targets come from the kinematic model's IK; how long each segment
takes is the servos' business (`physics.servo.ArmServos` in the simulation, the
SSC-32 on the real cell). Pure kinematics, outside the physics package: the real
cell's deploy path plans its moves here and never imports MuJoCo.

Every sweep (from the park pose, the transfer, back to it) happens at the
clearance height, a second approach height above the approach point: a
joint-space path between two poses dips between them, and at the approach
height the open fingers clear the toothpick's tip by little more than a
centimetre. The gripper goes straight down and up between the clearance
height, the approach point and the grasp.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.errors import UnreachableError
from dualarm_sim.task.kinematics import Arm, collision_free, inverse, within_limits

# Park: humerus up, forearm level, base turned to face -y (a quarter turn off the table's axis).
_PARK_ARM = np.radians([90.0, -90.0, 0.0, 0.0])
_PARK_AZIMUTH = -np.pi / 2
GRIPPER_TIME = 0.25  # s to open or close the gripper (its servo's quarter turn at about 375 deg/s)
LIMIT_SLACK = np.radians(0.5)  # a joint target this far past its end is held at the end
GRIP_HOLD = 0.15  # s the closed gripper is given to take hold before lifting
# s the controller waits after each segment's move and its hold, for the servos to catch up with their pulses
# before the next is sent: the real cell's driver (hardware.real_cell) and the simulated cell alike. The
# controller's own setting, not a servo figure: the datasheets give speed, not a settling time.
SETTLE = 0.2


@dataclass(frozen=True)
class Segment:
    name: str
    q: np.ndarray  # (5,) joint targets of the moving arm
    gap: float  # finger gap target, m (0: squeeze)
    hold: float = 0.0  # s to wait once there (the gripper's own travel and grip)


def park_pose(config: CellConfig, arm: int) -> np.ndarray:
    """Where an arm waits while the other one works: high, and facing away from the mutual space."""
    base = np.angle(np.exp(1j * (_PARK_AZIMUTH - config.bases[arm].yaw)))
    return np.array([base, *_PARK_ARM])


def grasp_pose(config: CellConfig, arm: int, xy: np.ndarray, height: float) -> np.ndarray:
    """Level-gripper joint angles with the grasp point at (xy, height); UnreachableError if none."""
    model = Arm.from_config(config, arm)
    point = np.array([xy[0], xy[1], height], dtype=float)
    sol = inverse(model, point)
    q = sol.q
    if sol.reachable:
        # A point a hair past a joint's end (a block settled 0.01 mm beyond M''s edge) is held with the
        # joint at its end: the fingers' opening takes the few millimetres that costs.
        clipped = np.clip(q, model.limits[:, 0], model.limits[:, 1])
        if np.abs(clipped - q).max() <= LIMIT_SLACK:
            q = clipped
    if not (sol.reachable and within_limits(model, q) and collision_free(model, q)):
        raise UnreachableError(
            f"the {ARMS[arm]} arm cannot hold the toothpick at "
            f"({1e3 * point[0]:.1f}, {1e3 * point[1]:.1f}, {1e3 * point[2]:.1f}) mm"
        )
    return q


def heights(config: CellConfig) -> tuple[float, float, float]:
    """The grasp point's heights over a point: grasping, the approach height, the clearance height."""
    t = config.task
    return t.grasp_height, t.grasp_height + t.approach_height, t.grasp_height + 2 * t.approach_height


def pick_and_place(
    config: CellConfig, arm: int, pick_xy: np.ndarray, place_xy: np.ndarray, offsets: Sequence[np.ndarray] | None = None
) -> list[Segment]:
    """The segments of one move by `arm`, from its park pose back to it. `offsets`: joint-angle
    corrections (rad, (5,) each) added at the pick end and at the place end (a closed loop's)."""
    opened, closed = config.arm.gripper_opening, 0.0
    dq_pick, dq_place = offsets if offsets is not None else (0.0, 0.0)
    pick, above_pick, clear_pick = (grasp_pose(config, arm, pick_xy, z) + dq_pick for z in heights(config))
    place, above_place, clear_place = (grasp_pose(config, arm, place_xy, z) + dq_place for z in heights(config))
    return [
        Segment("approach", clear_pick, opened),
        Segment("lower", above_pick, opened),
        Segment("descend", pick, opened),
        Segment("close", pick, closed, GRIPPER_TIME + GRIP_HOLD),
        Segment("lift", above_pick, closed),
        Segment("rise", clear_pick, closed),
        Segment("transfer", clear_place, closed),
        Segment("lower", above_place, closed),
        Segment("descend", place, closed),
        Segment("open", place, opened, GRIPPER_TIME),
        Segment("lift", above_place, opened),
        Segment("rise", clear_place, opened),
        Segment("retreat", park_pose(config, arm), opened),
    ]
