"""An exact minimal-move planner over the paper's discrete action set.

Why it is small. A move by arm b keeps the block's yaw relative to b,
theta - phi_b(p). Two moves in a row by the same arm can always be merged into
one, so a shortest plan alternates arms: b1 picks at the start s, places at
p_1 in M'_m, the other arm takes it to p_2, ..., and the k-th move (by b_k)
places it at the goal g. Each hand-over at p_i adds
    sigma_i * (phi_L(p_i) - phi_R(p_i)),   sigma_i = +1 if b_i is left else -1,
to the yaw relative to the carrying arm, with signs alternating along the
plan, so the final yaw relative to b_k is

    theta_0 - phi_b1(s) + sum_i sigma_i * Delta(p_i).

A k-move plan succeeds when that lands within epsilon of the goal yaw
relative to b_k (theta_g - phi_bk(g)). The search is over sums of k-1 values of
Delta with alternating signs: meet in the middle, with the sums of each half
precomputed once per workspace and sorted, and one vectorised nearest-value
search on the circle per query. Iterating k = 1, 2, ... gives the fewest moves;
at that k the nearest match gives the smallest final error (the tie-break).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_sim.config import ARMS
from dualarm_sim.errors import UnreachableError
from dualarm_sim.task.dynamics import Rules, Site, at_points, carry, check_margin
from dualarm_sim.task.kinematics import wrap
from dualarm_sim.task.workspace import Workspace, grid_point, workspace_for

if TYPE_CHECKING:
    import gymnasium as gym

    from dualarm_sim.config import CellConfig

DEFAULT_MAX_MOVES = 6
SIGN = (1.0, -1.0)  # hand-over sign of each arm as the carrier before it: left +, right -
PLANNER_MARGIN = "the planner's margin"  # how a margin error names it


@dataclass(frozen=True)
class Plan:
    """A shortest plan: (arm, index into M') per move; the last move places at the goal."""

    moves: tuple[tuple[int, int], ...]
    error: float  # final yaw error, radians

    @property
    def n_moves(self) -> int:
        return len(self.moves)


@dataclass(frozen=True)
class _HalfSums:
    """Sorted sums (mod period) of m hand-over terms with alternating signs, first sign +."""

    values: np.ndarray  # (n,) in [0, period)
    members: np.ndarray  # (n, m) indices into M'_m of one plan giving each value


class Planner:
    def __init__(self, ws: Workspace, rules: Rules, max_moves: int = DEFAULT_MAX_MOVES):
        if max_moves < 1:
            raise ValueError("max_moves must be at least 1")
        self.ws, self.rules, self.max_moves = ws, rules, max_moves
        self.period = rules.period
        # Built now, not at the first long query, so query latency is what a user sees.
        for m in range(max_moves // 2 + 1):  # up to the longer half of max_moves - 1 hand-overs
            for sign in SIGN:
                self._sums(m, sign)

    @functools.cached_property
    def _turns(self) -> _HalfSums:
        """Distinct hand-over turns Delta (mod period), each with one point of M'_m giving it."""
        return _sorted_unique(np.mod(self.ws.handover_turn, self.period), np.arange(len(self.ws.mutual))[:, None])

    # A per-class cache holds each Planner for good (B019); planner_for keeps at most 8 planners alive anyway.
    @functools.cache  # noqa: B019
    def _sums(self, m: int, sign: float) -> _HalfSums:
        if m == 0:
            return _HalfSums(np.zeros(1), np.zeros((1, 0), dtype=np.int64))
        turns = self._turns
        rest = self._sums(m - 1, -sign)  # the remaining terms start with the other sign
        values = np.mod(sign * turns.values[:, None] + rest.values[None, :], self.period).ravel()
        members = np.concatenate(
            [np.repeat(turns.members, len(rest.values), 0), np.tile(rest.members, (len(turns.values), 1))], 1
        )
        return _sorted_unique(values, members)

    def _nearest(self, target: float, n_terms: int, first_sign: float) -> tuple[float, np.ndarray]:
        """Best sum of n_terms alternating-sign turns to `target`: (circular error, M'_m members)."""
        h1 = n_terms // 2
        a = self._sums(h1, first_sign)
        b = self._sums(n_terms - h1, first_sign * (-1.0) ** h1)
        want = np.mod(target - a.values, self.period)
        idx = np.searchsorted(b.values, want)
        hi, lo = idx % len(b.values), idx - 1
        err_hi = np.abs(wrap(b.values[hi] - want, self.period))
        err_lo = np.abs(wrap(b.values[lo] - want, self.period))
        pick_hi = err_hi <= err_lo
        err = np.where(pick_hi, err_hi, err_lo)
        i = int(np.argmin(err))
        j = int(hi[i] if pick_hi[i] else lo[i])
        return float(err[i]), np.concatenate([a.members[i], b.members[j]])

    def solve(
        self,
        start: int,
        theta: float,
        final_rel: np.ndarray,
        final_ok: np.ndarray,
        site: Site | None = None,
        tolerance: float | None = None,
    ) -> Plan | None:
        """Shortest plan from (start, theta) so that a final arm b with final_ok[b] ends with
        yaw relative to b within `tolerance` (default epsilon) of final_rel[b]; None if none within max_moves.

        `site`: each arm's yaw and reach where the block really lies, when off the grid point `start`."""
        ws = self.ws
        tol = self.rules.tolerance if tolerance is None else tolerance
        site = at_points(ws, start) if site is None else site
        starters = [arm for arm in (0, 1) if site.reach[arm]]
        for k in range(1, self.max_moves + 1):
            best: tuple[float, int, np.ndarray] | None = None
            for b1 in starters:
                bk = b1 if k % 2 else 1 - b1
                if not final_ok[bk]:
                    continue
                target = final_rel[bk] - (theta - site.phi[b1])
                if k == 1:
                    err, points = abs(float(wrap(target, self.period))), np.zeros(0, dtype=np.int64)
                else:
                    err, points = self._nearest(target, k - 1, SIGN[b1])
                if err <= tol and (best is None or err < best[0]):
                    best = (err, b1, points)
            if best is not None:
                err, b1, points = best
                return self._plan(b1, points, err)
        return None

    def _plan(self, b1: int, points: np.ndarray, err: float) -> Plan:
        moves = [((b1 + i) % 2, int(self.ws.mutual[p])) for i, p in enumerate(points)]
        moves.append(((b1 + len(points)) % 2, -1))  # -1: the goal, whatever index it has
        return Plan(tuple(moves), err)

    # -- the two architectures' goals ---------------------------------------------------------

    def solve_b(
        self,
        start: int,
        theta: float,
        goal: int,
        goal_theta: float,
        site: Site | None = None,
        tolerance: float | None = None,
    ) -> Plan | None:
        """Architecture b: either arm that reaches the goal may make the final move."""
        final_rel = goal_theta - self.ws.phi[:, goal]
        plan = self.solve(start, theta, final_rel, self.ws.reach[:, goal], site, tolerance)
        return plan and _with_goal(plan, goal)

    def solve_a(
        self,
        start: int,
        theta: float,
        final_arm: int,
        goal_rel: float,
        goal: int = -1,
        site: Site | None = None,
        tolerance: float | None = None,
    ) -> Plan | None:
        """Architecture a: the final arm is fixed; goal_rel is theta_g^rel for it."""
        final_rel = np.array([goal_rel, goal_rel])
        final_ok = np.array([final_arm == 0, final_arm == 1])
        plan = self.solve(start, theta, final_rel, final_ok, site, tolerance)
        return plan and _with_goal(plan, goal)


def _sorted_unique(values: np.ndarray, members: np.ndarray) -> _HalfSums:
    """Sort by value and keep one plan per distinct value (mirror-image points give equal sums)."""
    order = np.argsort(values, kind="stable")
    values, members = values[order], members[order]
    keep = np.concatenate([[True], np.diff(values) > 1e-12])
    return _HalfSums(values[keep], members[keep])


def _with_goal(plan: Plan, goal: int) -> Plan:
    arm, _ = plan.moves[-1]
    return Plan(plan.moves[:-1] + ((arm, int(goal)),), plan.error)


class PlannerPolicy:
    """The planner as a closed-loop policy for either env: replans from every observed state.

    It reads the env's task state (`env.unwrapped` of a hand-over env), so it
    works with every observation encoding; in the stochastic mode it plans from
    the block's measured pose, as a deployed planner would.

    `margin` (rad): in a noisy cell, plan for a final yaw within epsilon less the
    margin, so the last placement's own error still lands it within epsilon; the
    plan may take more moves. Where no plan within max_moves keeps that margin,
    the shortest within epsilon.
    """

    def __init__(self, env: gym.Env, max_moves: int = DEFAULT_MAX_MOVES, margin: float = 0.0) -> None:
        self.env = env.unwrapped
        core = self.env.core
        self.core = core
        check_margin(margin, core.rules.tolerance, PLANNER_MARGIN)
        self.planner = planner_for(core.ws, core.rules, max_moves)
        self.tolerances = (core.rules.tolerance - margin, core.rules.tolerance) if margin else (None,)
        self._slot = {int(p): i for i, p in enumerate(core.ws.mutual)}

    def plan(self) -> Plan | None:
        s, c = self.env.state, self.core
        _, theta, site = self.env.measured()
        goal, goal_theta, goal_rel = self.env.believed_goal()
        for tol in self.tolerances:
            if c.arch == "a":
                plan = self.planner.solve_a(s.pos, theta, c.final_arm, goal_rel, goal, site, tol)
            else:
                plan = self.planner.solve_b(s.pos, theta, goal, goal_theta, site, tol)
            if plan is not None:
                return plan
        return None

    def __call__(self, obs: np.ndarray | None = None, info: dict | None = None) -> int:
        plan = self.plan()
        if plan is None:
            # No plan within the cap: any feasible move keeps the episode legal until it is truncated.
            mask = self.env.action_masks()
            return int(np.flatnonzero(mask)[0]) if mask.any() else 0
        return self.action_of(plan)

    def action_of(self, plan: Plan) -> int:
        m = len(self.core.ws.mutual)
        arm, dest = plan.moves[0]
        if plan.n_moves == 1:
            # Architecture b's final moves come last; in a, the rule makes the final move anyway.
            return 2 * m + arm if self.core.arch == "b" else 0
        return arm * m + self._slot[dest]


@functools.lru_cache(maxsize=8)
def planner_for(ws: Workspace, rules: Rules, max_moves: int = DEFAULT_MAX_MOVES) -> Planner:
    """One planner (and its precomputed sums) per workspace and rule set."""
    return Planner(ws, rules, max_moves)


Pose = tuple[np.ndarray, float]  # a block's (xy in metres, yaw in radians)


def query(config: CellConfig, start: Pose, goal: Pose, arch: str = "b", max_moves: int = DEFAULT_MAX_MOVES) -> dict:
    """The minimal-move plan from `start` to `goal` (both points of M'), replayed move by move:
    {"found": False, "max_moves"} when none within the cap, else the moves (arm, place point in mm,
    block yaw after in degrees), their number and the final yaw error (degrees)."""
    ws = workspace_for(config)
    planner = planner_for(ws, Rules.from_config(config), max_moves)
    (start_xy, theta), (goal_xy, goal_theta) = start, goal
    start_i, goal_i = (grid_point(ws, xy, what) for xy, what in ((start_xy, "--start"), (goal_xy, "--goal")))
    if arch == "a":
        if ws.reach[0, goal_i] == ws.reach[1, goal_i]:
            raise UnreachableError(
                "architecture a needs a goal that only one arm reaches (in M' - M'_m); "
                f"goal ({goal_xy[0] * 1e3:g}, {goal_xy[1] * 1e3:g}) mm is in the mutual space"
            )
        final_arm = 0 if ws.reach[0, goal_i] else 1
        plan = planner.solve_a(start_i, theta, final_arm, float(goal_theta - ws.phi[final_arm, goal_i]), goal_i)
    else:
        plan = planner.solve_b(start_i, theta, goal_i, goal_theta)
    if plan is None:
        return {"found": False, "max_moves": max_moves}
    rows: list[dict[str, Any]] = []
    yaw, pos = theta, start_i
    for arm, dest in plan.moves:
        yaw, pos = float(carry(ws, arm, pos, dest, yaw)), dest
        rows.append(
            {
                "arm": ARMS[arm],
                "to_mm": [round(float(v) * 1e3, 1) for v in ws.points[dest]],
                "yaw_deg": round(math.degrees(yaw), 2),
            }
        )
    return {"found": True, "moves": rows, "n_moves": plan.n_moves, "orientation_error_deg": math.degrees(plan.error)}
