"""`dualarm physics-check`: random feasible moves, in the kinematic model and in physics side by side.

The kinematic model says a pick-and-place by arm b from p1 to p2 leaves the
block at p2, turned by phi_b(p2) - phi_b(p1), standing flat. Each sampled move
is run from a settled cell in MuJoCo and compared with that prediction.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.physics.simulation import MoveResult, PhysicsCell
from dualarm_sim.task.workspace import workspace_for


@dataclass(frozen=True)
class CheckedMove:
    result: MoveResult
    wall: float  # s the pick-and-place took to simulate

    @property
    def position_error(self) -> float:
        """m, settled position against p2."""
        return self.result.placement_error

    @property
    def yaw_error(self) -> float:
        """rad, physics turn minus the kinematic turn."""
        return self.result.yaw_error


def grasp_succeeded(result: MoveResult, spacing: float) -> bool:
    """Lifted, not dropped or tipped, and put down within one grid spacing of where it was sent."""
    return result.lifted and not result.fallen and result.placement_error <= spacing


def random_moves(config: CellConfig, n: int, seed: int) -> list[tuple[int, np.ndarray, np.ndarray, float]]:
    """n (arm, pick xy, place xy, start yaw): both points in M'_arm, distinct, drawn from the seed."""
    ws = workspace_for(config)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        arm = int(rng.integers(2))
        points = np.flatnonzero(ws.reach[arm])
        src, dst = rng.choice(points, 2, replace=False)
        out.append((arm, ws.points[src], ws.points[dst], float(rng.uniform(-math.pi, math.pi))))
    return out


def check_move(cell: PhysicsCell, arm: int, pick: np.ndarray, place: np.ndarray, yaw: float) -> CheckedMove:
    cell.reset(pick, yaw)
    t0 = time.perf_counter()
    result = cell.pick_and_place(arm, pick, place)
    return CheckedMove(result, time.perf_counter() - t0)


def physics_check(
    config: CellConfig, n_moves: int, seed: int, on_move: Callable[[CheckedMove], None] | None = None
) -> dict:
    """Run n random feasible moves; the figures of the issue's targets (mm, degrees)."""
    cell = PhysicsCell(config)
    spacing = config.task.grid_spacing
    checked = []
    for arm, pick, place, start_yaw in random_moves(config, n_moves, seed):
        checked.append(check_move(cell, arm, pick, place, start_yaw))
        if on_move:
            on_move(checked[-1])
    ok = [grasp_succeeded(c.result, spacing) for c in checked]
    placed = [c for c, good in zip(checked, ok, strict=True) if good]  # errors of the moves that placed the block
    pos = np.array([1e3 * c.position_error for c in placed]) if placed else np.zeros(1)
    yaw = np.array([math.degrees(abs(c.yaw_error)) for c in placed]) if placed else np.zeros(1)
    tilt = np.array([math.degrees(c.result.after.tilt) for c in placed]) if placed else np.zeros(1)
    sim = sum(c.result.sim_time for c in checked)
    return {
        "moves": n_moves,
        "seed": seed,
        "grasp_success_rate": float(np.mean(ok)),
        "position_error_mm": {"median": float(np.median(pos)), "p95": float(np.percentile(pos, 95))},
        "yaw_error_deg": {"median": float(np.median(yaw)), "p95": float(np.percentile(yaw, 95))},
        "tilt_deg": {"p95": float(np.percentile(tilt, 95))},
        "grasp_slip_mm": {"median": float(np.median([1e3 * c.result.slip for c in checked]))},
        "realtime_factor": float(sim / sum(c.wall for c in checked)),
        "sim_time_per_move_s": float(sim / n_moves),
    }
