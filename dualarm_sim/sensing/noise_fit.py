"""`dualarm fit-noise`: learn the kinematic env's stochastic mode from randomized physics.

Moves are run in the physics cell, each under its own domain-randomization
variation (drawn from the seed), and compared with the kinematic model's
prediction. Per arm, the placement position error is fitted as an isotropic
normal (sigma per axis) and the yaw error as a normal whose sigma grows
linearly with the base rotation of the move, sigma = a + b |turn| (a
robust fit, see `_fit_yaw`), with a tail: a share of moves whose yaw error
is a much wider normal's (`_fit_tail`); a move that did not put the block down standing
within two grid spacings of its target is a miss, and the share of misses is
the arm's miss probability (the stochastic mode then leaves the block where it
lay: most misses in the physics are grasps that never lifted it). The
camera noise is the preset's own sensing parameters (their mean, on one frame),
averaged over the frames of an observation (`OBSERVATION_FRAMES`): the physics
measures poses exactly, so it cannot be fitted here. Held-out moves check the
fit: the two-sample Kolmogorov-Smirnov statistic between the physics errors
and errors drawn from the fitted profile at the same arms and turns.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import stats

from dualarm_sim.cell.interface import Guide
from dualarm_sim.config import CellConfig
from dualarm_sim.perception.eye import OBSERVATION_FRAMES
from dualarm_sim.physics.check import grasp_succeeded, random_moves
from dualarm_sim.physics.randomization import PARAMETERS, Preset
from dualarm_sim.physics.sensing import senses_for
from dualarm_sim.physics.simulation import randomized_cell
from dualarm_sim.sensing.sensing_model import SensingModel
from dualarm_sim.task.noise import NoiseProfile, Placement, PlacementPerArm, Sensor


@dataclass(frozen=True)
class MoveErrors:
    """Arrays over moves: the arm, its base rotation (rad), position error (m, (n, 2)), yaw error (rad)."""

    arm: np.ndarray
    turn: np.ndarray
    position: np.ndarray
    yaw: np.ndarray
    placed: np.ndarray  # the move put the block down standing, near its target

    def subset(self, which: np.ndarray | slice) -> MoveErrors:
        return MoveErrors(self.arm[which], self.turn[which], self.position[which], self.yaw[which], self.placed[which])


def collect(
    config: CellConfig,
    preset: Preset,
    n: int,
    seed: int,
    on_move: Callable[[], None] | None = None,
    closed_loop: bool = False,
    sensing: str = "model",
) -> MoveErrors:
    """n random feasible moves, each in a variation of `preset` drawn from (seed, move); with
    `closed_loop`, camera-guided (`physics.simulation.Guide`), sensing the gripper as `sensing` says
    (`physics.sensing`)."""
    arms, turns, pos, yaw, placed = [], [], [], [], []
    model = SensingModel.for_preset(preset)
    for k, (arm, pick, place, start_yaw) in enumerate(random_moves(config, n, seed)):
        v = preset.draw(np.random.default_rng([seed, k]))
        cell = randomized_cell(config, v)
        if closed_loop:
            cell.guide, cell.senses = Guide(), senses_for(sensing, cell, config, v, k, model)
        cell.reset(pick, start_yaw, seed=k)
        r = cell.pick_and_place(arm, pick, place)
        if cell.senses is not None:
            cell.senses.close()
        arms.append(arm)
        turns.append(r.turn)
        pos.append(r.after.xy - place)
        yaw.append(r.yaw_error)
        placed.append(grasp_succeeded(r, 2 * config.task.grid_spacing))
        if on_move:
            on_move()
    return MoveErrors(np.array(arms), np.array(turns), np.array(pos), np.array(yaw), np.array(placed))


_MEDIAN_ABS_Z = 0.6745  # median of |z| for a standard normal


def _fit_yaw(err: np.ndarray, turn: np.ndarray) -> tuple[float, float]:
    """(a, b) of sigma = a + b |turn| under which the yaw errors look standard normal.

    Robust on purpose: the physics has rare large errors (a block dragged by a finger),
    which a likelihood fit would turn into a sigma many times the typical error. For each
    slope b, a makes the median standardized error the normal's; the b kept maximises a
    normal likelihood whose penalty is capped at 3 sigma.
    """
    t = np.abs(turn)
    best = (float(np.median(np.abs(err)) / _MEDIAN_ABS_Z), 0.0, np.inf)
    for b in np.linspace(0.0, 0.2, 81):
        lo, hi = 1e-7, float(np.max(np.abs(err))) / _MEDIAN_ABS_Z + 1e-6
        if np.median(np.abs(err) / (lo + b * t)) < _MEDIAN_ABS_Z:
            continue  # the slope alone already spreads more than the errors do
        for _ in range(60):  # bisection: the median standardized error falls as a grows
            a = 0.5 * (lo + hi)
            lo, hi = (a, hi) if np.median(np.abs(err) / (a + b * t)) > _MEDIAN_ABS_Z else (lo, a)
        sigma = a + b * t
        # A normal likelihood whose penalty stops growing at 3 sigma: rare drags do not steer the slope.
        cost = float(np.sum(np.log(sigma) + 0.5 * np.minimum((err / sigma) ** 2, 9.0)))
        if cost < best[2]:
            best = (float(a), float(b), cost)
    return best[0], best[1]


def _fit_tail(err: np.ndarray, sigma: np.ndarray) -> tuple[float, float]:
    """(probability, sigma in rad) of the tail beside the fitted normal part (per-move `sigma`): the
    two-component normal mixture's EM with the normal part held. (0, 0) when there is no tail to see:
    too few errors outside 3 sigma for a normal's 0.3 % to account for them."""
    if np.sum(np.abs(err) > 3 * sigma) < 2:
        return 0.0, 0.0
    p, tail = 0.05, 4.0 * float(np.median(sigma))
    for _ in range(200):
        core = (1 - p) * stats.norm.pdf(err, scale=sigma)
        wide = p * stats.norm.pdf(err, scale=tail)
        r = wide / (core + wide)
        p, tail = float(r.mean()), max(float(np.sqrt(np.sum(r * err**2) / max(np.sum(r), 1e-12))), 1e-6)
    return (p, tail) if tail > 2 * float(np.median(sigma)) else (0.0, 0.0)


