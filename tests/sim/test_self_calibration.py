"""Hand-eye self-calibration: the arm model's fit and inverse, and a miscalibrated cell that corrects itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm_sim.cell.arm_fit import sighted
from dualarm_sim.cell.self_calibration import HandEye, fit
from dualarm_sim.physics.check import check_move
from dualarm_sim.physics.randomization import load_preset
from dualarm_sim.physics.sensing import senses_for
from dualarm_sim.physics.simulation import PhysicsCell, randomized_cell
from dualarm_sim.task.kinematics import Arm, forward
from dualarm_sim.task.moves import grasp_pose, heights

TRUTH = HandEye(np.array([0.004, -0.003, math.radians(2.0), math.radians(3.0), math.radians(3.0)]))


def _held(cell, n: int, seed: int) -> np.ndarray:
    """Joint angles of the left arm holding its gripper at the clearance height over n points of its reach."""
    rng = np.random.default_rng(seed)
    base = np.array([cell.bases[0].x, cell.bases[0].y])
    r, a = rng.uniform(0.12, 0.26, n), rng.uniform(-1.0, 1.0, n)
    points = base + np.column_stack([r * np.cos(a), r * np.sin(a)])
    return np.array([grasp_pose(cell, 0, xy, heights(cell)[2]) for xy in points])


def _seen(arm: Arm, fiducial: np.ndarray, q: np.ndarray, errors: HandEye = TRUTH) -> np.ndarray:
    shifted = type(arm)(**{**arm.__dict__, "base_xy": arm.base_xy + errors.shift})
    return sighted(shifted, fiducial, q + errors.joints)


def test_a_level_gripper_is_sighted_where_it_is_and_a_pitched_one_off_by_its_card_lever(cell):
    arm, fiducial = Arm.from_config(cell, 0), np.asarray(cell.markers.fiducial_to_grasp)
    q = _held(cell, 1, 0)[0]
    assert np.allclose(sighted(arm, fiducial, q), forward(arm, q)["grasp"], atol=1e-12)
    tilted = q + np.radians([0.0, 3.0, 3.0, 0.0, 0.0])  # 6 deg nose up: the card 47 mm over the fingers
    off = sighted(arm, fiducial, tilted) - forward(arm, tilted)["grasp"]
    assert 4e-3 < np.linalg.norm(off) < 6e-3


def test_the_fit_recovers_an_arms_base_shift_and_servo_zeros_from_its_gripper_sightings(cell):
    arm, fiducial = Arm.from_config(cell, 0), np.asarray(cell.markers.fiducial_to_grasp)
    held = _held(cell, 6, 1)
    model = fit(arm, fiducial, held, _seen(arm, fiducial, held))
    # Aimed through the fit, the gripper reaches new points at the grasp height (not the height it was
    # sighted at) within a millimetre or so, level; uncorrected, it misses by more than a centimetre.
    shifted = type(arm)(**{**arm.__dict__, "base_xy": arm.base_xy + TRUTH.shift})
    for xy in ([-0.08, 0.05], [-0.02, -0.06], [0.02, 0.1]):
        goal = np.array([*xy, cell.task.grasp_height])
        bare = forward(shifted, grasp_pose(cell, 0, np.array(xy), goal[2]) + TRUTH.joints)["grasp"]
        truly = grasp_pose(cell, 0, model.target(np.array(xy)), goal[2]) - model.joints + TRUTH.joints
        reached = forward(shifted, truly)["grasp"]
        assert np.linalg.norm(bare - goal) > 0.01
        assert np.linalg.norm(reached - goal) < 1.5e-3, (xy, reached - goal)
        assert abs(truly[1] + truly[2] + truly[3]) < math.radians(1.0)
    # Even one sighting with a 2 mm camera error on it gives a sensible fit: the prior holds the rest.
    one = fit(arm, fiducial, held[:1], _seen(arm, fiducial, held[:1]) + 0.002)
    assert np.all(np.abs(one.params) < 3 * np.array([0.006, 0.006, *np.radians([2.5, 3.0, 3.0])]))
    assert fit(arm, fiducial, held[:0], np.zeros((0, 3))).params.tolist() == [0.0] * 5


@pytest.mark.physics
def test_a_cell_with_its_base_servo_three_degrees_off_calibrates_itself(cell):
    variation = load_preset("none").with_fixed("servo.calibration_offset_deg", 0.0).draw(np.random.default_rng(0))
    values = dict(variation.values)
    values["servo.calibration_offset_deg"] = (3.0,) + (0.0,) * 9  # the left base servo
    off = randomized_cell(cell, type(variation)("test", values), PhysicsCell(cell).scene)
    pick, place = np.array([-0.04, 0.04]), np.array([0.02, -0.01])
    before = check_move(off, 0, pick, place, 0.0).result
    off.senses = senses_for("rendered", off, cell, None, 0)  # the gripper's fiducial in rendered frames
    off.calibrate_hand_eye(6, np.random.default_rng(0))
    after = check_move(off, 0, pick, place, 0.0).result
    assert before.placement_error > 8e-3  # about 3 deg at 0.2 m
    assert after.lifted and after.placement_error < 3e-3, (before.placement_error, after.placement_error)
