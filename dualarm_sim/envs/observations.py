"""Observation encodings of the augmented states (paper III-B-2).

- `raw`: the paper's vectors. Architecture a: (x, y, theta, theta_g^rel, b);
  architecture b: (x, y, theta, x_g, y_g, theta_g, b).
- `features`: the same quantities made easy for a network: positions scaled
  to [-1, 1] over M', every angle as (sin, cos) of its symmetry-reduced value.
- `relative`: `features` plus what the kinematics already knows: the turn
  still needed, target relative yaw minus the block's yaw relative to arm b1,
  for each first arm b1 (and, in b, each final arm), and which arms reach the
  block (and the goal). These are the paper's relative orientations (III-B-2a).
  Each turn is given as sin/cos and as a ring of TURN_BINS von Mises bumps,
  so that a network can read off any function of it with a few degrees of
  resolution.

b, the arm that last moved the block, is -1 for left, +1 for right and 0
before any move. Positions in metres, angles in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from gymnasium import spaces

from dualarm_sim.envs import relative_encoding
from dualarm_sim.task.workspace import Workspace

if TYPE_CHECKING:
    from dualarm_sim.task.dynamics import Index, Site, Value

ENCODINGS = ("raw", "features", "relative")
_ARM_CODE = np.array([-1.0, 1.0, 0.0], dtype=np.float32)  # indexed by arm, NO_ARM (-1) -> 0
_ARM_CODE_FLOATS = _ARM_CODE.tolist()  # the same, as Python floats
_SIZES = {
    ("a", "raw"): 5,
    ("b", "raw"): 7,
    ("a", "features"): 7,
    ("b", "features"): 9,
    ("a", "relative"): relative_encoding.size("a"),
    ("b", "relative"): relative_encoding.size("b"),
}


@dataclass(frozen=True, eq=False)
class Encoder:
    """Turns task state into observation vectors, batched over leading axes."""

    ws: Workspace
    arch: str
    encoding: str
    period: float
    # Set in __post_init__: the box positions are scaled by, and what the compiled `relative` rows read.
    _centre: np.ndarray = field(init=False, repr=False)
    _half: np.ndarray = field(init=False, repr=False)
    _tables: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise ValueError(f"unknown observation encoding {self.encoding!r}; choose one of {ENCODINGS}")
        ws = self.ws
        pts = ws.points
        lo, hi = pts.min(0), pts.max(0)
        object.__setattr__(self, "_centre", (lo + hi) / 2)
        object.__setattr__(self, "_half", np.maximum((hi - lo) / 2, self.ws.spacing))
        # The scaling as one array, then each grid point's xy as `_xy` scales it (the same operations, so the
        # same bits), arms' yaws and reach: a goal's, looked up.
        box = np.ascontiguousarray(np.concatenate([self._centre, self._half]), dtype=np.float64)
        points_xy = np.ascontiguousarray((pts - self._centre) / self._half)
        tables = (box, points_xy, np.ascontiguousarray(ws.phi), np.ascontiguousarray(ws.reach))
        object.__setattr__(self, "_tables", tables)

    @property
    def size(self) -> int:
        return _SIZES[(self.arch, self.encoding)]

    def space(self) -> spaces.Box:
        if self.encoding != "raw":
            return spaces.Box(-1.5, 1.5, shape=(self.size,), dtype=np.float32)
        pts, pad = self.ws.points, self.ws.spacing
        x, y = (pts[:, 0].min() - pad, pts[:, 0].max() + pad), (pts[:, 1].min() - pad, pts[:, 1].max() + pad)
        if self.arch == "a":
            bounds = [x, y, (-np.pi, np.pi), (-np.pi, np.pi), (-1, 1)]
        else:
            bounds = [x, y, (-np.pi, np.pi), x, y, (-np.pi, np.pi), (-1, 1)]
        lo, hi = np.array(bounds, dtype=np.float32).T
        return spaces.Box(lo, hi, dtype=np.float32)

    def _angle(self, a: Value) -> list:
        if self.encoding == "raw":
            return [a]
        k = 2 * np.pi / self.period
        return [np.sin(k * a), np.cos(k * a)]

    def _xy(self, p: np.ndarray) -> list:
        if self.encoding != "raw":
            p = (p - self._centre) / self._half
        return [p[..., 0], p[..., 1]]

    def encode_a(self, xy: np.ndarray, site: Site | None, theta: Value, goal_rel: Value, arm: Index) -> np.ndarray:
        """The block seen at xy (..., 2) with yaw theta; `site`: each arm's yaw and reach there (the raw
        encoding reads none)."""
        if self.encoding == "relative":
            return self._relative(xy, site, theta, goal_rel, None, arm)
        return _stack(np.array([*self._xy(xy), *self._angle(theta), *self._angle(goal_rel), _ARM_CODE[arm]]))

    def encode_b(
        self, xy: np.ndarray, site: Site | None, theta: Value, goal: Index, goal_theta: Value, arm: Index
    ) -> np.ndarray:
        if self.encoding == "relative":
            return self._relative(xy, site, theta, goal_theta, goal, arm)
        columns = [*self._xy(xy), *self._angle(theta), *self._xy(self.ws.points[goal]), *self._angle(goal_theta)]
        return _stack(np.array([*columns, _ARM_CODE[arm]]))

    def _relative(
        self, xy: np.ndarray, site: Site | None, theta: Value, goal_angle: Value, goal: Index | None, arm: Index
    ) -> np.ndarray:
        """`relative` observations (..., d) through the compiled rows (relative_encoding); goal None for
        architecture a, whose goal_angle is the target relative yaw, b's is the goal's yaw."""
        assert site is not None  # the relative encoding reads the site: `HandoverCore.encode` gives the grid's
        k = 2 * math.pi / float(self.period)
        tables = self._tables
        one_task = np.ndim(xy) == 1 and np.isscalar(theta) and np.isscalar(goal_angle) and np.isscalar(arm)
        if one_task:
            # One task, a decision's: its values passed as they are, no arrays made.
            goal_index = -1 if goal is None else int(goal)
            code = _ARM_CODE_FLOATS[int(arm)]
            return relative_encoding.one(
                xy,
                float(theta),
                float(goal_angle),
                goal_index,
                site.phi,
                site.reach,
                code,
                tables,
                k,
                self.size,
            )
        shape = np.broadcast_shapes(
            np.shape(xy)[:-1], np.shape(theta), np.shape(goal_angle), np.shape(arm), np.shape(site.phi)[1:]
        )
        shape = np.broadcast_shapes(shape, () if goal is None else np.shape(goal))
        n = math.prod(shape)

        def tasks(values: object, dtype: type, lead: tuple[int, ...] = ()) -> np.ndarray:
            a: np.ndarray = np.asarray(values, dtype=dtype)
            if lead:  # a site's (2, ...): its task axes line up with the tasks' last ones, as in numpy
                a = a.reshape(*lead, *(1,) * (len(shape) + len(lead) - a.ndim), *a.shape[len(lead) :])
            flat: np.ndarray = np.broadcast_to(a, (*lead, *shape)).reshape(*lead, n)
            return np.ascontiguousarray(flat)

        out = np.zeros((n, self.size), dtype=np.float32)
        relative_encoding.many(
            out,
            np.ascontiguousarray(np.broadcast_to(np.asarray(xy, dtype=np.float64), (*shape, 2)).reshape(n, 2)),
            tasks(theta, np.float64),
            tasks(goal_angle, np.float64),
            tasks(-1 if goal is None else goal, np.int64),
            tasks(site.phi, np.float64, (2,)),
            tasks(site.reach, np.float64, (2,)),
            tasks(_ARM_CODE[np.asarray(arm)], np.float64),
            tables,
            k,
        )
        return out.reshape(*shape, self.size)


def _stack(columns: np.ndarray) -> np.ndarray:
    """Columns (d, ...) -> float32 observations (..., d); one task's is (d,) as it comes."""
    obs = columns.astype(np.float32)
    return obs if obs.ndim == 1 else np.ascontiguousarray(np.moveaxis(obs, 0, -1))
