"""The same tasks in every env, and across one randomization parameter: the Python API of `dualarm compare`
and `dualarm sweep`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from dualarm_sim.experiments.evaluation import EvalSettings, run_tasks
from dualarm_sim.experiments.report import open_recording
from dualarm_sim.progress import Progress, quiet

if TYPE_CHECKING:
    from dualarm_sim.config import CellConfig
    from dualarm_sim.experiments.policies import Choice
    from dualarm_sim.physics.randomization import Preset
    from dualarm_sim.task.noise import NoiseProfile


@dataclass(frozen=True)
class CompareSettings:
    """The envs `compare` plays: kinematic (exact, and with `noise`), the nominal physics cell and cells drawn
    from `preset`; with `perturb` also the nominal cell perturbed by hand, with `self_calibrate` also the
    randomized cells calibrating themselves first. `physics`: how every physics run moves, senses and
    spreads (its closed loop, sensing, workers and ray)."""

    noise: NoiseProfile
    preset: Preset
    perturb: float = 0.0
    self_calibrate: int = 0
    physics: EvalSettings = EvalSettings("physics")

    def runs(self) -> dict[str, EvalSettings]:
        physics = self.physics
        runs = {
            "kinematic": EvalSettings(),
            "kinematic_randomized": EvalSettings(noise=self.noise),
            "physics_nominal": physics,
            "physics_wide": dataclasses.replace(physics, randomize=self.preset),
        }
        if self.perturb:
            runs["physics_perturbed"] = dataclasses.replace(physics, perturb=self.perturb)
        if self.self_calibrate:
            runs["physics_wide_calibrated"] = dataclasses.replace(
                physics, randomize=self.preset, self_calibrate=self.self_calibrate
            )
        return runs


def compare(
    policy: Choice,
    config: CellConfig,
    seed: int,
    episodes: int,
    settings: CompareSettings,
    record: Path | None = None,
    progress: Progress = quiet,
    plot: tuple[Path, str] | None = None,
) -> tuple[dict[str, dict], list[str]]:
    """One policy on the task set of (arch, seed, episodes) in each env of `settings`: (summary per env,
    files); `record`: a Rerun recording of the randomized physics episodes; `plot`: (path, title) of the
    figure of the envs' figures side by side (the first file)."""
    results: dict[str, dict] = {}
    files: list[str] = []
    for env_name, run in settings.runs().items():
        recording = None
        if record is not None and env_name == "physics_wide":  # the hooks run here: one process
            recording = open_recording(record, config, True, f"{policy.name}, seed {seed}, physics wide")
        try:
            results[env_name] = run_tasks(
                policy.make,
                policy.arch,
                config,
                seed,
                episodes,
                run,
                policy.terms,
                f"{policy.name} in {env_name}",
                progress,
                recording,
            ).summary()
        finally:
            if recording is not None:
                files.append(str(recording.close().path))
    if plot is not None:
        from dualarm_sim.experiments.plots import compare_figure

        files.insert(0, str(compare_figure(results, *plot)))
    return results, files


SWEPT = ("success_rate", "mean_moves", "orientation_error_deg", "outcomes", "unstable_episodes")


def sweep(
    policy: Choice,
    config: CellConfig,
    seed: int,
    episodes: int,
    preset: Preset,
    param: str,
    values: Sequence[float],
    settings: EvalSettings = EvalSettings("physics"),
    progress: Progress = quiet,
) -> list[dict]:
    """The policy in physics cells of `preset` with `param` held at each of `values` in turn: one point each."""
    from dualarm_sim.physics.randomization import PARAMETERS

    presets = [preset.with_fixed(param, v) for v in values]  # every value checked before any run
    unit = PARAMETERS[param].unit
    points = []
    for value, fixed in zip(values, presets, strict=True):
        r = run_tasks(
            policy.make,
            policy.arch,
            config,
            seed,
            episodes,
            dataclasses.replace(settings, randomize=fixed),
            policy.terms,
            f"{policy.name}, {param} = {value:g} {unit}",
            progress,
        ).summary()
        points.append({"value": value, **{k: r[k] for k in SWEPT}})
    return points