def fit_profile(errors: MoveErrors, preset: Preset, name: str) -> NoiseProfile:
    """The stochastic mode's profile that matches the errors of the placed moves, per arm."""
    per_arm = []
    for arm in (0, 1):
        tried = errors.arm == arm
        e = errors.subset(tried & errors.placed)
        if len(e.arm) < 5:
            raise ValueError(f"only {len(e.arm)} placed moves of arm {arm}: run more moves to fit it")
        # Robust, as the yaw: the median distance of a 2-D normal is sigma sqrt(2 ln 2).
        position_std = float(np.median(np.linalg.norm(e.position, axis=1)) / math.sqrt(2 * math.log(2)))
        a, b = _fit_yaw(e.yaw, e.turn)
        tail_p, tail_std = _fit_tail(e.yaw, a + b * np.abs(e.turn))
        per_arm.append(
            Placement(
                position_std_mm=1e3 * position_std,
                yaw_std_deg=math.degrees(a),
                yaw_std_per_turn=b,
                miss_probability=1.0 - len(e.arm) / int(tried.sum()),
                yaw_tail_probability=tail_p,
                yaw_tail_std_deg=math.degrees(tail_std),
            )
        )
    sensing = {k: preset.distributions.get(f"sensing.{k}") for k in ("position_noise_mm", "yaw_noise_deg")}

    def mean(key: str) -> float:
        dist = sensing[key]
        if dist is None:
            return PARAMETERS[f"sensing.{key}"].nominal
        return (
            dist.value
            if dist.kind == "fixed"
            else (dist.mean if dist.kind == "normal" else 0.5 * (dist.low + dist.high))
        )

    frame = Sensor(mean("position_noise_mm"), mean("yaw_noise_deg"))
    return NoiseProfile(PlacementPerArm(*per_arm), frame.averaged(OBSERVATION_FRAMES), name)


def sample_errors(
    profile: NoiseProfile, arm: np.ndarray, turn: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(position error (n, 2) m, yaw error (n,) rad) the stochastic mode draws for these moves."""
    pos_std, yaw_std = profile.placement_std(arm, turn, rng.random(len(arm)))
    return pos_std[:, None] * rng.standard_normal((len(arm), 2)), yaw_std * rng.standard_normal(len(arm))


def held_out_samples(profile: NoiseProfile, errors: MoveErrors, seed: int) -> dict:
    """Physics errors of the placed moves beside the fitted stochastic mode's at the same arms and turns:
    {"position_error_mm": (physics, model), "yaw_error_deg": (physics, model)}, magnitudes and signed yaws."""
    e = errors.subset(errors.placed)
    reps = 20  # the model side drawn several times per move: its sample is then not the noisy one
    pos, yaw = sample_errors(profile, np.repeat(e.arm, reps), np.repeat(e.turn, reps), np.random.default_rng(seed))
    return {
        "position_error_mm": (1e3 * np.linalg.norm(e.position, axis=1), 1e3 * np.linalg.norm(pos, axis=1)),
        "yaw_error_deg": (np.degrees(e.yaw), np.degrees(yaw)),
    }


def held_out_check(samples: dict) -> dict:
    """Two-sample KS statistics, physics against the fitted stochastic mode, on moves not used to fit."""
    out = {}
    for key, (physics, model) in samples.items():
        ks = stats.ks_2samp(physics, model)
        out[key] = {
            "ks_statistic": float(ks.statistic),
            "p_value": float(ks.pvalue),
            "physics_median_abs": float(np.median(np.abs(physics))),
            "model_median_abs": float(np.median(np.abs(model))),
        }
    return out


def held_out_misses(profile: NoiseProfile, errors: MoveErrors) -> dict:
    """The share of moves that missed, in the physics and as the fitted profile expects for the same arms."""
    return {
        "physics": float(1.0 - np.mean(errors.placed)),
        "model": float(np.mean(profile.miss_probability(errors.arm))),
    }


def profile_toml(profile: NoiseProfile, header: str) -> str:
    """The profile as a file `load_noise_profile` reads."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()] + [""]
    for side in ("left", "right"):
        p = getattr(profile.placement, side)
        lines += [
            f"[placement.{side}]",
            f"position_std_mm = {p.position_std_mm:.4f}",
            f"yaw_std_deg = {p.yaw_std_deg:.4f}",
            f"yaw_std_per_turn = {p.yaw_std_per_turn:.4f}",
            f"miss_probability = {p.miss_probability:.4f}",
            f"yaw_tail_probability = {p.yaw_tail_probability:.4f}",
            f"yaw_tail_std_deg = {p.yaw_tail_std_deg:.4f}",
            "",
        ]
    lines += [
        "[sensor]",
        f"position_std_mm = {profile.sensor.position_std_mm:.4f}",
        f"yaw_std_deg = {profile.sensor.yaw_std_deg:.4f}",
        "",
    ]
    return "\n".join(lines)
