"""Hand-eye self-calibration: where each arm's gripper really goes, learned from where the camera saw it.

An arm nobody calibrated carefully puts its gripper off the point its IK aims at: its base a few
millimetres off, its base, shoulder and elbow servos' zeros a few degrees off. The shoulder's and
elbow's errors also tilt the gripper off level, and with it the gripper's fiducial card, which the
camera reads as if it were level (`perception.eye.Eye.gripper`): a 6 deg tilt moves the reported grasp
point 5 mm. The model is the arm's own kinematics with five numbers added, the base's shift (dx, dy)
and the three servos' zero errors (d_base, d_shoulder, d_elbow):

    seen(q) = what a level-assuming sighting reports of the arm at joint angles q + d, its base shifted

Each time the camera sights the gripper held at commanded joint angles q (`Cell.calibrate_hand_eye`) it
gives a 3-D sample. The five numbers per arm are `arm_fit.fit`'s (the fit `dualarm identify` makes of
every parameter), its MAP prior of a badly calibrated hobby cell's scale holding one or two samples to a
sensible correction rather than a wild one. The controller then aims its IK at the target less the base's
shift and commands its joints less the servos' errors: the gripper goes where it was sent, level.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dualarm_sim.cell import arm_fit
from dualarm_sim.config import ARMS
from dualarm_sim.task.kinematics import Arm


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


def fit(arm: Arm, fiducial_to_grasp: np.ndarray, commanded: np.ndarray, seen: np.ndarray, index: int = 0) -> HandEye:
    """The MAP HandEye of arm `index` (`arm`, as the controller believes it) held at joint angles `commanded`
    (n, 5) and sighted at `seen` (n, 3)."""
    names = [f"{ARMS[index]}.{k}" for k in arm_fit.HAND_EYE]
    fitted = arm_fit.fit([arm, arm], fiducial_to_grasp, [arm_fit.Sightings.bare(index, commanded, seen)], names)
    return HandEye(np.array([fitted.get(n) for n in names]))
