"""Self-calibration: where each arm's gripper really goes, learned from where the camera saw it put the block.

An arm nobody calibrated carefully puts its gripper off the point its IK aims
at: a base a few millimetres off, a base servo's zero a degree off, shoulder
and elbow zeros that lengthen or shorten the reach. Seen from the arm's
nominal base these are, to first order, a shift (dx, dy), a turn of the
azimuth dphi and a reach error a + b r:

    true(w) = base + (dx, dy) + (r (1 + b) + a) (cos(phi + dphi), sin(phi + dphi))

with (r, phi) the polar coordinates of w about the nominal base. A block put
down sits where the gripper really was (the closing fingers centre the
toothpick), so every placement the camera measures is a sample of true(w) at
the commanded w. The five numbers per arm are a MAP fit (least squares with a
Gaussian prior of the `wide` preset's scale, so one or two samples give a
sensible shift rather than a wild turn), and `aim` inverts the model in closed
form: the point to command so that the gripper reaches w.

The controller keeps its IK and pulse map; only its targets move. A move whose
block did not go (a missed grasp) teaches nothing and is not a sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# Prior sigmas: base shift (m), azimuth (rad), reach offset (m) and scale: a badly calibrated hobby cell.
PRIOR = np.array([0.006, 0.006, math.radians(2.5), 0.006, 0.03])
MEASUREMENT_STD = 0.003  # m: camera noise and how far off-centre the fingers may have held the toothpick
_TURNS = np.radians(np.linspace(-8.0, 8.0, 321))  # dphi candidates; the rest is linear given dphi


@dataclass(frozen=True)
class ArmModel:
    """true(w) of one arm: its nominal base and the five fitted numbers (dx, dy, dphi, a, b)."""

    base: np.ndarray
    params: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def true(self, w) -> np.ndarray:
        """Where the gripper goes when the controller aims at w (..., 2)."""
        dx, dy, dphi, a, b = self.params
        rel = np.asarray(w, float) - self.base
        r, phi = np.hypot(rel[..., 0], rel[..., 1]), np.arctan2(rel[..., 1], rel[..., 0])
        reach = r * (1 + b) + a
        return self.base + np.array([dx, dy]) + np.stack([reach * np.cos(phi + dphi), reach * np.sin(phi + dphi)], -1)

    def aim(self, w) -> np.ndarray:
        """The point to aim at so that the gripper reaches w: true(aim(w)) = w."""
        dx, dy, dphi, a, b = self.params
        rel = np.asarray(w, float) - self.base - np.array([dx, dy])
        rho, psi = np.hypot(rel[..., 0], rel[..., 1]), np.arctan2(rel[..., 1], rel[..., 0])
        r, phi = (rho - a) / (1 + b), psi - dphi
        return self.base + np.stack([r * np.cos(phi), r * np.sin(phi)], -1)


def fit(base, commanded, landed) -> ArmModel:
    """The MAP ArmModel for placements aimed at `commanded` (n, 2) that landed at `landed` (n, 2)."""
    base = np.asarray(base, float)
    commanded, landed = np.atleast_2d(commanded).astype(float), np.atleast_2d(landed).astype(float)
    if len(commanded) == 0:
        return ArmModel(base)
    rel = commanded - base
    r, phi = np.hypot(rel[:, 0], rel[:, 1]), np.arctan2(rel[:, 1], rel[:, 0])
    target = (landed - base).ravel()  # x0, y0, x1, y1, ...
    best = (np.inf, None)
    for dphi in _TURNS:
        c, s = np.cos(phi + dphi), np.sin(phi + dphi)
        # Given dphi, landed - base = (dx, dy) + (r + a + b r) (c, s): linear in (dx, dy, a, b).
        design = np.zeros((2 * len(r), 4))
        design[0::2, 0], design[1::2, 1] = 1.0, 1.0
        design[0::2, 2], design[1::2, 2] = c, s
        design[0::2, 3], design[1::2, 3] = r * c, r * s
        rhs = target - np.column_stack([r * c, r * s]).ravel()
        prior = PRIOR[[0, 1, 3, 4]]
        # Ridge: the prior as extra rows, both sides scaled by the measurement noise.
        a_aug = np.vstack([design / MEASUREMENT_STD, np.diag(1.0 / prior)])
        b_aug = np.concatenate([rhs / MEASUREMENT_STD, np.zeros(4)])
        x, *_ = np.linalg.lstsq(a_aug, b_aug, rcond=None)
        cost = float(np.sum((a_aug @ x - b_aug) ** 2) + (dphi / PRIOR[2]) ** 2)
        if cost < best[0]:
            best = (cost, np.array([x[0], x[1], dphi, x[2], x[3]]))
    return ArmModel(base, best[1])


class SelfCalibration:
    """The placements seen so far, per arm, and the aim they give."""

    def __init__(self, bases):
        self.bases = [np.asarray(b, float) for b in bases]
        self.samples: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in self.bases]
        self.models = [ArmModel(b) for b in self.bases]

    def add(self, arm: int, commanded, landed) -> None:
        self.samples[arm].append((np.asarray(commanded, float), np.asarray(landed, float)))
        aimed, seen = (np.array(v) for v in zip(*self.samples[arm]))
        self.models[arm] = fit(self.bases[arm], aimed, seen)

    def aim(self, arm: int, w) -> np.ndarray:
        return self.models[arm].aim(w)

    def count(self, arm: int) -> int:
        return len(self.samples[arm])
