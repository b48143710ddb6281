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
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from dualarm_sim.kinematics import angle_error, wrap
from dualarm_sim.workspace import Workspace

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

    @classmethod
    def from_config(cls, config, **overrides) -> "Rules":
        t = config.task
        base = {"tolerance": t.orientation_tolerance, "period": t.block_symmetry, "max_steps": t.max_steps}
        return cls(**{**base, **overrides})


class Transition(NamedTuple):
    pos: np.ndarray  # block position index after the step
    theta: np.ndarray  # block yaw after the step
    arm: np.ndarray  # the arm that last moved the block
    reward: np.ndarray
    terminated: np.ndarray
    outcome: np.ndarray  # CR / CRWA / WR for a terminating step, else RUNNING
    moved: np.ndarray  # a pick-and-place was executed (infeasible requests move nothing)


def select(condition, if_true, if_false):
    """np.where that stays cheap for one task: the single env steps scalars through these rules."""
    if isinstance(condition, (bool, np.bool_)):
        return if_true if condition else if_false
    return np.where(condition, if_true, if_false)


def carry(ws: Workspace, arm, src, dst, theta):
    """Yaw after `arm` picks the block at index src and places it at index dst."""
    return wrap(theta + ws.phi[arm, dst] - ws.phi[arm, src])


def n_actions(ws: Workspace, arch: str) -> int:
    """Architecture a: {L, R} x M'_m. Architecture b adds the two final moves, last."""
    return 2 * len(ws.mutual) + (2 if arch == "b" else 0)


def decode_action(ws: Workspace, action):
    """(arm, index into M'_m, is_final) of an action number; for a final, the index is 0."""
    m = len(ws.mutual)
    final = action >= 2 * m
    arm = select(final, action - 2 * m, action // m)
    slot = select(final, 0, action % m)
    return arm, slot, final


def step_b(ws: Workspace, rules: Rules, pos, theta, prev_arm, goal, goal_theta, action) -> Transition:
    """Architecture b: the policy also chooses when to make the final move (reward of III-B-2b)."""
    arm, slot, final = decode_action(ws, action)
    dst = select(final, goal, ws.mutual[slot])
    feasible = ws.reach[arm, pos] & ws.reach[arm, dst]
    new_theta = carry(ws, arm, pos, dst, theta)
    error = angle_error(new_theta, goal_theta, rules.period)
    hit = error <= rules.tolerance
    reward = select(feasible, select(final, select(hit, rules.success_reward, -rules.orientation_cost * error),
                                     rules.step_reward), rules.infeasible_reward)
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


def final_ready(ws: Workspace, rules: Rules, final_arm: int, pos, theta, goal_rel):
    """Architecture a's rule: the final arm can pick here and would place the block within epsilon."""
    rel = theta - ws.phi[final_arm, pos]
    return ws.reach[final_arm, pos] & (angle_error(rel, goal_rel, rules.period) <= rules.tolerance)


def step_a(ws: Workspace, rules: Rules, final_arm: int, pos, theta, prev_arm, goal, goal_rel, action) -> Transition:
    """Architecture a: the rule makes the final move as soon as it succeeds; else the policy's move.

    Reward 0 for the step that makes the final move, -1 for every other step.
    """
    ready = final_ready(ws, rules, final_arm, pos, theta, goal_rel)
    arm, slot, _ = decode_action(ws, action)
    arm = select(ready, final_arm, arm)
    dst = select(ready, goal, ws.mutual[slot])
    feasible = ws.reach[arm, pos]  # every point of M'_m, and the goal, is reachable by its arm
    new_theta = carry(ws, arm, pos, dst, theta)
    return Transition(
        pos=select(feasible, dst, pos),
        theta=select(feasible, new_theta, theta),
        arm=select(feasible, arm, prev_arm),
        reward=select(ready, 0.0, rules.step_reward),
        terminated=ready,
        outcome=select(ready, CR, RUNNING),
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


def feasible_actions(ws: Workspace, arch: str, pos, goal) -> np.ndarray:
    """Action mask(s), shape (..., n_actions): the acting arm can pick here (and, if final, place at the goal).

    A read-only view for a single task: copy it before handing it out.
    """
    table, point_code = _mask_table(ws, arch)
    return table[point_code[pos] + 4 * point_code[goal]]
