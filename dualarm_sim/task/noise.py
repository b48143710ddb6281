"""The kinematic env's stochastic mode: how much a move and a measurement are off.

A noise profile (`assets/noise/*.toml`) says, per arm, how far a placed block
lands from the commanded point and how far its yaw is off, and how noisy the
camera's pose measurement is, and how often a move fails to carry the block
at all (a missed or dropped grasp: the block stays where it was). The yaw error of a placement may grow with the
base rotation the move made (a servo's error grows with its travel), and has a tail: a small share of
moves whose yaw error is drawn from a much wider normal. The
`dualarm fit-noise` fits these numbers to randomized physics (`wide_fitted`,
the default, to the `wide` preset); `nominal` is a hand-set profile of a
low-cost cell's scale of errors.

Randomness is drawn once per step as standard normals (`Draw`), so a recorded
draw replays a noisy step exactly (hindsight relabelling needs that); the
profile scales the draws.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import ndtr

from dualarm_sim.config import ASSETS_DIR, bounded, parse_table, read_toml

NOISE_DIR = ASSETS_DIR / "noise"
DEFAULT_PROFILE = "wide_fitted"  # `dualarm fit-noise --preset wide`: the randomized physics' errors
CLOSED_LOOP_PROFILE = "wide_closed_loop"  # `dualarm fit-noise --preset wide --closed-loop`: the same, camera-guided


@dataclass(frozen=True)
class Placement:
    """Where one arm's placed block lands: errors about the commanded point and yaw (1 sigma)."""

    position_std_mm: float = bounded(0.0, 0.0, 50.0)  # per horizontal axis
    yaw_std_deg: float = bounded(0.0, 0.0, 45.0)
    yaw_std_per_turn: float = bounded(0.0, 0.0, 1.0)  # extra yaw sigma per unit of base rotation (deg per deg)
    miss_probability: float = bounded(0.0, 0.0, 1.0)  # the move leaves the block where it was
    # The rare large yaw errors a normal leaves out (the block twisted as the fingers open or close):
    # with this probability a move's yaw error is drawn with the tail's sigma instead.
    yaw_tail_probability: float = bounded(0.0, 0.0, 1.0)
    yaw_tail_std_deg: float = bounded(0.0, 0.0, 90.0)


@dataclass(frozen=True)
class PlacementPerArm:
    left: Placement
    right: Placement


@dataclass(frozen=True)
class Sensor:
    """The camera's block pose measurement (1 sigma)."""

    position_std_mm: float = bounded(0.0, 0.0, 50.0)
    yaw_std_deg: float = bounded(0.0, 0.0, 45.0)

    def averaged(self, frames: int) -> Sensor:
        """The noise of the mean of `frames` independent frames of a block at rest."""
        scale = 1.0 / np.sqrt(frames)
        return Sensor(self.position_std_mm * scale, self.yaw_std_deg * scale)


