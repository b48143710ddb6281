"""The discrete hand-over task of the paper (section III): moves, rewards, outcomes.

A *move* is one pick-and-place by one arm: it picks the block where it is and
places it at a point of M'_m (or, for the final move, at the goal). The block
keeps its yaw relative to the arm that carries it, so a move by arm b from p1
to p2 turns it by phi_b(p2) - phi_b(p1).

These functions are the only place the task's rules live. They take numpy
scalars or arrays alike (batched over tasks), so the single env, the batched
env and the planner's brute-force check all step through the same code.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from dualarm_sim.task.kinematics import angle_error, wrap
from dualarm_sim.task.workspace import Workspace

if TYPE_CHECKING:
    from dualarm_sim.config import CellConfig

# One task's numbers (the single env steps Python scalars through these rules) or a batch's arrays (the vector
# env); what the rules return follows their inputs (`select`), so it is Any to mypy.
Index = int | np.integer | np.ndarray  # a grid point, an arm, an action
Value = float | np.floating | np.ndarray  # a yaw, a relative yaw

# Outcome classes of the paper's Fig. 8a; code 0 while an episode runs.
OUTCOMES = ("", "cr", "crwa", "wr", "nf")
RUNNING, CR, CRWA, WR, NF = range(5)
NO_ARM = -1  # no arm has moved the block yet


@dataclass(frozen=True)
class Rules:
    """What decides success and reward; tolerances come from the cell, rewards from the paper."""

    tolerance: float  # epsilon, radians
    period: float  # block symmetry, radians (2*pi for a marked block)
    max_steps: int
    success_reward: float = 10.0
    step_reward: float = -1.0
    infeasible_reward: float = -25.0
    orientation_cost: float = 5.0  # C in -C*|dtheta|, per radian; the paper gives no value
    # Architecture a's rule fires only where the final move would land this far inside epsilon (radians;
    # 0, the paper's rule): on a noisy cell a move at epsilon's edge misses about half the time.
    final_margin: float = 0.0

    def __post_init__(self) -> None:
        check_margin(self.final_margin, self.tolerance, "architecture a's final-move margin")

    @property
    def missed_final_reward(self) -> float:
        """Architecture b's reward for a final move that left the block where it was: the worst error's."""
        return -self.orientation_cost * self.period / 2

    @classmethod
    def from_config(cls, config: CellConfig, **overrides: Any) -> Rules:
        t = config.task
        base = {"tolerance": t.orientation_tolerance, "period": t.block_symmetry, "max_steps": t.max_steps}
        return cls(**{**base, **overrides})


class Site(NamedTuple):
    """What the rules need to know about where the block is: each arm's gripper yaw there, and its reach.

    On the grid these are table lookups (`at_points`); in the stochastic mode the
    block lies off the grid and the env computes them from the kinematics.
    """

    phi: np.ndarray  # (2, ...) phi_b at the block
    reach: np.ndarray  # (2, ...) bool: arm b can pick the block there


def check_margin(margin: float, tolerance: float, what: str) -> None:
    """ValueError unless `what`, a margin (rad), leaves some of the orientation tolerance (rad) to aim for."""
    if not 0.0 <= margin < tolerance:
        raise ValueError(
            f"{what} must lie in [0, {np.degrees(tolerance):g}) deg, inside the cell's orientation "
            f"tolerance; got {np.degrees(margin):g}"
        )


def at_points(ws: Workspace, pos: Index) -> Site:
    return Site(ws.phi[:, pos], ws.reach[:, pos])


def for_arm(table: np.ndarray, arm: Index) -> Any:
    """table[arm] of a per-arm (2, ...) table, for one arm or one arm per task."""
    return select(arm == 1, table[1], table[0])


def can_pick(ws: Workspace, arm: Index, pos: Index, site: Site | None = None) -> Any:
    """Can `arm` pick the block at grid point pos (or where `site` says it lies)?"""
    return ws.reach[arm, pos] if site is None else for_arm(site.reach, arm)


class Transition(NamedTuple):
    pos: np.ndarray  # block position index after the step
    theta: np.ndarray  # block yaw after the step
    arm: np.ndarray  # the arm that last moved the block
    reward: np.ndarray
    terminated: np.ndarray
    outcome: np.ndarray  # CR / CRWA / WR for a terminating step, else RUNNING
    moved: np.ndarray  # a pick-and-place was executed (infeasible requests move nothing)


def select(condition: Any, if_true: Any, if_false: Any) -> Any:
    """np.where that stays cheap for one task: the single env steps scalars through these rules."""
    if isinstance(condition, (bool, np.bool_)):
        return if_true if condition else if_false
    return np.where(condition, if_true, if_false)


YawError = Callable[[Any, Any], Any]  # (arm, base rotation) -> placement yaw error, of one task or a batch


def base_turn(ws: Workspace, arm: Index, src: Index, dst: Index, site: Site | None = None) -> Any:
    """How far `arm`'s base turns carrying the block from index src (or where `site` says it lies) to dst."""
    src_phi = ws.phi[arm, src] if site is None else for_arm(site.phi, arm)
    return wrap(ws.phi[arm, dst] - src_phi)


