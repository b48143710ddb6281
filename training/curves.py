"""Training curves in the style of the paper's Fig. 7a/b: mean and spread per 500 episodes."""

from __future__ import annotations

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


def training_curves(history: History, path: Path, title: str) -> Path:
    """Return (Fig. 7a) and episode length in moves (Fig. 7b) per 500 episodes, stages marked."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    for ax, values, label in ((axes[0], history.returns, "episode return"),
                              (axes[1], history.moves, "episode length [moves]")):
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
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
