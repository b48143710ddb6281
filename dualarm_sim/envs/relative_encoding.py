"""The `relative` encoding's columns for one task, compiled: the one loop that both a batch of tasks and a
single decision run, so that the two give the network the same bits by construction.

At batch 1 the fixed cost of a numpy call (about a microsecond) was most of an encoding, and a
decision encodes one task. Compiled, a row costs what its arithmetic costs. The bumps are also
computed only where they can be nonzero: further than `_WINDOW` bins from a turn's nearest bin a bump
is below float32's least normal and is left 0, not a subnormal. A subnormal carries nothing, and every
multiply by one is some 100 times slower on x86 (a decision's forward pass took five times as long).

Every value is made by float64 operations in the order the encoding defines, then stored as float32.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TURN_BINS = 72
_BUMP_KAPPA = 400.0  # von Mises concentration: a bump about 3 degrees wide (1/sqrt(kappa) rad)
_BUMP_CENTRES = np.linspace(0, 2 * np.pi, TURN_BINS, endpoint=False)
_BIN = 2 * np.pi / TURN_BINS
_LOG_FLOAT32_TINY = float(np.log(np.finfo(np.float32).tiny))  # exp of less is below the least normal float32
# How many bins from a turn's nearest bin a bump can still reach float32's least normal: the bins within
# acos(1 + log(tiny) / kappa) of the turn, which is half a bin from its nearest at most; one more for rounding.
_WINDOW = math.floor(math.acos(1.0 + _LOG_FLOAT32_TINY / _BUMP_KAPPA) / _BIN + 0.5) + 1


def size(arch: str) -> int:
    """Columns of a task's row: architecture a's, or b's (with a goal point, two final arms)."""
    return 13 + 2 * TURN_BINS if arch == "a" else 21 + 4 * TURN_BINS


@njit(cache=True)
def _fill_row(
    out: np.ndarray,
    x: float,
    y: float,
    theta: float,
    goal_angle: float,
    goal: int,
    phi0: float,
    phi1: float,
    reach0: float,
    reach1: float,
    arm_code: float,
    tables: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    k: float,
) -> None:
    """One task's row into `out` (zeros where the bumps go). (x, y): where the block is seen; goal -1
    (architecture a: goal_angle is the target relative yaw) or the goal's grid point (b: goal_angle is its
    yaw); phi and reach: each arm's gripper yaw at the block and whether it picks there; `tables`: the
    positions' scaling (centre x, centre y, half x, half y), and each grid point's scaled xy, arms' yaws and
    reach, for the goal."""
    box, points_xy, points_phi, points_reach = tables
    out[0], out[1] = (x - box[0]) / box[2], (y - box[1]) / box[3]
    out[2], out[3] = math.sin(k * theta), math.cos(k * theta)
    col = 4
    if goal >= 0:
        out[4], out[5] = points_xy[goal, 0], points_xy[goal, 1]
        col = 6
        rels = (goal_angle - points_phi[0, goal], goal_angle - points_phi[1, goal])
        n_final = 2
    else:
        rels = (goal_angle, 0.0)
        n_final = 1
    out[col], out[col + 1], out[col + 2] = math.sin(k * goal_angle), math.cos(k * goal_angle), arm_code
    col += 3
    # The turn still needed for each (first arm b1, final arm), b1 the outer loop: its sin and cos,
    # then, after the reach flags, its ring of bumps.
    n_turns = 2 * n_final
    reach_col = col + 2 * n_turns
    bumps = reach_col + 2 * n_final
    for b1 in range(2):
        phi = phi0 if b1 == 0 else phi1
        for f in range(n_final):
            turn = k * (rels[f] - (theta - phi))
            i = b1 * n_final + f
            out[col + 2 * i], out[col + 2 * i + 1] = math.sin(turn), math.cos(turn)
            _bumps(out, bumps + i * TURN_BINS, turn)
    out[reach_col], out[reach_col + 1] = reach0, reach1
    if goal >= 0:
        out[reach_col + 2], out[reach_col + 3] = points_reach[0, goal], points_reach[1, goal]


@njit(cache=True)
def _bumps(out: np.ndarray, start: int, turn: float) -> None:
    nearest = int(math.floor(turn / _BIN + 0.5))
    for offset in range(-_WINDOW, _WINDOW + 1):
        b = (nearest + offset) % TURN_BINS
        exponent = _BUMP_KAPPA * (math.cos(turn - _BUMP_CENTRES[b]) - 1.0)
        if exponent >= _LOG_FLOAT32_TINY:
            out[start + b] = math.exp(exponent)


@njit(cache=True)
def one(
    xy: np.ndarray,
    theta: float,
    goal_angle: float,
    goal: int,
    phi: np.ndarray,
    reach: np.ndarray,
    arm_code: float,
    tables: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    k: float,
    d: int,
) -> np.ndarray:
    """One task's observation (d,)."""
    out = np.zeros(d, np.float32)
    _fill_row(out, xy[0], xy[1], theta, goal_angle, goal, phi[0], phi[1], reach[0], reach[1], arm_code, tables, k)
    return out


@njit(cache=True)
def many(
    out: np.ndarray,
    xy: np.ndarray,
    theta: np.ndarray,
    goal_angle: np.ndarray,
    goal: np.ndarray,
    phi: np.ndarray,
    reach: np.ndarray,
    arm_code: np.ndarray,
    tables: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    k: float,
) -> None:
    """n tasks' observations into `out` (n, d) of zeros; xy (n, 2), phi and reach (2, n), the rest (n,)."""
    for i in range(len(theta)):
        _fill_row(
            out[i], xy[i, 0], xy[i, 1], theta[i], goal_angle[i], goal[i], phi[0, i], phi[1, i],
            reach[0, i], reach[1, i], arm_code[i], tables, k,
        )  # fmt: skip
