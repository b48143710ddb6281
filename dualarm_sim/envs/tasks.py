"""Start and goal configurations of hand-over tasks, drawn as the paper prescribes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualarm_sim.workspace import Workspace


@dataclass(frozen=True)
class Tasks:
    """A batch of tasks: start (index into M', yaw) and goal (index, yaw). Arrays of one length."""

    start: np.ndarray
    theta: np.ndarray
    goal: np.ndarray
    goal_theta: np.ndarray

    def __len__(self) -> int:
        return len(self.start)

    def __getitem__(self, i) -> "Tasks":
        return Tasks(*(np.atleast_1d(getattr(self, f)[i]) for f in ("start", "theta", "goal", "goal_theta")))


def goal_region(ws: Workspace, arch: str, final_arm: int | None) -> np.ndarray:
    """Indices goals are drawn from: all of M' (b), or M'_final - M'_m (a)."""
    if arch == "b":
        return np.arange(ws.size)
    only_final = ws.reach[final_arm] & ~ws.reach[1 - final_arm]
    return np.flatnonzero(only_final)


def sample_tasks(ws: Workspace, arch: str, rng: np.random.Generator, n: int,
                 final_arm: int | None = None) -> Tasks:
    """Start uniform over S (position over M', yaw over the circle); goals as the architecture needs."""
    goals = goal_region(ws, arch, final_arm)
    return Tasks(
        start=rng.integers(0, ws.size, n),
        theta=rng.uniform(-np.pi, np.pi, n),
        goal=goals[rng.integers(0, len(goals), n)],
        goal_theta=rng.uniform(-np.pi, np.pi, n),
    )
