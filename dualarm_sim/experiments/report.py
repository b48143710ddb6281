"""A policy's report on a task set, and the planner's: the Python API of `dualarm eval`, `record` and `plan
--episodes`.

`evaluate_policy` plays a policy (`evaluation.run_tasks`), adds the planner's optimum on the same tasks and the
plots; `record` plays it into a Rerun file (`open_recording`); `planner_statistics` plays the planner alone.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dualarm_sim.experiments.evaluation import EvalSettings, Evaluation, run_tasks
from dualarm_sim.progress import Progress, quiet
from dualarm_sim.task.planner import DEFAULT_MAX_MOVES, PlannerPolicy

if TYPE_CHECKING:
    from dualarm_sim.config import CellConfig
    from dualarm_sim.experiments.policies import Choice
    from dualarm_sim.experiments.recording import Recording, RecordingSummary


def planner_statistics(
    config: CellConfig,
    arch: str,
    episodes: int,
    seed: int,
    max_moves: int = DEFAULT_MAX_MOVES,
    progress: Progress = quiet,
) -> dict:
    """The planner as a closed-loop policy on the fixed task set of (arch, seed, episodes), in the kinematic env."""
    result = run_tasks(
        functools.partial(PlannerPolicy, max_moves=max_moves),
        arch,
        config,
        seed,
        episodes,
        label=f"planner, architecture {arch}",
        progress=progress,
    )
    return {"arch": arch, "seed": seed, "max_moves": max_moves, **result.summary()}


def open_recording(
    path: Path,
    config: CellConfig,
    physics: bool,
    name: str,
    fps: float | None = None,
    camera_fps: float | None = None,
    looks: bool = False,
) -> Recording:
    """A Rerun recording of the episodes a task set runs (the default frame rates unless given; `looks`: the
    controller looks at rendered frames, which the recording draws with what perception found)."""
    from dualarm_sim.experiments.recording import DEFAULT_CAMERA_FPS, DEFAULT_FPS, Recording

    return Recording(
        path,
        config,
        physics=physics,
        fps=DEFAULT_FPS if fps is None else fps,
        camera_fps=DEFAULT_CAMERA_FPS if camera_fps is None else camera_fps,
        name=name,
        looks=looks,
    )


@dataclass(frozen=True)
class Report:
    """`evaluate_policy`'s figures: the policy's summary (with its settings and files), the planner's on the
    same tasks (None when not run) and the plots written."""

    summary: dict
    optimum: dict | None
    plots: list[Path]


def evaluate_policy(
    policy: Choice,
    config: CellConfig,
    seed: int,
    episodes: int,
    out: Path | str,
    settings: EvalSettings = EvalSettings(),
    with_optimum: bool = True,
    record: Path | None = None,
    progress: Progress = quiet,
) -> Report:
    """A policy on a fixed task set, the planner on the same tasks (`with_optimum`), the moves and outcome
    plots in `out`; `record`: a Rerun recording of the policy's episodes."""
    world = settings.describe()
    recording = (
        open_recording(
            record,
            config,
            settings.physics,
            f"eval {policy.name}, seed {seed}",
            looks=settings.physics and settings.sensing == "rendered",
        )
        if record
        else None
    )
    try:
        runs = {
            policy.name: run_tasks(
                policy.make,
                policy.arch,
                config,
                seed,
                episodes,
                settings,
                policy.terms,
                f"evaluating {policy.name}{world}",
                progress,
                recording,
            )
        }
    finally:
        recorded = recording.close() if recording else None
    if with_optimum:
        runs["planner (optimum)"] = run_tasks(
            PlannerPolicy,
            policy.arch,
            config,
            seed,
            episodes,
            settings,
            label=f"planner on the same tasks{world}",
            progress=progress,
        )
    summaries = {k: r.summary() for k, r in runs.items()}
    summary, optimum = summaries[policy.name], summaries.get("planner (optimum)")
    summary["decision_latency_us"] = float(np.median(runs[policy.name].decision_seconds) * 1e6)  # batch 1, CPU
    plots = _plots(runs, summaries, Path(out), policy.arch)
    summary.update(_what_ran(policy, seed, settings))
    summary["planner_mean_moves"] = (optimum or summary)["mean_moves"]
    summary["files"] = [str(f) for f in plots]
    if recorded:
        summary["recording"] = recorded.as_dict()
        summary["files"].append(str(recorded.path))
    return Report(summary, optimum, plots)


def _plots(runs: dict[str, Evaluation], summaries: dict[str, dict], out: Path, arch: str) -> list[Path]:
    """The moves per episode and the outcomes of every run, side by side, as two pictures in `out`."""
    from dualarm_sim.experiments.plots import moves_boxplot, outcome_bars

    out.mkdir(parents=True, exist_ok=True)
    return [
        moves_boxplot(
            {k: [e.moves for e in r.episodes] for k, r in runs.items()},
            out / "eval_moves.png",
            f"Moves per episode, architecture {arch}",
        ),
        outcome_bars(
            {k: v["outcomes"] for k, v in summaries.items()},
            out / "eval_outcomes.png",
            f"Outcomes, architecture {arch}",
        ),
    ]


def _what_ran(policy: Choice, seed: int, settings: EvalSettings) -> dict:
    """An evaluation's summary fields that say which policy ran, on which tasks, and where."""
    return {
        "arch": policy.arch,
        "policy": policy.spec,
        "final_margin_deg": round(policy.terms.final_margin_deg, 6),  # architecture a's rule; 0: the paper's
        "seed": seed,
        "env": settings.env,
        "perturb": settings.perturb,
        "closed_loop": settings.closed_loop,
        "sensing": settings.sensing,
        "noise": None if settings.noise is None else settings.noise.name,
    }


def record(
    policy: Choice,
    config: CellConfig,
    seed: int,
    episodes: int,
    path: Path,
    settings: EvalSettings = EvalSettings(env="physics"),
    fps: float | None = None,
    camera_fps: float | None = None,
    progress: Progress = quiet,
) -> tuple[dict, RecordingSummary]:
    """A policy's episodes, headless, into a Rerun .rrd file: (the evaluation's summary, the recording's)."""
    recording = open_recording(
        path,
        config,
        settings.physics,
        f"{policy.name}, seed {seed},{settings.describe()}",
        fps,
        camera_fps,
        looks=settings.physics and settings.sensing == "rendered",
    )
    try:
        result = run_tasks(
            policy.make,
            policy.arch,
            config,
            seed,
            episodes,
            settings,
            policy.terms,
            f"recording {policy.name} in {settings.env}",
            progress,
            recording,
        )
    finally:
        recorded = recording.close()
    return result.summary(), recorded
