"""`dualarm fit-sensing`: the fast sensing model fitted to rendered sensing, and checked on held-out cells.

Rendered episodes of a preset's cells (the exact planner playing, every move camera-guided and the
cell self-calibrated first, so that every sense is used as an evaluation uses it) log each look's
error against the truth (`physics.sensing`). The first 70 % of the episodes fit the model
(`sensing_model.fit`, per sense); the other 30 % are held out: the model, drawn over cells with the
same numbers of looks, must give the same distributions of errors (two-sample Kolmogorov-Smirnov, per
axis) and the same share refused.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import ks_2samp

from dualarm_sim.config import CellConfig
from dualarm_sim.sensing.sensing_model import SENSES, THIRD_AXIS, SensingModel, fit, sample, si_scale

if TYPE_CHECKING:
    from dualarm_sim.physics.randomization import Preset

FIT_SHARE = 0.7
SELF_CALIBRATION_POINTS = 6
AXES = ("x_mm", "y_mm")


def collect(
    config: CellConfig,
    preset: Preset,
    episodes: int,
    seed: int,
    workers: int = 1,
    ray: str | None = None,
    on_episode: Callable[[], None] | None = None,
) -> list[dict]:
    """Each episode's looks: {sense: {"errors": [(3,) SI, or None when refused], "in_view": [bool]}}."""
    from dualarm_sim.envs.core import PolicyTerms
    from dualarm_sim.envs.tasks import evaluation_tasks
    from dualarm_sim.experiments.evaluation import EvalSettings, evaluate_parallel
    from dualarm_sim.task.planner import PlannerPolicy
    from dualarm_sim.task.workspace import workspace_for

    tasks, _ = evaluation_tasks(workspace_for(config), "b", seed, episodes)
    settings = EvalSettings(
        "physics",
        randomize=preset,
        closed_loop=True,
        self_calibrate=SELF_CALIBRATION_POINTS,
        sensing="rendered",
        workers=workers,
        ray=ray,
    )
    run = evaluate_parallel(
        PlannerPolicy, "b", tasks, None, config, settings, PolicyTerms("relative"), seed=seed, on_episode=on_episode
    )
    return [ep.sensing for ep in run.episodes]  # type: ignore[misc]  # rendered sensing fills every episode's


def split(looks: list[dict]) -> tuple[list[dict], list[dict]]:
    n = int(round(FIT_SHARE * len(looks)))
    return looks[:n], looks[n:]


def fit_model(looks: list[dict], preset_name: str, command: str) -> SensingModel:
    return SensingModel(
        preset=preset_name,
        fitted_by=command,
        **{
            sense: fit([ep[sense]["errors"] for ep in looks], sense, [ep[sense]["in_view"] for ep in looks])
            for sense in SENSES
        },
    )


def held_out_check(model: SensingModel, looks: list[dict], seed: int) -> dict:
    """Per sense and axis, rendered held-out errors against the model's over cells with the same looks: the
    KS statistic and p-value of the looks, and of their residuals about their cell's mean (the look-to-look
    noise); the spread of the cells' means (their biases); the horizontal error's median and p95; the
    share refused. The looks' p-value takes them as independent, but they cluster by cell: over a few
    cells it is far too small, and the residuals' and the cell means' figures are the ones to read."""
    rng = np.random.default_rng(seed)
    out = {}
    for sense in SENSES:
        cells = [ep[sense]["errors"] for ep in looks]
        in_view = [ep[sense]["in_view"] for ep in looks]
        drawn = sample(model[sense], sense, in_view * 20, rng)  # 20 model cells per held-out one
        by_cell = {"rendered": [_seen([c], sense) for c in cells], "model": [_seen([c], sense) for c in drawn]}
        rendered, modelled = _seen(cells, sense), _seen(drawn, sense)
        check = {
            "looks": sum(len(c) for c in cells),
            "refused_rate": {"rendered": _refused(cells), "model": _refused(drawn)},
            "abs_error_mm": {"rendered": _sizes(rendered), "model": _sizes(modelled)},
        }
        residuals = {k: _residuals(v) for k, v in by_cell.items()}
        for k, axis in enumerate((*AXES, THIRD_AXIS[sense])):
            if len(rendered) < 2 or len(modelled) < 2:  # _ks has no statistic for fewer
                check[axis] = None
                continue
            check[axis] = {
                **_ks(rendered[:, k], modelled[:, k]),  # type: ignore[dict-item]  # two or more each
                "residuals": _ks(residuals["rendered"][:, k], residuals["model"][:, k]),
                "cell_mean_std": {name: _spread(cs, k) for name, cs in by_cell.items()},
            }
        out[sense] = check
    return out


def _ks(a: np.ndarray, b: np.ndarray) -> dict | None:
    if len(a) < 2 or len(b) < 2:
        return None
    ks = ks_2samp(a, b)
    return {"ks_statistic": float(ks.statistic), "p_value": float(ks.pvalue)}


def _residuals(cells: list[np.ndarray]) -> np.ndarray:
    """Each cell's looks less their mean (cells of two looks or more), (n, 3)."""
    return np.concatenate([c - c.mean(axis=0) for c in cells if len(c) > 1] or [np.zeros((0, 3))])


def _spread(cells: list[np.ndarray], axis: int) -> float | None:
    means = [c[:, axis].mean() for c in cells if len(c)]
    return float(np.std(means, ddof=1)) if len(means) > 1 else None


def _seen(cells: list[list], sense: str) -> np.ndarray:
    """The seen looks' errors in the file's units (mm, deg), (n, 3)."""
    seen = [e for c in cells for e in c if e is not None]
    return np.array(seen).reshape(-1, 3) / si_scale(sense)


def _sizes(errors: np.ndarray) -> list[float] | None:
    """The horizontal error's median and p95 (mm)."""
    if not len(errors):
        return None
    size = np.linalg.norm(errors[:, :2], axis=1)
    return [float(np.median(size)), float(np.percentile(size, 95))]


def _refused(cells: list[list]) -> float | None:
    looks = [e for c in cells for e in c]
    return sum(e is None for e in looks) / len(looks) if looks else None
