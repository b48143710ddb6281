"""Hand-eye self-calibration: where each arm's gripper really goes, learned from where the camera saw it.

An arm nobody calibrated carefully puts its gripper off the point its IK aims at: its base a few
millimetres off, its base, shoulder and elbow servos' zeros a few degrees off. The shoulder's and
elbow's errors also tilt the gripper off level, and with it the gripper's fiducial card, which the
camera reads as if it were level (`perception.eye.Eye.gripper`): a 6 deg tilt moves the reported grasp
point 5 mm. The model is the arm's own kinematics with five numbers added, the base's shift (dx, dy)
and the three servos' zero errors (d_base, d_shoulder, d_elbow):

    seen(q) = what a level-assuming sighting reports of the arm at joint angles q + d, its base shifted

Each time the camera sights the gripper held at commanded joint angles q (`Cell.calibrate_hand_eye`) it
gives a 3-D sample. The five numbers per arm are a MAP fit (Gauss-Newton on least squares with a
Gaussian prior of a badly calibrated hobby cell's scale, so one or two samples give a sensible
correction rather than a wild one). The controller then aims its IK at the target less the base's
shift and commands its joints less the servos' errors: the gripper goes where it was sent, level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from dualarm_sim.kinematics import Arm, forward

# Prior sigmas: base shift (m), the base, shoulder and elbow servos' zeros (rad).
PRIOR = np.array([0.006, 0.006, math.radians(2.5), math.radians(3.0), math.radians(3.0)])
MEASUREMENT_STD = 0.003  # m: the camera's noise on a sighting, with margin
_ITERATIONS = 12
_STEP = 1e-6  # the finite difference of the fit's Jacobian (m, rad)


@dataclass(frozen=True)
class HandEye:
    """One arm's fitted errors: (dx, dy, d_base, d_shoulder, d_elbow), m and rad."""

    params: np.ndarray = field(default_factory=lambda: np.zeros(5))

    @property
    def shift(self) -> np.ndarray:
        """Where the arm's base truly is, less where the controller believes it (m)."""
        return self.params[:2]

    @property
    def joints(self) -> np.ndarray:
        """(5,) rad the servos turn past what they are sent (the wrists' are not fitted)."""
        return np.array([*self.params[2:], 0.0, 0.0])

    def target(self, xy: np.ndarray) -> np.ndarray:
        """The point to aim the IK at for the gripper to reach xy: the base's shift taken back."""
        return np.asarray(xy, float) - self.shift


def sighted(arm: Arm, fiducial_to_grasp: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The grasp point (..., 3: x, y, height over the table) that a sighting of the gripper's fiducial reports
    for joint angles q (..., 5): the card's centre plus `fiducial_to_grasp` turned by the card's yaw only,
    as `Eye.gripper` reads it; off the true grasp point where the gripper pitches off level."""
    q = np.asarray(q, float)
    grasp = forward(arm, q)["grasp"]
    pitch = q[..., 1] + q[..., 2] + q[..., 3]
    fx, _, fz = np.asarray(fiducial_to_grasp, float)
    c, s = np.cos(pitch), np.sin(pitch)
    # The card sits at grasp - fx * forward - fz * up of the pitched gripper; the sighting adds (fx, fz) back.
    radial = fx * (1.0 - c) + fz * s
    height = -fx * s + fz * (1.0 - c)
    azimuth = arm.facing + q[..., 0]
    return grasp + np.stack([radial * np.cos(azimuth), radial * np.sin(azimuth), height], -1)


def _predicted(arm: Arm, fiducial_to_grasp: np.ndarray, q: np.ndarray, params: np.ndarray) -> np.ndarray:
    shifted = replace(arm, base_xy=arm.base_xy + params[:2])
    return sighted(shifted, fiducial_to_grasp, q + HandEye(params).joints)


def fit(arm: Arm, fiducial_to_grasp: np.ndarray, commanded: np.ndarray, seen: np.ndarray) -> HandEye:
    """The MAP HandEye of an arm held at joint angles `commanded` (n, 5) and sighted at `seen` (n, 3)."""
    commanded, seen = np.atleast_2d(commanded).astype(float), np.atleast_2d(seen).astype(float)
    if len(commanded) == 0:
        return HandEye()
    params = np.zeros(5)
    for _ in range(_ITERATIONS):
        at = _predicted(arm, fiducial_to_grasp, commanded, params)
        jac = np.stack(
            [
                (_predicted(arm, fiducial_to_grasp, commanded, params + _STEP * e) - at).ravel() / _STEP
                for e in np.eye(5)
            ],
            -1,
        )
        a = np.vstack([jac / MEASUREMENT_STD, np.diag(1.0 / PRIOR)])
        b = np.concatenate([(seen - at).ravel() / MEASUREMENT_STD, -params / PRIOR])
        step, *_ = np.linalg.lstsq(a, b, rcond=None)
        params = params + step
        if np.abs(step).max() < 1e-9:
            break
    return HandEye(params)
