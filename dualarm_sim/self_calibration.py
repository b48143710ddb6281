"""Self-calibration: where each arm's gripper really goes, learned from where the camera saw the gripper.

An arm nobody calibrated carefully puts its gripper off the point its IK aims
at: a base a few millimetres off, a base servo's zero a degree off, shoulder
and elbow zeros that lengthen or shorten the reach. Seen from the arm's
nominal base these are, to first order, a shift (dx, dy), a turn of the
azimuth dphi and a reach error a + b r:

    true(w) = base + (dx, dy) + (r (1 + b) + a) (cos(phi + dphi), sin(phi + dphi))

with (r, phi) the polar coordinates of w about the nominal base. Each time
the camera sights the gripper held at a commanded w (`physics.hand_eye`) it
gives a sample of true(w). The five numbers per arm are a MAP fit (least squares with a
Gaussian prior of the `wide` preset's scale, so one or two samples give a
sensible shift rather than a wild turn), and `aim` inverts the model in closed
form: the point to command so that the gripper reaches w.

The controller keeps its IK and pulse map; only its targets move.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# Prior sigmas: base shift (m), azimuth (rad), reach offset (m) and scale: a badly calibrated hobby cell.
PRIOR = np.array([0.006, 0.006, math.radians(2.5), 0.006, 0.03])
MEASUREMENT_STD = 0.003  # m: the camera's noise on a sighting, with margin
_TURNS = np.radians(np.linspace(-8.0, 8.0, 321))  # dphi candidates; the rest is linear given dphi


@dataclass(frozen=True)
class ArmModel:
    """true(w) of one arm: its nominal base and the five fitted numbers (dx, dy, dphi, a, b)."""

    base: np.ndarray
    params: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def true(self, w: np.ndarray) -> np.ndarray:
        """Where the gripper goes when the controller aims at w (..., 2)."""
        dx, dy, dphi, a, b = self.params
        r, phi = _polar(np.asarray(w, float) - self.base)
        reach = r * (1 + b) + a
        return self.base + np.array([dx, dy]) + np.stack([reach * np.cos(phi + dphi), reach * np.sin(phi + dphi)], -1)

    def aim(self, w: np.ndarray) -> np.ndarray:
        """The point to aim at so that the gripper reaches w: true(aim(w)) = w."""
        dx, dy, dphi, a, b = self.params
        rho, psi = _polar(np.asarray(w, float) - self.base - np.array([dx, dy]))
        r, phi = (rho - a) / (1 + b), psi - dphi
        return self.base + np.stack([r * np.cos(phi), r * np.sin(phi)], -1)


def _polar(rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.hypot(rel[..., 0], rel[..., 1]), np.arctan2(rel[..., 1], rel[..., 0])


def fit(base: np.ndarray, commanded: np.ndarray, seen: np.ndarray) -> ArmModel:
    """The MAP ArmModel for the gripper aimed at `commanded` (n, 2) and seen at `seen` (n, 2)."""
    base = np.asarray(base, float)
    commanded, seen = np.atleast_2d(commanded).astype(float), np.atleast_2d(seen).astype(float)
    if len(commanded) == 0:
        return ArmModel(base)
    r, phi = _polar(commanded - base)
    target = (seen - base).ravel()  # x0, y0, x1, y1, ...
    prior_rows = np.diag(1.0 / PRIOR[[0, 1, 3, 4]])  # ridge: the prior of (dx, dy, a, b) as extra rows
    best: tuple[float, np.ndarray | None] = (np.inf, None)
    for dphi in _TURNS:
        c, s = np.cos(phi + dphi), np.sin(phi + dphi)
        # Given dphi, seen - base = (dx, dy) + (r + a + b r) (c, s): linear in (dx, dy, a, b).
        design = np.zeros((2 * len(r), 4))
        design[0::2, 0], design[1::2, 1] = 1.0, 1.0
        design[0::2, 2], design[1::2, 2] = c, s
        design[0::2, 3], design[1::2, 3] = r * c, r * s
        rhs = target - np.column_stack([r * c, r * s]).ravel()
        a_aug = np.vstack([design / MEASUREMENT_STD, prior_rows])
        b_aug = np.concatenate([rhs / MEASUREMENT_STD, np.zeros(4)])
        x, *_ = np.linalg.lstsq(a_aug, b_aug, rcond=None)
        cost = float(np.sum((a_aug @ x - b_aug) ** 2) + (dphi / PRIOR[2]) ** 2)
        if cost < best[0]:
            best = (cost, np.array([x[0], x[1], dphi, x[2], x[3]]))
    assert best[1] is not None  # every dphi gives a finite cost
    return ArmModel(base, best[1])