@dataclass(frozen=True)
class NoiseProfile:
    placement: PlacementPerArm
    sensor: Sensor
    name: str = "custom"  # the file's stem, not a key of the file

    @property
    def hash(self) -> str:
        payload = asdict(self)
        payload.pop("name")
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]

    def placement_std(
        self, arm: ArrayLike, turn: ArrayLike, tail: ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(position sigma in m, yaw sigma in rad) of a placement by `arm` after a base rotation `turn` (rad).

        `tail`: a uniform draw per move; below the arm's tail probability the yaw sigma is the tail's
        (None: the normal part alone)."""
        left, right = self.placement.left, self.placement.right

        def per_arm(field: str) -> np.ndarray:
            return np.where(arm == 1, getattr(right, field), getattr(left, field))

        yaw = np.radians(per_arm("yaw_std_deg")) + per_arm("yaw_std_per_turn") * np.abs(turn)
        if tail is not None:
            yaw = np.where(tail < per_arm("yaw_tail_probability"), np.radians(per_arm("yaw_tail_std_deg")), yaw)
        return per_arm("position_std_mm") * 1e-3, yaw

    def yaw_outcome(self, arm: int, turn: float, residual: float, tolerance: float) -> tuple[float, float]:
        """Of a placement by `arm` after base rotation `turn` commanded `residual` (rad) off its goal yaw:
        (the chance its yaw lands within `tolerance`, E[|error|; error outside it]).

        Exact for the mixture of the normal part and the tail, where the errors stay well inside half the
        block's symmetry period (no wrap-around)."""
        placement = self.placement.right if arm == 1 else self.placement.left
        core_sigma = float(self.placement_std(np.asarray(arm), turn)[1])
        p_tail = placement.yaw_tail_probability
        hit = outside = 0.0
        for weight, sigma in ((1.0 - p_tail, core_sigma), (p_tail, np.radians(placement.yaw_tail_std_deg))):
            if weight > 0.0:
                h, o = _normal_outcome(residual, max(sigma, 1e-9), tolerance)
                hit, outside = hit + weight * h, outside + weight * o
        return hit, outside

    def miss_probability(self, arm: ArrayLike) -> np.ndarray:
        """The chance that a move by `arm` does not carry the block (it stays where it lay)."""
        return np.where(arm == 1, self.placement.right.miss_probability, self.placement.left.miss_probability)


def _normal_outcome(mean: float, sigma: float, tolerance: float) -> tuple[float, float]:
    """For x ~ N(mean, sigma^2): (P(|x| <= tolerance), E[|x|; |x| > tolerance])."""
    above, below = (tolerance - mean) / sigma, (-tolerance - mean) / sigma
    hit = float(ndtr(above) - ndtr(below))
    # E[x; x > t] = mean (1 - Phi(a)) + sigma phi(a), E[x; x < -t] = mean Phi(b) - sigma phi(b)
    density = np.exp(-0.5 * np.array([above, below]) ** 2) / np.sqrt(2 * np.pi)
    outside = mean * (1.0 - ndtr(above)) + sigma * density[0] - (mean * ndtr(below) - sigma * density[1])
    return hit, float(outside)


def load_noise_profile(path: str | Path | None = None) -> NoiseProfile:
    """A profile by path, or by name from assets/noise/ (default: wide_fitted); an omitted value is zero."""
    path = Path(path if path is not None else DEFAULT_PROFILE)
    if not path.suffix and not path.exists():
        path = NOISE_DIR / f"{path}.toml"
    raw = read_toml(path, "noise profile")
    raw.pop("name", None)
    return replace(parse_table(raw, NoiseProfile, path), name=path.stem)


class Draw(NamedTuple):
    """Standard-normal variates for one step of N tasks (or scalars for one task), and a uniform one."""

    place_xy: np.ndarray  # (..., 2)
    place_yaw: np.ndarray  # (...)
    sense_xy: np.ndarray  # (..., 2)
    sense_yaw: np.ndarray  # (...)
    miss: np.ndarray  # (...) uniform in [0, 1): below the miss probability, the move fails
    tail: np.ndarray  # (...) uniform in [0, 1): below the yaw tail's probability, the placement's yaw is a tail's


def draw(rng: np.random.Generator, n: int | None = None) -> Draw:
    """One step's randomness for n tasks (n None: one task, scalars)."""
    shape = () if n is None else (n,)
    z, u = rng.standard_normal(shape + (6,)), rng.random(shape + (2,))
    return Draw(z[..., 0:2], z[..., 2], z[..., 3:5], z[..., 5], u[..., 0], u[..., 1])


def calmed(d: Draw, calm: ArrayLike) -> Draw:
    """`d` with the tasks in `calm` given a draw that adds no noise: zero variates, and uniforms of 1, which
    no probability exceeds (no miss, no tail). A calm task's stochastic step is the noise-free one."""
    calm = np.asarray(calm, bool)
    return Draw(
        np.where(calm[..., None], 0.0, d.place_xy),
        np.where(calm, 0.0, d.place_yaw),
        np.where(calm[..., None], 0.0, d.sense_xy),
        np.where(calm, 0.0, d.sense_yaw),
        np.where(calm, 1.0, d.miss),
        np.where(calm, 1.0, d.tail),
    )


def is_calm(d: Draw) -> np.ndarray:
    """Which tasks' draws are `calmed` ones (a drawn uniform is below 1)."""
    return np.asarray(d.miss) >= 1.0
