"""The two fits as `dualarm fit-noise` and `dualarm fit-sensing` run them: collect, split, fit, write, check.

`fit_noise`: physics moves of a preset's cells, 70 % fitting the kinematic env's noise profile and 30 %
held out to check it (`noise_fit`); `fit_sensing`: rendered episodes, the fast sensing model fitted to
70 % and checked on the rest (`sensing_fit`). Each writes its file, reads it back and returns its figures.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.progress import Progress, quiet

if TYPE_CHECKING:
    from dualarm_sim.physics.randomization import Preset
    from dualarm_sim.sensing.sensing_model import SensingModel
    from dualarm_sim.task.noise import NoiseProfile

NOISE_FIT_SHARE = 0.7  # of the moves fitted; the rest held out


@dataclass(frozen=True)
class NoiseFit:
    """The fitted profile and the figures of `dualarm fit-noise --json` (`figures`)."""

    profile: NoiseProfile
    figures: dict[str, Any]


def fit_noise(
    config: CellConfig,
    preset: Preset,
    moves: int,
    seed: int,
    out: Path,
    closed_loop: bool = False,
    sensing: str = "model",
    progress: Progress = quiet,
) -> NoiseFit:
    """Fit a noise profile to `moves` physics moves of `preset`'s cells, write it to `out` (.toml, named by
    its stem) with a plot of the held-out check beside it."""
    from dualarm_sim.experiments.plots import noise_fit_figure
    from dualarm_sim.perception.eye import OBSERVATION_FRAMES
    from dualarm_sim.sensing import noise_fit
    from dualarm_sim.task.noise import load_noise_profile

    with progress(moves, f"moves in physics '{preset.name}'") as tick:
        errors = noise_fit.collect(config, preset, moves, seed, on_move=tick, closed_loop=closed_loop, sensing=sensing)
    n_fit = int(NOISE_FIT_SHARE * moves)
    fit, held = errors.subset(slice(0, n_fit)), errors.subset(slice(n_fit, None))
    profile = noise_fit.fit_profile(fit, preset, out.stem)
    loop = " --closed-loop" if closed_loop else ""
    header = (
        f"Noise profile fitted by `dualarm fit-noise --preset {preset.name} --moves {moves} "
        f"--seed {seed}{loop}`\nto randomized physics ({n_fit} moves; {moves - n_fit} held out).\n"
        "Sensor noise: the preset's sensing parameters (their mean, on one frame), not fitted,\n"
        f"over the square root of the {OBSERVATION_FRAMES} frames an observation averages."
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(noise_fit.profile_toml(profile, header))
    load_noise_profile(out)  # what was written reads back
    samples = noise_fit.held_out_samples(profile, held, seed + 1)
    check = {**noise_fit.held_out_check(samples), "miss_rate": noise_fit.held_out_misses(profile, held)}
    plot = noise_fit_figure(
        samples,
        out.with_name(f"{out.stem}_fit.png"),
        f"Noise profile '{profile.name}' against randomized physics '{preset.name}'",
    )
    figures = {
        "preset": preset.name,
        "moves": moves,
        "fit_moves": n_fit,
        "closed_loop": closed_loop,
        "placed_rate": float(np.mean(errors.placed)),
        "profile": {
            "left": dataclasses.asdict(profile.placement.left),
            "right": dataclasses.asdict(profile.placement.right),
            "sensor": dataclasses.asdict(profile.sensor),
        },
        "held_out": check,
        "files": [str(out), str(plot)],
    }
    return NoiseFit(profile, figures)


@dataclass(frozen=True)
class SensingFit:
    """The fitted model, the episodes fitted and held out, and the figures of `dualarm fit-sensing --json`."""

    model: SensingModel
    fit_episodes: int
    held_episodes: int
    figures: dict[str, Any]


def fit_sensing(
    config: CellConfig,
    preset: Preset,
    episodes: int,
    seed: int,
    out: Path | None = None,
    workers: int = 1,
    ray: str | None = None,
    progress: Progress = quiet,
) -> SensingFit:
    """Fit the sensing model to `episodes` rendered episodes of `preset`'s cells and write it to `out`
    (default assets/sensing/<preset>.toml, which the physics env's model sensing reads)."""
    from dualarm_sim.sensing import sensing_fit
    from dualarm_sim.sensing.sensing_model import SENSING_DIR, load_sensing_model, save_sensing_model

    out = out if out is not None else SENSING_DIR / f"{preset.name}.toml"
    with progress(episodes, f"rendered episodes of '{preset.name}' cells") as tick:
        looks = sensing_fit.collect(config, preset, episodes, seed, workers, ray, on_episode=tick)
    fit, held = sensing_fit.split(looks)
    command = f"dualarm fit-sensing --preset {preset.name} --episodes {episodes} --seed {seed}"
    model = sensing_fit.fit_model(fit, preset.name, command)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_sensing_model(model, out)
    load_sensing_model(out)  # what was written reads back
    check = sensing_fit.held_out_check(model, held, seed + 1)
    figures = {
        "preset": preset.name,
        "episodes": episodes,
        "fit_episodes": len(fit),
        "seed": seed,
        "model": dataclasses.asdict(model),
        "held_out": check,
        "files": [str(out)],
    }
    return SensingFit(model, len(fit), len(held), figures)
