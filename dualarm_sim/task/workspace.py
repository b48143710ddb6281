"""The paper's discretised manipulation spaces (section III-B-1).

A 3-D grid D at the cell's spacing is checked for each arm by IK; the slice
at the grasp plane gives M'_L and M'_R (a point also needs its approach point
above it, where the gripper descends from, to be feasible), and
M'_m = M'_L ∩ M'_R, M' = M'_L ∪ M'_R. The result depends only on the cell, so
it is computed once per config hash and cached on disk.
"""

from __future__ import annotations

import functools
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from dualarm_sim.config import CellConfig
from dualarm_sim.errors import ConfigError, UnreachableError
from dualarm_sim.task.kinematics import base_yaw, grasp_feasible

CACHE_VERSION = 1
# Fewer hand-over points than this give fewer distinct hand-over turns than a task needs: most goal
# orientations are then out of reach, and a policy has almost nothing to choose between.
MIN_MUTUAL = 3
# The 3-D grid D is checked in one vectorised pass: 4 M points is about 15 s and 1 GB here (the
# nominal cell at 10 mm has 0.15 M); a finer grid or far longer links would need many GB.
MAX_GRID_POINTS = 4_000_000


def cache_dir() -> Path:
    """Where computed workspaces are kept (`DUALARM_CACHE`, else ~/.cache/dualarm)."""
    return Path(os.environ.get("DUALARM_CACHE", Path.home() / ".cache" / "dualarm"))


@dataclass(frozen=True, eq=False)
class Workspace:
    """M' as indexed grid points; every task position in the kinematic world is an index here."""

    config_hash: str
    spacing: float
    grasp_height: float
    base_xy: np.ndarray  # (2, 2) left, right
    cells: np.ndarray  # (N, 2) int grid coordinates (i, j): point = (i, j) * spacing
    reach: np.ndarray  # (2, N) bool: reach[arm, k] is point k in M'_arm
    mutual: np.ndarray  # (M,) indices of M'_m, ascending
    grid_counts: np.ndarray  # (2,) feasible points of the whole 3-D grid D per arm

    @functools.cached_property
    def points(self) -> np.ndarray:
        """(N, 2) xy of every point of M', metres."""
        return self.cells * self.spacing

    @functools.cached_property
    def phi(self) -> np.ndarray:
        """(2, N) phi_b at every point: the yaw each arm's level gripper has there."""
        return np.stack([base_yaw(self.base_xy[arm], self.points) for arm in (0, 1)])

    @functools.cached_property
    def handover_turn(self) -> np.ndarray:
        """(M,) phi_L(p) - phi_R(p) over M'_m: what a hand-over there adds to the relative yaw."""
        return self.phi[0, self.mutual] - self.phi[1, self.mutual]

    @functools.cached_property
    def _lookup(self) -> tuple[np.ndarray, np.ndarray]:
        lo = self.cells.min(axis=0)
        table = np.full(self.cells.max(axis=0) - lo + 1, -1, dtype=np.int64)
        table[tuple((self.cells - lo).T)] = np.arange(len(self.cells))
        return lo, table

    @property
    def size(self) -> int:
        return len(self.cells)

    def sizes(self) -> dict[str, int]:
        return {
            "left": int(self.reach[0].sum()),
            "right": int(self.reach[1].sum()),
            "mutual": len(self.mutual),
            "union": self.size,
        }

    def nearest(self, xy: ArrayLike) -> int:
        """Index of the point of M' nearest xy (2,), m: where a block or a card seen there belongs."""
        return int(np.argmin(np.linalg.norm(self.points - np.asarray(xy, float), axis=1)))

    def index_of(self, xy: ArrayLike) -> np.ndarray:
        """Index of the grid point nearest each xy (..., 2), or -1 where it is not in M'."""
        lo, table = self._lookup
        ij = np.rint(np.asarray(xy, dtype=float) / self.spacing).astype(np.int64) - lo
        inside = np.all((ij >= 0) & (ij < table.shape), axis=-1)
        clipped = np.clip(ij, 0, np.array(table.shape) - 1)
        return np.where(inside, table[clipped[..., 0], clipped[..., 1]], -1)


