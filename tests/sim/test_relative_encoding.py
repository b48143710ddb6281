"""The `relative` encoding's compiled rows: the encoding's definition to the bit, one task as a batch."""

import math

import numpy as np
import pytest

from dualarm_sim.envs.core import HandoverCore
from dualarm_sim.envs.relative_encoding import _BUMP_CENTRES, _BUMP_KAPPA, TURN_BINS

TINY = np.finfo(np.float32).tiny


def defined_bumps(turn: np.ndarray) -> np.ndarray:
    """Each turn's ring of TURN_BINS von Mises bumps, every bin computed, those below float32's least normal at 0."""
    bumps = np.exp(_BUMP_KAPPA * (np.cos(turn[:, None] - _BUMP_CENTRES) - 1.0))
    return np.where(bumps >= TINY, bumps, 0.0).astype(np.float32)


@pytest.mark.parametrize("arch", ["a", "b"])
def test_the_bumps_computed_near_each_turn_are_every_bin_of_the_definition(arch):
    # The compiled rows compute a turn's bumps only within a few bins of it; the rest must be 0 by definition.
    core = HandoverCore.build(None, arch, "relative")
    rng = np.random.default_rng(4)
    n = 3000
    pos, goal = rng.integers(0, len(core.ws.points), (2, n))
    # yaws all over, and yaws that put a turn at a bin's edge or a window's, where rounding decides
    step = 2 * math.pi / TURN_BINS / 2
    theta = np.concatenate([rng.uniform(-40.0, 40.0, n // 2), np.round(rng.uniform(-40, 40, n - n // 2) / step) * step])
    goal_theta = rng.uniform(-np.pi, np.pi, n)
    arm = rng.integers(-1, 2, n)
    site = core.site(pos)
    obs = core.encode(pos, (core.ws.points[pos], theta, site), arm, goal, goal_theta, core.goal_rel(goal, goal_theta))
    k = 2 * math.pi / core.encoder.period
    if arch == "a":
        rels = [core.goal_rel(goal, goal_theta)]
    else:
        rels = [goal_theta - core.ws.phi[0, goal], goal_theta - core.ws.phi[1, goal]]
    turns = [k * (rel - (theta - site.phi[b1])) for b1 in range(2) for rel in rels]
    n_turns = len(turns)
    bumps = obs[:, -n_turns * TURN_BINS :].reshape(n, n_turns, TURN_BINS)
    for i, turn in enumerate(turns):
        assert bumps[:, i].tobytes() == defined_bumps(turn).tobytes()
        assert np.array_equal(obs[:, 7 + 2 * i if arch == "a" else 9 + 2 * i], np.sin(turn).astype(np.float32))


@pytest.mark.parametrize("arch", ["a", "b"])
@pytest.mark.parametrize("on_grid", [True, False])
def test_one_task_is_encoded_to_the_bit_as_in_a_batch(arch, on_grid):
    # A decision encodes one task through its own short path (observations.Encoder._relative_one); the
    # batched envs and the training encode many at once: the network must see the same numbers.
    core = HandoverCore.build(None, arch, "relative", final_robot="right")
    rng = np.random.default_rng(3)
    n = 400
    pos = rng.integers(0, len(core.ws.points), n)
    goal = rng.integers(0, len(core.ws.points), n)
    theta = rng.uniform(-12.0, 12.0, n)  # past a turn too: the encoding wraps nothing itself
    goal_theta = rng.uniform(-np.pi, np.pi, n)
    goal_rel = core.goal_rel(goal, goal_theta)
    arm = rng.integers(-1, 2, n)
    offset = None if on_grid else rng.normal(0.0, 0.01, (n, 2))
    xy, seen, site = core.measure(pos, theta, offset)
    batch = core.encode(pos, (xy, seen, site), arm, goal, goal_theta, goal_rel)
    for i in range(n):
        one_site = None if on_grid else core.site(int(pos[i]), offset[i])
        measured = (core.ws.points[pos[i]] + (0 if on_grid else offset[i]), float(theta[i]), one_site)
        one = core.encode(int(pos[i]), measured, int(arm[i]), int(goal[i]), float(goal_theta[i]), float(goal_rel[i]))
        assert one.dtype == np.float32 and one.shape == (core.encoder.size,)
        assert one.tobytes() == batch[i].tobytes(), i


def test_a_float32_yaw_is_encoded_as_a_batch_of_float32_yaws():
    core = HandoverCore.build(None, "b", "relative")
    theta = np.array([0.3, -2.0, 4.0], dtype=np.float32)
    pos, goal = np.array([3, 40, 77]), np.array([10, 5, 120])
    batch = core.encode(pos, (core.ws.points[pos], theta, None), np.array([0, 1, -1]), goal, np.zeros(3), np.zeros(3))
    for i in range(3):
        one = core.encode(int(pos[i]), (core.ws.points[pos[i]], theta[i], None), [0, 1, -1][i], int(goal[i]), 0.0, 0.0)
        assert one.tobytes() == batch[i].tobytes()


def test_one_site_broadcasts_against_a_batch_of_goals():
    core = HandoverCore.build(None, "b", "relative")
    pos, goals = 40, np.array([5, 77, 120, 300])
    theta, goal_theta, arm = 0.4, np.array([0.1, -1.0, 2.0, 3.0]), 1
    batch = core.encode(pos, (core.ws.points[pos], theta, None), arm, goals, goal_theta, 0.0)
    assert batch.shape == (4, core.encoder.size)
    for i, goal in enumerate(goals):
        one = core.encode(pos, (core.ws.points[pos], theta, None), arm, int(goal), float(goal_theta[i]), 0.0)
        assert one.tobytes() == batch[i].tobytes()
