"""Training curves in the style of the paper's Fig. 7a/b (mean and spread per 500 episodes), and the
learning curve: greedy success on a fixed task set against wall time.

`python -m training.curves RUN/log.csv [...] --out learning_curve.png` draws the learning curves of
finished (or running) training runs from their log.csv, with the peers' figures of issue 19 beside them;
with `--fig7`, the paper's Fig. 7a/b for those runs side by side (their return and episode length).
"""

from __future__ import annotations

import argparse
import csv
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from training.train import History  # noqa: E402

WINDOW = 500


def binned(values: list[float] | list[int], window: int = WINDOW) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(episode index at each bin's end, mean, std) over consecutive bins of `window` episodes."""
    v = np.asarray(values, dtype=float)
    n = len(v) // window
    if n == 0:
        return np.array([len(v)]), np.array([v.mean() if len(v) else np.nan]), np.array([v.std() if len(v) else 0])
    bins = v[: n * window].reshape(n, window)
    return (np.arange(1, n + 1) * window), bins.mean(1), bins.std(1)


# Other learners on the same task (architecture b, the `relative` encoding, the same 1000 tasks), as measured for
# issue 19 on the loaded 2-core machine: (label, [(wall s, success)]). Their wall times are 100k-step multiples
# at the measured rates: stable-baselines3's DQN 306 s, sb3-contrib's MaskablePPO 268 s per 100k env steps.
PEERS = (
    ("SB3 DQN (standard settings)", ((306.0, 0.09), (612.0, 0.49))),
    ("sb3-contrib MaskablePPO", ((268.0, 0.32), (804.0, 0.98))),
)


def read_log(path: Path) -> dict[str, list[tuple[float, float]]]:
    """(wall s, greedy success) of each network's rows in a run's log.csv, by network ('policy', 'left', ...)."""
    curves: dict[str, list[tuple[float, float]]] = {}
    for row in log_rows(path):
        if row.get("greedy_success") not in (None, "") and row.get("wall_s") not in (None, ""):
            curves.setdefault(row["policy"], []).append((float(row["wall_s"]), float(row["greedy_success"])))
    return curves


def log_rows(path: Path) -> list[dict[str, str]]:
    """A run's log.csv, row by row (older logs lack the later columns)."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def success_axis(
    ax: plt.Axes, curves: Sequence[tuple[str, Sequence[tuple[float, float]]]], peers: bool = False
) -> None:
    """Greedy success against wall time (minutes) on `ax`: one line per (label, points)."""
    for label, points in curves:
        if points:
            t, v = np.array(points).T
            ax.plot(t / 60, 100 * v, lw=1.5, marker=".", ms=3, label=label)
    if peers:
        for (label, points), marker in zip(PEERS, ("s", "^"), strict=True):
            t, v = np.array(points).T
            ax.plot(t / 60, 100 * v, ls=":", color="0.45", marker=marker, label=f"{label} (issue 19)")
    ax.axhline(99, color="#c8463d", lw=0.8, ls=":", label="99 %")
    ax.set_xlabel("wall time [min]")
    ax.set_ylabel("greedy success [%]")
    ax.set_ylim(0, 101)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")


def learning_curve(logs: Sequence[Path], path: Path, title: str, peers: bool = True) -> Path:
    """Greedy success against wall time of the runs of `logs` (their log.csv), PNG."""
    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=110)
    curves = [
        (f"{Path(log).parent.name} ({name})" if name != "policy" else Path(log).parent.name, points)
        for log in logs
        for name, points in read_log(Path(log)).items()
    ]
    success_axis(ax, curves, peers)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def fig7(logs: Sequence[Path], path: Path, title: str) -> Path:
    """The paper's Fig. 7a/b for several runs (e.g. with and without pretraining), from their log.csv: the mean
    return and episode length in moves over the last 500 episodes at each row, against env steps, with the
    stages of each run marked where they change. (log.csv keeps the means alone: a run's own curves.png has
    the spread.)"""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), dpi=110)
    for log in logs:
        rows = log_rows(Path(log))
        steps = np.array([int(r["step"]) for r in rows])
        label = Path(log).parent.name
        for ax, key in zip(axes, ("mean_return", "mean_moves"), strict=True):
            (line,) = ax.plot(steps / 1e3, [float(r[key]) for r in rows], lw=1.5, label=label)
            for i in range(1, len(rows)):
                if rows[i]["stage"] != rows[i - 1]["stage"]:
                    ax.axvline(steps[i - 1] / 1e3, color=line.get_color(), ls="--", lw=0.7, alpha=0.6)
    for ax, ylabel in zip(
        axes, ("return, mean of 500 episodes (Fig. 7a)", "episode length [moves] (Fig. 7b)"), strict=True
    ):
        ax.set_xlabel("env steps [thousands]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[1].axhline(25, color="#c8463d", lw=0.8, ls=":")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def training_curves(history: History, path: Path, title: str) -> Path:
    """Return (Fig. 7a) and episode length in moves (Fig. 7b) per 500 episodes, stages marked; beside them
    the greedy success on the fixed check tasks against wall time, where the run logged it."""
    fig, axes = plt.subplots(1, 3, figsize=(16, 4), dpi=110)
    for ax, values, label in (
        (axes[0], history.returns, "episode return"),
        (axes[1], history.moves, "episode length [moves]"),
    ):
        x, mean, std = binned(values)
        ax.plot(x, mean, color="#3b6fb6", lw=1.5, label="mean per 500 episodes")
        ax.fill_between(x, mean - std, mean + std, color="#3b6fb6", alpha=0.25, label="± 1 std")
        stages = np.array(history.stage)
        for i in np.flatnonzero(stages[1:] != stages[:-1]) + 1:
            ax.axvline(i, color="0.4", ls="--", lw=0.8)
            ax.text(i, ax.get_ylim()[1], f" {stages[i]}", va="top", fontsize=7, color="0.3")
        ax.set_xlabel("episode")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].axhline(25, color="#c8463d", lw=0.8, ls=":", label="25-step cap")
    axes[1].legend(fontsize=8, loc="upper right")
    by_network: dict[str, list[tuple[float, float]]] = {}
    for row in history.rows:
        clean = row.get("greedy_success_clean")  # a stochastic-mode run's checks are run noise-free too
        name = row["policy"] if clean is None else f"{row['policy']}, its noise"
        by_network.setdefault(name, []).append((row["wall_s"], row["greedy_success"]))
        if clean is not None:
            by_network.setdefault(f"{row['policy']}, noise-free", []).append((row["wall_s"], clean))
    success_axis(axes[2], list(by_network.items()))
    for row in history.kept:  # keep_best: the row each network ended on
        point = (row["wall_s"] / 60, 100 * row["greedy_success"])
        axes[2].plot(*point, "k*", ms=9)
        axes[2].annotate(
            f"kept: step {row['step']:,}", point, textcoords="offset points", xytext=(-6, -12), ha="right", fontsize=7
        )
    axes[2].set_title("greedy success on the check tasks", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m training.curves",
        description="learning curves (greedy success against wall time) of training runs, from their log.csv",
    )
    parser.add_argument("logs", nargs="+", type=Path, metavar="LOG", help="a run's log.csv")
    parser.add_argument("--out", type=Path, default=Path("learning_curve.png"), help="PNG to write")
    parser.add_argument("--title", default="greedy success on 500 fixed tasks against wall time")
    parser.add_argument("--no-peers", action="store_true", help="leave out the peers' figures")
    parser.add_argument("--fig7", action="store_true", help="draw the paper's Fig. 7a/b for the runs instead")
    args = parser.parse_args(argv)
    missing = [str(log) for log in args.logs if not log.is_file()]
    if missing:
        parser.error(f"no such log: {', '.join(missing)}")
    if args.fig7:
        print(fig7(args.logs, args.out, "return and episode length during training (the paper's Fig. 7a/b)"))
    else:
        print(learning_curve(args.logs, args.out, args.title, peers=not args.no_peers))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