def pickable(config: CellConfig, arm: int, xy: ArrayLike) -> np.ndarray:
    """Can `arm` pick (or place) the block at xy (..., 2)? The grasp on the grasp plane and its approach point.

    The test every point of M' passed; the stochastic mode asks it where a block really landed.
    """
    xy = np.asarray(xy, dtype=float)
    grasp = np.concatenate([xy, np.full(xy.shape[:-1] + (1,), config.task.grasp_height)], -1)
    approach = grasp + np.array([0.0, 0.0, config.task.approach_height])
    return grasp_feasible(config, arm, grasp) & grasp_feasible(config, arm, approach)


def compute_workspace(config: CellConfig) -> Workspace:
    """Check every point of D for both arms and slice the grasp plane."""
    h = config.task.grid_spacing
    a = config.arm
    reach = a.shoulder_offset + a.humerus + a.forearm + a.wrist_to_grasp
    xs = [config.bases[arm].x for arm in (0, 1)]
    ys = [config.bases[arm].y for arm in (0, 1)]
    i = np.arange(np.floor((min(xs) - reach) / h), np.ceil((max(xs) + reach) / h) + 1)
    j = np.arange(np.floor((min(ys) - reach) / h), np.ceil((max(ys) + reach) / h) + 1)
    # z levels of D are placed so that the grasp plane is one of them.
    g = config.task.grasp_height
    k = np.arange(-np.floor(g / h), np.ceil((a.shoulder_height + a.humerus + a.forearm - g) / h) + 1)
    if len(i) * len(j) * len(k) > MAX_GRID_POINTS:
        raise ConfigError(
            f"{config.source}: the grid D of 'task.grid_spacing' {1e3 * h:g} mm over arms reaching "
            f"{1e3 * reach:.0f} mm holds {len(i) * len(j) * len(k):,} points, more than the "
            f"{MAX_GRID_POINTS:,} this machine checks in one pass; use a coarser grid"
        )
    ii, jj, kk = np.meshgrid(i, j, k, indexing="ij")
    grid = np.stack([ii * h, jj * h, g + kk * h], -1)
    plane_xy = grid[:, :, int(np.flatnonzero(k == 0)[0]), :2]
    per_arm, counts = [], []
    for arm in (0, 1):
        counts.append(int(grasp_feasible(config, arm, grid).sum()))
        per_arm.append(pickable(config, arm, plane_xy))
    union = per_arm[0] | per_arm[1]
    cells = np.stack([ii[:, :, 0][union], jj[:, :, 0][union]], -1).astype(np.int64)
    reach_mask = np.stack([per_arm[arm][union] for arm in (0, 1)])
    return Workspace(
        config_hash=config.hash,
        spacing=h,
        grasp_height=g,
        base_xy=np.array([[config.bases[arm].x, config.bases[arm].y] for arm in (0, 1)]),
        cells=cells,
        reach=reach_mask,
        mutual=np.flatnonzero(reach_mask[0] & reach_mask[1]),
        grid_counts=np.array(counts),
    )


_ARRAYS = ("base_xy", "cells", "reach", "mutual", "grid_counts")


