"""AL5A kinematics with the gripper kept level, vectorised over numpy batches.

Joint angles q = (base, shoulder, elbow, wrist_pitch, wrist_roll), radians:
- base: turn about z from the direction the base faces (`BasePose.yaw`);
- shoulder: humerus elevation above the horizontal;
- elbow: forearm relative to humerus (negative bends down: elbow-up poses);
- wrist_pitch: gripper relative to forearm; the gripper is level when
  shoulder + elbow + wrist_pitch = 0, pointing radially away from the base;
- wrist_roll: turn of the square about the gripper axis; 0 keeps it level.

Because the gripper points radially, its yaw in the world is the azimuth of
the grasp point seen from the base, `phi_b(p)` (the paper's theta_b(x, y)),
and a block held by the toothpick turns with it. Every function here is pure
and takes arrays of points shaped (..., 2) or (..., 3).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import overload

import numpy as np
from numpy.typing import ArrayLike

from dualarm_sim.config import CellConfig

TWO_PI = 2.0 * np.pi


@overload
def wrap(angle: np.ndarray, period: float = TWO_PI) -> np.ndarray: ...
@overload
def wrap(angle: float | np.floating, period: float = TWO_PI) -> float: ...
def wrap(angle: float | np.floating | np.ndarray, period: float = TWO_PI) -> float | np.floating | np.ndarray:
    """Wrap angles to (-period/2, period/2]; the one angle-difference helper of the project."""
    half = 0.5 * period
    return half - (half - angle) % period  # the operator, not np.mod: as exact, and fast on scalars


@overload
def angle_error(a: np.ndarray, b: float | np.floating | np.ndarray, period: float = TWO_PI) -> np.ndarray: ...
@overload
def angle_error(a: float | np.floating, b: np.ndarray, period: float = TWO_PI) -> np.ndarray: ...
@overload
def angle_error(a: float | np.floating, b: float | np.floating, period: float = TWO_PI) -> float: ...
def angle_error(
    a: float | np.floating | np.ndarray, b: float | np.floating | np.ndarray, period: float = TWO_PI
) -> float | np.ndarray:
    """|a - b| on the circle of the given period (the block's symmetry), in [0, period/2]."""
    return abs(wrap(a - b, period))


def base_yaw(base_xy: np.ndarray, points: ArrayLike) -> np.ndarray:
    """phi_b(x, y): the world yaw of a level gripper whose grasp point is at `points`."""
    d = np.asarray(points)[..., :2] - base_xy
    return np.arctan2(d[..., 1], d[..., 0])


def relative_yaw(theta: float | np.ndarray, base_xy: np.ndarray, points: ArrayLike) -> np.ndarray:
    """theta - phi_b(x, y) (paper eq. III-B-2a): invariant under the arm's own pick-and-place."""
    return wrap(theta - base_yaw(base_xy, points))


@dataclass(frozen=True)
class Arm:
    """One AL5A at its base pose: the numbers the kinematics needs, from the cell."""

    base_xy: np.ndarray  # (2,)
    facing: float
    shoulder_height: float
    shoulder_offset: float
    humerus: float
    forearm: float
    wrist_to_grasp: float
    base_radius: float
    link_radius: float
    limits: np.ndarray  # (5, 2) joint (low, high)

    @classmethod
    def from_config(cls, config: CellConfig, arm: int) -> Arm:
        a, pose = config.arm, config.bases[arm]
        jl = a.joint_limits
        return cls(
            base_xy=np.array([pose.x, pose.y]),
            facing=pose.yaw,
            shoulder_height=a.shoulder_height,
            shoulder_offset=a.shoulder_offset,
            humerus=a.humerus,
            forearm=a.forearm,
            wrist_to_grasp=a.wrist_to_grasp,
            base_radius=a.base_radius,
            link_radius=a.link_radius,
            limits=np.array([jl.base, jl.shoulder, jl.elbow, jl.wrist_pitch, jl.wrist_roll]),
        )


def arms(config: CellConfig) -> tuple[Arm, Arm]:
    return Arm.from_config(config, 0), Arm.from_config(config, 1)


def _fixed_point(r: float, z: float, shape: tuple) -> np.ndarray:
    """The same (r, z) point repeated over a batch shape."""
    return np.broadcast_to(np.array([r, z]), shape + (2,))


def _planar_chain(arm: Arm, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Joint positions in the arm's vertical plane as (r, z): shoulder, elbow, wrist, grasp."""
    q1, q2, q3 = q[..., 1], q[..., 2], q[..., 3]
    shoulder = _fixed_point(arm.shoulder_offset, arm.shoulder_height, q1.shape)
    elbow = shoulder + arm.humerus * np.stack([np.cos(q1), np.sin(q1)], -1)
    wrist = elbow + arm.forearm * np.stack([np.cos(q1 + q2), np.sin(q1 + q2)], -1)
    pitch = q1 + q2 + q3
    grasp = wrist + arm.wrist_to_grasp * np.stack([np.cos(pitch), np.sin(pitch)], -1)
    return shoulder, elbow, wrist, grasp


def forward(arm: Arm, q: np.ndarray) -> dict[str, np.ndarray]:
    """World positions (..., 3) of shoulder, elbow, wrist and grasp point for joint angles q (..., 5)."""
    q = np.asarray(q, dtype=float)
    azimuth = arm.facing + q[..., 0]
    c, s = np.cos(azimuth)[..., None], np.sin(azimuth)[..., None]
    out = {}
    for name, rz in zip(("shoulder", "elbow", "wrist", "grasp"), _planar_chain(arm, q), strict=True):
        r, z = rz[..., :1], rz[..., 1:]
        out[name] = np.concatenate([arm.base_xy + r * np.concatenate([c, s], -1), z], -1)
    return out


_JACOBIAN_STEP = 1e-4  # rad, the finite difference of a joint correction's Jacobian
_DAMPING = 0.02  # m: damped least squares, so a correction near full reach stays small
# What a closed loop's correction turns: base, shoulder and elbow, each alone (the wrist left as it is). What is
# wrong on a hobby arm are its servos' zeros; turning those joints back by their errors puts the grasp point
# where it was aimed and the gripper level again, over every height of that end of the move.
SERVO_JOINTS = np.eye(5)[:3]


def joint_correction(
    arm: Arm, q: np.ndarray, error: np.ndarray, point: Callable[[np.ndarray], np.ndarray] | None = None
) -> np.ndarray:
    """The joint change (5,) of base, shoulder and elbow that moves `point(q)` (default the grasp point; a
    camera's reading of it, say) by `error` (3,, m) from joint angles q.

    Damped least squares; a joint the step would drive past its travel stops at its end (a servo would),
    and the others take what is left."""
    q = np.asarray(q, float)
    at_q = point if point is not None else (lambda x: forward(arm, x)["grasp"])
    basis = SERVO_JOINTS
    at = at_q(q)
    jac = np.stack([(at_q(q + _JACOBIAN_STEP * b) - at) / _JACOBIAN_STEP for b in basis], -1)
    lo, hi = arm.limits[:, 0], arm.limits[:, 1]
    free, step = [0, 1, 2], np.zeros(3)  # base, shoulder, elbow: column k drives joint k
    while free:
        j = jac[:, free]
        step[free] = 0.0
        rest = np.asarray(error, float) - jac @ step  # what the joints stopped at their travel leave the others
        step[free] = np.linalg.solve(j.T @ j + _DAMPING**2 * np.eye(len(free)), j.T @ rest)
        past = [k for k in free if not lo[k] <= q[k] + step[k] <= hi[k]]
        if not past:
            break
        for k in past:
            step[k] = np.clip(q[k] + step[k], lo[k], hi[k]) - q[k]
            free.remove(k)
    return step @ basis


@dataclass(frozen=True)
class IKSolution:
    q: np.ndarray  # (..., 5) joint angles (NaN where unreachable)
    reachable: np.ndarray  # (...,) the level-gripper pose exists (within the links' reach)


def inverse(arm: Arm, points: ArrayLike) -> IKSolution:
    """Level-gripper, elbow-up IK for grasp points (..., 3); joint limits are not applied here."""
    p = np.asarray(points, dtype=float)
    d = p[..., :2] - arm.base_xy
    r = np.hypot(d[..., 0], d[..., 1])
    q0 = wrap(np.arctan2(d[..., 1], d[..., 0]) - arm.facing)
    # The level gripper puts the wrist axis wrist_to_grasp behind the grasp point, at its height.
    dx = r - arm.wrist_to_grasp - arm.shoulder_offset
    dz = p[..., 2] - arm.shoulder_height
    l1, l2 = arm.humerus, arm.forearm
    cos_b = (dx * dx + dz * dz - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    reachable = (cos_b >= -1.0) & (cos_b <= 1.0)
    beta = np.arccos(np.clip(cos_b, -1.0, 1.0))
    q1 = np.arctan2(dz, dx) + np.arctan2(l2 * np.sin(beta), l1 + l2 * np.cos(beta))
    q2 = -beta
    q3 = -(q1 + q2)
    q = np.stack([q0, q1, q2, q3, np.zeros_like(q0)], -1)
    q = np.where(reachable[..., None], q, np.nan)
    return IKSolution(q=q, reachable=reachable)


def within_limits(arm: Arm, q: np.ndarray) -> np.ndarray:
    """Every joint inside its range (NaN counts as outside)."""
    q = np.asarray(q)
    return np.all((q >= arm.limits[:, 0] - 1e-12) & (q <= arm.limits[:, 1] + 1e-12), axis=-1)


def _segment_distance_2d(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Shortest distance between 2-D segments a0-a1 and b0-b1, batched over leading axes."""

    def point_segment(p: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> np.ndarray:
        v = s1 - s0
        t = np.clip(np.sum((p - s0) * v, -1) / np.maximum(np.sum(v * v, -1), 1e-300), 0.0, 1.0)
        return np.linalg.norm(p - (s0 + t[..., None] * v), axis=-1)

    def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    da, db = a1 - a0, b1 - b0
    d1, d2 = cross(db, a0 - b0), cross(db, a1 - b0)
    d3, d4 = cross(da, b0 - a0), cross(da, b1 - a0)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    dist = np.minimum.reduce(
        [point_segment(a0, b0, b1), point_segment(a1, b0, b1), point_segment(b0, a0, a1), point_segment(b1, a0, a1)]
    )
    return np.where(crossing, 0.0, dist)


def collision_free(arm: Arm, q: np.ndarray) -> np.ndarray:
    """No link below the table and no self-collision, on a capsule model of the links.

    The links and the base column all lie in the arm's vertical plane, so the
    capsule test is a 2-D segment distance in (r, z).
    """
    q = np.asarray(q, dtype=float)
    shoulder, elbow, wrist, grasp = _planar_chain(arm, q)
    rad = arm.link_radius
    above_table = np.minimum.reduce([elbow[..., 1], wrist[..., 1], grasp[..., 1]]) >= rad
    column0 = _fixed_point(0.0, 0.0, q.shape[:-1])
    column1 = _fixed_point(0.0, arm.shoulder_height, q.shape[:-1])
    clear_base = rad + arm.base_radius
    forearm_clear = _segment_distance_2d(elbow, wrist, column0, column1) >= clear_base
    gripper_clear = _segment_distance_2d(wrist, grasp, column0, column1) >= clear_base
    gripper_humerus = _segment_distance_2d(wrist, grasp, shoulder, elbow) >= 2 * rad
    return above_table & forearm_clear & gripper_clear & gripper_humerus


def grasp_feasible(config: CellConfig, arm: int, points: ArrayLike) -> np.ndarray:
    """Can `arm` hold the block's toothpick at `points` (..., 3) with a level gripper?

    Checks reach, joint limits, the table, self-collision, and that the block
    itself stays clear of both base columns.
    """
    p = np.asarray(points, dtype=float)
    model = Arm.from_config(config, arm)
    sol = inverse(model, p)
    ok = sol.reachable & within_limits(model, sol.q) & collision_free(model, np.nan_to_num(sol.q))
    block_reach = 0.5 * float(np.hypot(config.block.size[0], config.block.size[1]))
    for other in (0, 1):
        pose = config.bases[other]
        dist = np.hypot(p[..., 0] - pose.x, p[..., 1] - pose.y)
        ok &= dist >= config.arm.base_radius + block_reach
    return ok
