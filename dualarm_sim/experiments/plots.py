"""PNG figures (matplotlib, Agg): the workspace picture in the style of the paper's Fig. 3."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from dualarm_sim.config import CellConfig  # noqa: E402
from dualarm_sim.task.workspace import Workspace  # noqa: E402

LEFT_COLOUR, RIGHT_COLOUR, MUTUAL_COLOUR = "#3b6fb6", "#c8463d", "#f2c318"


def workspace_figure(ws: Workspace, config: CellConfig, path: Path) -> Path:
    """M'_L and M'_R at the grasp plane, M'_m in yellow, both bases drawn."""
    pts = ws.points * 1e3
    only_l = ws.reach[0] & ~ws.reach[1]
    only_r = ws.reach[1] & ~ws.reach[0]
    mutual = ws.reach[0] & ws.reach[1]
    sizes = ws.sizes()
    fig, ax = plt.subplots(figsize=(8, 5.6), dpi=120)
    marker = dict(marker="s", s=13, linewidths=0)
    ax.scatter(*pts[only_l].T, c=LEFT_COLOUR, label=f"M'_L only ({int(only_l.sum())})", **marker)
    ax.scatter(*pts[only_r].T, c=RIGHT_COLOUR, label=f"M'_R only ({int(only_r.sum())})", **marker)
    ax.scatter(
        *pts[mutual].T,
        c=MUTUAL_COLOUR,
        label=f"M'_m mutual ({sizes['mutual']}; paper: 177)",
        edgecolors="k",
        **{**marker, "linewidths": 0.2},
    )
    for arm, name in ((0, "L"), (1, "R")):
        pose = config.bases[arm]
        centre = np.array([pose.x, pose.y]) * 1e3
        ax.add_patch(plt.Circle(centre, config.arm.base_radius * 1e3, color="0.35", zorder=3))
        facing = 40 * np.array([np.cos(pose.yaw), np.sin(pose.yaw)])
        ax.annotate("", centre + facing, centre, arrowprops=dict(arrowstyle="->", color="k", lw=1.5), zorder=4)
        ax.text(*(centre - 0.6 * facing + [0, -60]), f"base {name}", ha="center", fontsize=9)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(
        f"Discretised manipulation spaces at the grasp plane (z = {ws.grasp_height * 1e3:.0f} mm, "
        f"grid {ws.spacing * 1e3:.0f} mm)",
        fontsize=10,
    )
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8, frameon=False)
    ax.grid(alpha=0.25)
    return _save(fig, path)


def _save(fig: Figure, path: Path) -> Path:
    path = Path(path)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def moves_boxplot(named_moves: dict[str, list[int]], path: Path, title: str) -> Path:
    """Moves per episode, one box per policy (the paper's Fig. 7c)."""
    fig, ax = plt.subplots(figsize=(5.5, 4), dpi=110)
    ax.boxplot(list(named_moves.values()), tick_labels=list(named_moves), showmeans=True)
    ax.set_ylabel("moves per episode")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def outcome_bars(named_outcomes: dict[str, dict[str, int]], path: Path, title: str) -> Path:
    """How episodes ended: cr, crwa, wr, nf (the paper's Fig. 8a), one bar group per policy."""
    classes = ("cr", "crwa", "wr", "nf")
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    width = 0.8 / max(len(named_outcomes), 1)
    for k, (name, counts) in enumerate(named_outcomes.items()):
        total = max(sum(counts.values()), 1)
        x = np.arange(len(classes)) + (k - (len(named_outcomes) - 1) / 2) * width
        ax.bar(x, [100 * counts.get(c, 0) / total for c in classes], width, label=name)
    ax.set_xticks(np.arange(len(classes)), ["cr\ncorrect", "crwa\nwrong angle", "wr\nwrong robot", "nf\nno final"])
    ax.set_ylabel("% of episodes")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def noise_fit_figure(samples: dict, path: Path, title: str) -> Path:
    """Held-out physics errors against the fitted stochastic mode's (`noise_fit.held_out_samples`)."""
    labels = {"position_error_mm": "placement position error (mm)", "yaw_error_deg": "placement yaw error (deg)"}
    fig, axes = plt.subplots(1, len(samples), figsize=(5 * len(samples), 3.8))
    for ax, (key, (physics, model)) in zip(np.atleast_1d(axes), samples.items(), strict=True):
        bins = np.histogram_bin_edges(np.concatenate([physics, model]), 30)
        ax.hist(physics, bins, density=True, alpha=0.55, label=f"physics ({len(physics)} held-out moves)")
        ax.hist(model, bins, density=True, histtype="step", linewidth=2, label="fitted stochastic mode")
        ax.set_xlabel(labels.get(key, key))
        ax.legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def compare_figure(results: dict[str, dict], path: Path, title: str) -> Path:
    """Success rate and orientation error of one policy in each env (`dualarm compare`)."""
    names = list(results)
    success = [100 * results[n]["success_rate"] for n in names]
    err = [results[n]["orientation_error_deg"] for n in names]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 3.8))
    x = np.arange(len(names))
    left.bar(x, success, color="#4C72B0")
    left.set_ylabel("success (%)")
    left.set_ylim(0, 105)
    right.bar(x, [e["mean"] for e in err], yerr=[e["std"] for e in err], color="#DD8452", capsize=4)
    right.set_ylabel("orientation error (deg), mean ± std")
    for ax in (left, right):
        ax.set_xticks(x, [n.replace("_", "\n") for n in names], fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def sweep_figure(points: list[dict], param: str, unit: str, path: Path, title: str) -> Path:
    """Success (with a 95 % Wilson interval) and orientation error against one parameter (`dualarm sweep`)."""
    values = np.array([p["value"] for p in points])
    n = np.array([sum(p["outcomes"].values()) for p in points])
    rate = np.array([p["success_rate"] for p in points])
    z = 1.96  # the interval stays inside [0, 1] and is honest at 0 % and 100 %
    centre = (rate + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(rate * (1 - rate) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 3.8))
    left.errorbar(
        values,
        100 * rate,
        yerr=[100 * (rate - centre + half), 100 * (centre + half - rate)],
        marker="o",
        capsize=4,
        color="#4C72B0",
    )
    left.set_ylabel("success (%), 95 % interval")
    left.set_ylim(0, 105)
    err = [p["orientation_error_deg"] for p in points]
    right.errorbar(
        values, [e["mean"] for e in err], yerr=[e["std"] for e in err], marker="o", capsize=4, color="#DD8452"
    )
    right.set_ylabel("orientation error (deg), mean ± std")
    for ax in (left, right):
        ax.set_xlabel(f"{param} ({unit})")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def vision_check_figure(errors: dict, path: Path, title: str) -> Path:
    """Each object's position error where it was on the table: a map per object, errors as colours."""
    fig, axes = plt.subplots(1, len(errors), figsize=(5 * len(errors), 4.2), dpi=110, squeeze=False)
    for ax, (name, e) in zip(axes[0], errors.items(), strict=True):
        if e.where:
            xy = np.array(e.where) * 1e3
            dots = ax.scatter(*xy.T, c=e.position_mm, cmap="viridis", s=22, vmin=0)
            fig.colorbar(dots, ax=ax, label="position error [mm]")
        rate = f"{100 * e.refused / e.seen:.1f} %" if e.seen else "-"
        ax.set_title(f"{name}: {len(e.position_mm)} measured, refused {rate}", fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
    fig.suptitle(title, fontsize=11)
    return _save(fig, path)
