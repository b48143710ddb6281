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
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from gymnasium import spaces

from dualarm_sim.workspace import Workspace

if TYPE_CHECKING:
    from dualarm_sim.dynamics import Index, Site, Value

ENCODINGS = ("raw", "features", "relative")
_ARM_CODE = np.array([-1.0, 1.0, 0.0], dtype=np.float32)  # indexed by arm, NO_ARM (-1) -> 0
_ARM_CODE_FLOATS = _ARM_CODE.tolist()  # the same, as Python floats
TURN_BINS = 72
_BUMP_KAPPA = 400.0  # von Mises concentration: a bump about 3 degrees wide (1/sqrt(kappa) rad)
_BUMP_CENTRES = np.linspace(0, 2 * np.pi, TURN_BINS, endpoint=False)
_LOG_FLOAT32_TINY = float(np.log(np.finfo(np.float32).tiny))  # exp of less is below the least normal float32


@dataclass(frozen=True, eq=False)
class Encoder:
    """Turns task state into observation vectors, batched over leading axes."""

    ws: Workspace
    arch: str
    encoding: str
    period: float

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise ValueError(f"unknown observation encoding {self.encoding!r}; choose one of {ENCODINGS}")
        pts = self.ws.points
        lo, hi = pts.min(0), pts.max(0)
        object.__setattr__(self, "_centre", (lo + hi) / 2)
        object.__setattr__(self, "_half", np.maximum((hi - lo) / 2, self.ws.spacing))
        # Each grid point as `_xy` scales it (the same operations, so the same bits): a goal's, looked up.
        object.__setattr__(self, "_points_xy", (pts - self._centre) / self._half)  # type: ignore[attr-defined]
        object.__setattr__(self, "_centre_xy", self._centre.tolist())  # type: ignore[attr-defined]
        object.__setattr__(self, "_half_xy", self._half.tolist())  # type: ignore[attr-defined]
        # Each grid point's (phi of both arms, scaled xy, reach of both arms) as Python values, for a goal there.
        object.__setattr__(
            self,
            "_goal_lists",
            list(
                zip(
                    self.ws.phi.T.tolist(),
                    self._points_xy.tolist(),  # type: ignore[attr-defined]
                    self.ws.reach.T.tolist(),
                    strict=True,
                )
            ),
        )

    @property
    def size(self) -> int:
        return {
            ("a", "raw"): 5,
            ("b", "raw"): 7,
            ("a", "features"): 7,
            ("b", "features"): 9,
            ("a", "relative"): 13 + 2 * TURN_BINS,
            ("b", "relative"): 21 + 4 * TURN_BINS,
        }[(self.arch, self.encoding)]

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
            p = (p - self._centre) / self._half  # type: ignore[attr-defined]  # set in __post_init__, no fields
        return [p[..., 0], p[..., 1]]

    def _relative(self, site: Site, theta: Value, final_rels: list, goal_reach: np.ndarray | None = None) -> list:
        """Turns still needed for every (first arm, final arm), and the reach flags, as blocks of columns."""
        phi = np.asarray(site.phi)[:, None]  # (b1, 1, ...)
        turn = (2 * np.pi / self.period) * (np.array(final_rels) - (theta - phi))  # (b1, final, ...)
        turn = turn.reshape(-1, *turn.shape[2:])  # b1 the outer loop
        tasks = turn.shape[1:]
        sin_cos = np.empty((len(turn), 2, *tasks))  # each turn's sin beside its cos, as the columns go
        np.sin(turn, out=sin_cos[:, 0])
        np.cos(turn, out=sin_cos[:, 1])
        centres = _BUMP_CENTRES.reshape(-1, *(1,) * len(tasks))
        exponent = _BUMP_KAPPA * (np.cos(turn[:, None] - centres) - 1.0)
        # A bump's far tail is left 0, not a float32 subnormal: one carries nothing, and every multiply
        # by one is some 100 times slower on x86 (a decision's forward pass took five times as long).
        bumps = np.zeros(exponent.shape)
        np.exp(exponent, out=bumps, where=exponent >= _LOG_FLOAT32_TINY)
        reach = [site.reach] if goal_reach is None else [site.reach, goal_reach]
        return [sin_cos.reshape(-1, *tasks), *reach, bumps.reshape(-1, *tasks)]

    def encode_a(self, xy: np.ndarray, site: Site, theta: Value, goal_rel: Value, arm: Index) -> np.ndarray:
        """The block seen at xy (..., 2) with yaw theta; `site`: each arm's yaw and reach there."""
        # One task, its angles float64 (np.float64 is a float; a float32 yaw turns in float32 below).
        if (
            self.encoding == "relative"
            and np.ndim(xy) == 1
            and isinstance(theta, float)
            and isinstance(goal_rel, float)
        ):
            return self._relative_one(xy, site, theta, goal_rel, None, int(arm))
        blocks = [np.array([*self._xy(xy), *self._angle(theta), *self._angle(goal_rel), _ARM_CODE[arm]])]
        if self.encoding == "relative":
            blocks += self._relative(site, theta, [goal_rel])
        return _stack(blocks)

    def encode_b(
        self, xy: np.ndarray, site: Site, theta: Value, goal: Index, goal_theta: Value, arm: Index
    ) -> np.ndarray:
        if (
            self.encoding == "relative"
            and np.ndim(xy) == 1
            and isinstance(theta, float)
            and isinstance(goal_theta, float)
        ):
            return self._relative_one(xy, site, theta, goal_theta, int(goal), int(arm))
        blocks = [
            np.array(
                [
                    *self._xy(xy),
                    *self._angle(theta),
                    *self._xy(self.ws.points[goal]),
                    *self._angle(goal_theta),
                    _ARM_CODE[arm],
                ]
            )
        ]
        if self.encoding == "relative":
            phi_goal = self.ws.phi[:, goal]
            blocks += self._relative(
                site, theta, [goal_theta - phi_goal[0], goal_theta - phi_goal[1]], self.ws.reach[:, goal]
            )
        return _stack(blocks)

    def _relative_one(
        self, xy: np.ndarray, site: Site, theta: float, goal_angle: float, goal: int | None, arm: int
    ) -> np.ndarray:
        """One task's `relative` observation (a: goal_angle is goal_rel, goal None; b: goal_theta and
        the goal's index): `encode_a` / `encode_b` to the bit, in half the numpy calls and no numpy scalars.

        A decision at batch 1 encodes one task, where numpy's fixed cost per call (about a microsecond)
        was most of the time. The head's few values are Python floats, made by the same float64
        operations as in the batched path (math's sin and cos are numpy's to the bit here; a test
        holds them to it), and written into the observation at once in its column order; numpy is left
        the bumps, architecture b's 288 cosines and exponentials, which must stay numpy's to keep the bits."""
        k = 2 * math.pi / float(self.period)
        theta, goal_angle = float(theta), float(goal_angle)  # np.float64 arithmetic is several times slower
        phi = site.phi.tolist()
        reach = site.reach.tolist()
        (x, y), (cx, cy), (hx, hy) = xy.tolist(), self._centre_xy, self._half_xy  # type: ignore[attr-defined]
        x, y = (x - cx) / hx, (y - cy) / hy
        if goal is None:  # a: the turn for each first arm b1 to the one final arm
            turns = [k * (goal_angle - (theta - p)) for p in phi]
            head = [x, y, *_sin_cos(k * theta), *_sin_cos(k * goal_angle), _ARM_CODE_FLOATS[arm]]
        else:  # b: for each (first arm b1, final arm), b1 the outer loop
            goal_phi, goal_xy, goal_reach = self._goal_lists[goal]  # type: ignore[attr-defined]
            final_rels = [goal_angle - p for p in goal_phi]
            turns = [k * (rel - (theta - p)) for p in phi for rel in final_rels]
            head = [x, y, *_sin_cos(k * theta), *goal_xy, *_sin_cos(k * goal_angle), _ARM_CODE_FLOATS[arm]]
            reach += goal_reach
        for turn in turns:
            head += _sin_cos(turn)
        head += reach
        exponent = np.subtract.outer(np.array(turns), _BUMP_CENTRES)
        np.cos(exponent, out=exponent)
        exponent -= 1.0
        exponent *= _BUMP_KAPPA
        obs = np.zeros(len(head) + len(turns) * TURN_BINS, dtype=np.float32)
        obs[: len(head)] = head
        # The bumps' far tails stay 0, as in `_relative`; float64 exp, cast to float32 as it is stored.
        np.exp(exponent, out=obs[len(head) :].reshape(exponent.shape), where=exponent >= _LOG_FLOAT32_TINY)
        return obs


def _sin_cos(angle: float) -> tuple[float, float]:
    return math.sin(angle), math.cos(angle)


def _stack(blocks: list) -> np.ndarray:
    """Blocks of columns, each (k, ...), -> float32 observations (..., d); one task's is (d,) as it comes."""
    obs = np.concatenate(blocks, dtype=np.float32)
    return obs if obs.ndim == 1 else np.ascontiguousarray(np.moveaxis(obs, 0, -1))
