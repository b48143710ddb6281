"""Start and goal configurations of hand-over tasks, drawn as the paper prescribes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.errors import DualarmError
from dualarm_sim.task.workspace import Workspace


@dataclass(frozen=True)
class Tasks:
    """A batch of tasks: start (index into M', yaw) and goal (index, yaw). Arrays of one length."""

    start: np.ndarray
    theta: np.ndarray
    goal: np.ndarray
    goal_theta: np.ndarray

    def __len__(self) -> int:
        return len(self.start)

    def __getitem__(self, i: int | slice | np.ndarray) -> Tasks:
        return Tasks(*(np.atleast_1d(getattr(self, f)[i]) for f in ("start", "theta", "goal", "goal_theta")))


def only_region(ws: Workspace, arm: int) -> np.ndarray:
    """Indices of M'_arm - M'_m: goals only that arm can reach."""
    return np.flatnonzero(ws.reach[arm] & ~ws.reach[1 - arm])


def goal_region(ws: Workspace, arch: str, final_arm: int | None) -> np.ndarray:
    """Indices goals are drawn from: all of M' (b), or M'_final - M'_m (a)."""
    if arch == "b":
        return np.arange(ws.size)
    assert final_arm is not None  # architecture a has one
    return only_region(ws, final_arm)


def sample_tasks(ws: Workspace, arch: str, rng: np.random.Generator, n: int, final_arm: int | None = None) -> Tasks:
    """Start uniform over S (position over M', yaw over the circle); goals as the architecture needs."""
    goals = goal_region(ws, arch, final_arm)
    return Tasks(
        start=rng.integers(0, ws.size, n),
        theta=rng.uniform(-np.pi, np.pi, n),
        goal=goals[rng.integers(0, len(goals), n)],
        goal_theta=rng.uniform(-np.pi, np.pi, n),
    )


def evaluation_tasks(ws: Workspace, arch: str, seed: int, n: int) -> tuple[Tasks, np.ndarray | None]:
    """A fixed task set drawn from the seed alone (the same for every policy).

    Architecture a draws goals over M' - M'_m and the goal's region names the
    final arm (returned alongside); b draws them over all of M'.
    """
    rng = np.random.default_rng(seed)
    if arch == "b":
        return sample_tasks(ws, arch, rng, n), None
    regions = [only_region(ws, arm) for arm in (0, 1)]
    goals = np.concatenate(regions)
    goal = goals[rng.integers(0, len(goals), n)]
    final_arm = (~ws.reach[0, goal]).astype(np.int64)  # in M'_R - M'_m: the right arm
    tasks = Tasks(
        start=rng.integers(0, ws.size, n),
        theta=rng.uniform(-np.pi, np.pi, n),
        goal=goal,
        goal_theta=rng.uniform(-np.pi, np.pi, n),
    )
    return tasks, final_arm


def task_points_in_view(config: CellConfig, points: np.ndarray) -> np.ndarray:
    """(n,) bool for (n, 2) table points: where cell.toml's camera sees a block whole and the goal card whole,
    each at any yaw: where a task may start or end that a person can lay out before the camera."""
    # Here, not at the top: the kinematic envs and training import this module, and need no camera (OpenCV).
    from dualarm_sim.perception.camera_model import CameraModel, blocks_in_view
    from dualarm_sim.perception.markers import card_side

    camera = CameraModel.from_config(config)
    side = card_side(config.markers.goal_size)
    card = (side, side, 0.0)  # the hull of a flat square of that side at any yaw
    return blocks_in_view(camera, config.block.size, points) & blocks_in_view(camera, card, points)


def first_tasks_where(
    draw: Callable[[int], tuple[Tasks, np.ndarray | None]], n: int, passes: Callable[[Tasks], np.ndarray]
) -> tuple[Tasks, np.ndarray | None, int, int]:
    """The first n tasks of `draw(m)` (a task set of m and its final arms, or None) that `passes` (a bool per
    task), m from 2n and doubled while too few pass, up to 64n: (tasks, final arms, how many drawn tasks
    before the last kept were passed over, m). Fewer than n tasks when too few pass."""
    drawn = max(4, 2 * n)
    while True:
        tasks, final_arms = draw(drawn)
        keep = np.flatnonzero(passes(tasks))[:n]
        if len(keep) == n or drawn > 64 * n:
            break
        drawn *= 2
    passed_over = int(keep[-1]) + 1 - len(keep) if len(keep) else drawn
    return tasks[keep], None if final_arms is None else final_arms[keep], passed_over, drawn


def evaluation_tasks_in_view(
    ws: Workspace, arch: str, seed: int, n: int, in_view: np.ndarray
) -> tuple[Tasks, np.ndarray | None]:
    """`evaluation_tasks(seed)`'s first n tasks whose start and goal are `in_view` (a bool per point of M'): the
    tasks a person can lay out before the camera, as deploy's virtual person does. Where the camera sees all
    of M' (the shipped cell's does), exactly `evaluation_tasks(ws, arch, seed, n)`; DualarmError when it sees
    too little of M' for n tasks."""
    if in_view.all():
        return evaluation_tasks(ws, arch, seed, n)
    tasks, final_arms, _, drawn = first_tasks_where(
        lambda m: evaluation_tasks(ws, arch, seed, m), n, lambda t: in_view[t.start] & in_view[t.goal]
    )
    if len(tasks) < n:
        raise DualarmError(
            f"the camera sees the start and the goal of only {len(tasks)} of {drawn} tasks of seed {seed} "
            f"({int(in_view.sum())} of M''s {len(in_view)} points): is the camera where the cell file says?"
        )
    return tasks, final_arms