def _save(ws: Workspace, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # Written to a temporary file and renamed, so a crash never leaves half a cache file.
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as tmp:
        np.savez(
            tmp,
            version=CACHE_VERSION,
            spacing=ws.spacing,
            grasp_height=ws.grasp_height,
            **{name: getattr(ws, name) for name in _ARRAYS},
        )
    os.replace(tmp.name, path)


def _load(path: Path, config_hash: str) -> Workspace | None:
    try:
        with np.load(path) as data:
            if int(data["version"]) != CACHE_VERSION:
                return None
            return Workspace(
                config_hash=config_hash,
                spacing=float(data["spacing"]),
                grasp_height=float(data["grasp_height"]),
                **{name: data[name] for name in _ARRAYS},
            )
    except (OSError, KeyError, ValueError):
        return None  # missing or damaged: recompute


def load_or_compute(config: CellConfig) -> Workspace:
    """The workspace from the disk cache of this config hash, computed and stored if absent or damaged."""
    path = cache_dir() / f"workspace-{config.hash}.npz"
    ws = _load(path, config.hash)
    if ws is None:
        ws = compute_workspace(config)
        try:
            _save(ws, path)
        except OSError:
            pass  # a read-only home still gets a correct (uncached) workspace
    return ws


@functools.lru_cache(maxsize=8)
def workspace_for(config: CellConfig) -> Workspace:
    """The workspace of a cell, computed once per config hash (kept in memory and on disk).

    ConfigError when the arms share too few hand-over points for a task (see `unusable`)."""
    ws = load_or_compute(config)
    problem = unusable(ws)
    if problem:
        raise ConfigError(f"{config.source}: {problem}")
    return ws


def unusable(ws: Workspace) -> str | None:
    """Why no task can be run in this workspace (too small a mutual space), or None."""
    n = len(ws.mutual)
    if n >= MIN_MUTUAL:
        return None
    gap = 1e3 * float(np.linalg.norm(ws.base_xy[1] - ws.base_xy[0]))
    return (
        f"the arms share {n} hand-over point(s) (M'_m), at least {MIN_MUTUAL} are needed: bases {gap:.0f} mm "
        f"apart are too far for their reach, or the grid is too coarse"
    )


def grid_point(ws: Workspace, xy: np.ndarray, what: str) -> int:
    """The index of the point of M' at `xy` (m); UnreachableError naming `what` and the nearest point if none."""
    index = int(ws.index_of(xy))
    if index < 0:
        nearest = ws.points[ws.nearest(xy)] * 1e3
        raise UnreachableError(
            f"{what} ({xy[0] * 1e3:g}, {xy[1] * 1e3:g}) mm is not a point of M' (grid "
            f"{ws.spacing * 1e3:g} mm); the nearest is ({nearest[0]:.0f}, {nearest[1]:.0f}) mm"
        )
    return index


@dataclass(frozen=True, eq=False)
class ReachMap:
    """`pickable` evaluated once on a fine grid around M', for the stochastic mode's off-grid blocks.

    A block lands within millimetres of a grid point; looking up the nearest
    fine cell (REACH_MAP_SPACING) answers in microseconds where the exact test
    takes milliseconds, and differs from it only within half a cell of M''s edge.
    """

    origin: np.ndarray  # (2,) xy of cell (0, 0)
    spacing: float
    reach: np.ndarray  # (2, nx, ny) bool

    def __call__(self, xy: ArrayLike) -> np.ndarray:
        """(2, ...) bool: can each arm pick the block at xy (..., 2)? Outside the map: no."""
        ij = np.rint((np.asarray(xy, dtype=float) - self.origin) / self.spacing).astype(np.int64)
        shape = np.array(self.reach.shape[1:])
        inside = np.all((ij >= 0) & (ij < shape), axis=-1)
        i, j = np.clip(ij, 0, shape - 1)[..., 0], np.clip(ij, 0, shape - 1)[..., 1]
        return self.reach[:, i, j] & inside


REACH_MAP_SPACING = 0.001
_REACH_MAP_MARGIN = 0.02  # beyond M''s grid points: farther than any placement error lands a block


@functools.lru_cache(maxsize=4)
def reach_map(config: CellConfig) -> ReachMap:
    ws = workspace_for(config)
    h = REACH_MAP_SPACING
    lo = ws.points.min(0) - _REACH_MAP_MARGIN
    n = np.ceil((ws.points.max(0) + _REACH_MAP_MARGIN - lo) / h).astype(int) + 1
    x, y = np.meshgrid(lo[0] + h * np.arange(n[0]), lo[1] + h * np.arange(n[1]), indexing="ij")
    xy = np.stack([x, y], -1)
    return ReachMap(origin=lo, spacing=h, reach=np.stack([pickable(config, arm, xy) for arm in (0, 1)]))
