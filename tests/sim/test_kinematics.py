import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualarm_sim.task.dynamics import carry
from dualarm_sim.task.kinematics import (
    Arm,
    base_yaw,
    forward,
    grasp_feasible,
    inverse,
    joint_correction,
    relative_yaw,
    within_limits,
    wrap,
)
from dualarm_sim.task.workspace import workspace_for


@pytest.fixture(scope="module")
def left(cell):
    return Arm.from_config(cell, 0)


coords = st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(0.0, 0.3))


@settings(max_examples=300, deadline=None)
@given(coords)
def test_ik_then_fk_returns_the_point_with_a_level_gripper(cell, p):
    for arm in (0, 1):
        model = Arm.from_config(cell, arm)
        sol = inverse(model, np.array(p))
        if not sol.reachable:
            continue
        chain = forward(model, sol.q)
        assert np.allclose(chain["grasp"], p, atol=1e-9, rtol=0)
        assert abs(sol.q[1] + sol.q[2] + sol.q[3]) < 1e-12  # level gripper
        # The wrist sits wrist_to_grasp behind the grasp point at the same height.
        assert chain["wrist"][2] == pytest.approx(p[2], abs=1e-9)


def test_ik_round_trip_holds_on_a_batch(left):
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-0.1, 0.1, 5000), rng.uniform(-0.2, 0.2, 5000), rng.uniform(0, 0.2, 5000)])
    sol = inverse(left, p)
    assert sol.reachable.mean() > 0.5
    grasp = forward(left, sol.q[sol.reachable])["grasp"]
    assert np.max(np.abs(grasp - p[sol.reachable])) < 1e-9


def test_unreachable_points_are_rejected(cell, left):
    far = np.array([0.2, 0.0, 0.04])  # 0.41 m from the left base: beyond humerus + forearm + gripper
    assert not inverse(left, far).reachable
    assert not grasp_feasible(cell, 0, far)
    behind = np.array([-0.35, 0.0, 0.04])  # behind the base: needs a 180 degree base turn
    assert inverse(left, behind).reachable and not within_limits(left, inverse(left, behind).q)
    assert not grasp_feasible(cell, 0, behind)
    inside_base = np.array([-0.20, 0.0, 0.04])
    assert not grasp_feasible(cell, 0, inside_base)
    under_table = np.array([-0.05, 0.0, -0.02])
    assert not grasp_feasible(cell, 0, under_table)


def test_folded_arm_hitting_its_base_is_infeasible(cell, left):
    # Close to the base the forearm must come down past the base column.
    p = np.array([-0.21 + 0.09, 0.0, 0.07])
    sol = inverse(left, p)
    assert sol.reachable and within_limits(left, sol.q)
    assert not grasp_feasible(cell, 0, p)


def test_yaw_of_a_level_gripper_is_the_azimuth_from_the_base(left):
    q = np.array([0.3, 1.0, -1.6, 0.6, 0.0])
    grasp = forward(left, q)["grasp"]
    assert base_yaw(left.base_xy, grasp) == pytest.approx(left.facing + 0.3)


def test_pick_and_place_preserves_the_relative_orientation_to_that_arm(cell):
    ws = workspace_for(cell)
    rng = np.random.default_rng(0)
    for arm in (0, 1):
        reach = np.flatnonzero(ws.reach[arm])
        src, dst = rng.choice(reach, 200), rng.choice(reach, 200)
        theta = rng.uniform(-np.pi, np.pi, 200)
        after = carry(ws, arm, src, dst, theta)
        before_rel = relative_yaw(theta, ws.base_xy[arm], ws.points[src])
        after_rel = relative_yaw(after, ws.base_xy[arm], ws.points[dst])
        assert np.allclose(wrap(after_rel - before_rel), 0, atol=1e-12)


def test_a_handover_changes_the_relative_orientation_by_the_yaw_difference(cell):
    ws = workspace_for(cell)
    rng = np.random.default_rng(1)
    start = rng.choice(np.flatnonzero(ws.reach[0]), 100)
    p = rng.choice(ws.mutual, 100)
    theta = rng.uniform(-np.pi, np.pi, 100)
    at_p = carry(ws, 0, start, p, theta)  # left carries the block to the hand-over point
    rel_left = relative_yaw(theta, ws.base_xy[0], ws.points[start])
    rel_right = relative_yaw(at_p, ws.base_xy[1], ws.points[p])  # what the right arm now holds
    turn = ws.phi[0, p] - ws.phi[1, p]
    assert np.allclose(wrap(rel_right - rel_left - turn), 0, atol=1e-12)
    # Handing it back at p undoes the turn: the sign follows the direction of the hand-over.
    rel_left_again = relative_yaw(at_p, ws.base_xy[0], ws.points[p])
    assert np.allclose(wrap(rel_left_again - rel_right + turn), 0, atol=1e-12)


def test_a_joint_correction_moves_the_grasp_point_by_the_error_turning_base_shoulder_and_elbow_only(left):
    q = inverse(left, np.array([-0.05, 0.08, 0.07])).q
    error = np.array([0.004, -0.003, -0.006])
    dq = joint_correction(left, q, error)
    moved = forward(left, q + dq)["grasp"] - forward(left, q)["grasp"]
    assert np.linalg.norm(moved - error) < 0.15 * np.linalg.norm(error)  # first order, damped: a loop iterates
    assert dq[3] == 0.0 and dq[4] == 0.0  # the wrist left alone: a servo zero's error is taken back where it is


def test_a_joint_correction_takes_back_shoulder_and_elbow_zero_errors_and_levels_the_gripper(left):
    q = inverse(left, np.array([-0.05, 0.08, 0.07])).q
    zeros = np.radians([0.0, 3.0, 3.0, 0.0, 0.0])  # what the servos turn past their commands
    at = forward(left, q)["grasp"]
    q_true = q.copy()
    for _ in range(3):  # the closed loop's looks
        dq = joint_correction(left, q_true, at - forward(left, q_true + zeros)["grasp"])
        q_true = q_true + dq
    truly = q_true + zeros
    assert np.linalg.norm(forward(left, truly)["grasp"] - at) < 2e-4
    assert abs(truly[1] + truly[2] + truly[3]) < np.radians(0.5)  # level again, not 6 deg nose up


def test_a_joint_correction_stops_a_joint_at_its_travel_and_moves_the_others(left):
    q = inverse(left, np.array([-0.21, 0.20, 0.07])).q  # straight ahead of the base's +90 degree end
    q[0] = left.limits[0, 1]
    error = np.array([-0.005, 0.0, -0.004])  # sideways (the base would turn past +90) and down
    dq = joint_correction(left, q, error)
    assert q[0] + dq[0] <= left.limits[0, 1] + 1e-12
    moved = forward(left, q + dq)["grasp"] - forward(left, q)["grasp"]
    assert moved[2] == pytest.approx(error[2], abs=3e-4)  # shoulder and elbow still do their part