def carry(
    ws: Workspace,
    arm: Index,
    src: Index,
    dst: Index,
    theta: Value,
    site: Site | None = None,
    yaw_error: YawError | None = None,
) -> Any:
    """Yaw after `arm` picks the block at index src (or where `site` says it lies) and places it at dst."""
    turn = base_turn(ws, arm, src, dst, site)
    return wrap(theta + turn if yaw_error is None else theta + turn + yaw_error(arm, turn))


def n_actions(ws: Workspace, arch: str) -> int:
    """Architecture a: {L, R} x M'_m. Architecture b adds the two final moves, last."""
    return 2 * len(ws.mutual) + (2 if arch == "b" else 0)


def decode_action(ws: Workspace, action: Index) -> tuple[Any, Any, Any]:
    """(arm, index into M'_m, is_final) of an action number; for a final, the index is 0."""
    m = len(ws.mutual)
    final = action >= 2 * m
    arm = select(final, action - 2 * m, action // m)
    slot = select(final, 0, action % m)
    return arm, slot, final


class Move(NamedTuple):
    """The pick-and-place a step asks for: which arm, to which grid point, whether it ends the episode."""

    arm: np.ndarray
    dst: np.ndarray
    final: np.ndarray
    feasible: np.ndarray


def move_b(ws: Workspace, pos: Index, action: Index, goal: Index, site: Site | None = None) -> Move:
    arm, slot, final = decode_action(ws, action)
    dst = select(final, goal, ws.mutual[slot])
    return Move(arm, dst, final, can_pick(ws, arm, pos, site) & ws.reach[arm, dst])


def move_a(
    ws: Workspace,
    rules: Rules,
    final_arm: int,
    pos: Index,
    theta: Value,
    goal: Index,
    goal_rel: Value,
    action: Index,
    site: Site | None = None,
) -> Move:
    """Architecture a's rule first: the final move as soon as it would succeed (within the rule's margin),
    else the policy's move."""
    ready = final_ready(ws, rules, final_arm, pos, theta, goal_rel, site)
    arm, slot, _ = decode_action(ws, action)
    arm = select(ready, final_arm, arm)
    dst = select(ready, goal, ws.mutual[slot])
    return Move(arm, dst, ready, can_pick(ws, arm, pos, site))  # M'_m and the goal are reachable by their arm


def step_b(
    ws: Workspace,
    rules: Rules,
    pos: Index,
    theta: Value,
    prev_arm: Index,
    goal: Index,
    goal_theta: Value,
    action: Index,
    site: Site | None = None,
    yaw_error: YawError | None = None,
) -> Transition:
    """Architecture b: the policy also chooses when to make the final move (reward of III-B-2b).

    `site`: where the block really is, when it lies off the grid point `pos`;
    `yaw_error`: the placement's yaw error (the stochastic mode's, or what the physics measured).
    """
    arm, dst, final, feasible = move_b(ws, pos, action, goal, site)
    new_theta = carry(ws, arm, pos, dst, theta, site, yaw_error)
    error = angle_error(new_theta, goal_theta, rules.period)
    hit = error <= rules.tolerance
    reward = select(
        feasible,
        select(final, select(hit, rules.success_reward, -rules.orientation_cost * error), rules.step_reward),
        rules.infeasible_reward,
    )
    outcome = select(final, select(feasible, select(hit, CR, CRWA), WR), RUNNING)
    return Transition(
        pos=select(feasible, dst, pos),
        theta=select(feasible, new_theta, theta),
        arm=select(feasible, arm, prev_arm),
        reward=reward,
        terminated=final,
        outcome=outcome,
        moved=feasible,
    )


def final_ready(
    ws: Workspace, rules: Rules, final_arm: int, pos: Index, theta: Value, goal_rel: Value, site: Site | None = None
) -> Any:
    """Architecture a's rule: the final arm can pick here and would place the block within epsilon, less
    the rule's margin."""
    if site is None:
        rel, reach = theta - ws.phi[final_arm, pos], ws.reach[final_arm, pos]
    else:
        rel, reach = theta - site.phi[final_arm], site.reach[final_arm]
    return reach & (angle_error(rel, goal_rel, rules.period) <= rules.tolerance - rules.final_margin)


def step_a(
    ws: Workspace,
    rules: Rules,
    final_arm: int,
    pos: Index,
    theta: Value,
    prev_arm: Index,
    goal: Index,
    goal_rel: Value,
    action: Index,
    site: Site | None = None,
    yaw_error: YawError | None = None,
) -> Transition:
    """Architecture a: the rule makes the final move as soon as it would succeed; else the policy's move.

    Reward 0 for the step that makes the final move, -1 for every other step. A
    placement's yaw error (stochastic mode) can still make that final move miss:
    its outcome is then crwa.
    """
    arm, dst, ready, feasible = move_a(ws, rules, final_arm, pos, theta, goal, goal_rel, action, site)
    new_theta = carry(ws, arm, pos, dst, theta, site, yaw_error)
    # The final arm's relative yaw is kept by its own move, up to the placement's error.
    hit = (
        ready
        if yaw_error is None
        else (angle_error(new_theta - ws.phi[final_arm, goal], goal_rel, rules.period) <= rules.tolerance)
    )
    return Transition(
        pos=select(feasible, dst, pos),
        theta=select(feasible, new_theta, theta),
        arm=select(feasible, arm, prev_arm),
        reward=select(ready, 0.0, rules.step_reward),
        terminated=ready,
        outcome=select(ready, select(hit, CR, CRWA), RUNNING),
        moved=feasible,
    )


@functools.lru_cache(maxsize=16)
def _mask_table(ws: Workspace, arch: str) -> tuple[np.ndarray, np.ndarray]:
    """The 16 possible masks, indexed by which arms reach the block and the goal, and each point's code."""
    m = len(ws.mutual)
    code = np.arange(16)
    pos_l, pos_r, goal_l, goal_r = (((code >> bit) & 1).astype(bool) for bit in range(4))
    parts = [np.repeat(pos_l[:, None], m, 1), np.repeat(pos_r[:, None], m, 1)]
    if arch == "b":
        parts.append(np.stack([pos_l & goal_l, pos_r & goal_r], 1))
    table = np.concatenate(parts, 1)
    table.flags.writeable = False
    point_code = ws.reach[0].astype(np.int64) + 2 * ws.reach[1]
    return table, point_code


def feasible_actions(ws: Workspace, arch: str, pos: Index, goal: Index, site: Site | None = None) -> np.ndarray:
    """Action mask(s), shape (..., n_actions): the acting arm can pick here (and, if final, place at the goal).

    A read-only view for a single task: copy it before handing it out.
    """
    table, point_code = _mask_table(ws, arch)
    here = point_code[pos] if site is None else site.reach[0].astype(np.int64) + 2 * site.reach[1]
    return table[here + 4 * point_code[goal]]
