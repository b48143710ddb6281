"""Hand-eye self-calibration: the arm model's fit and inverse, and a miscalibrated cell that corrects itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm_sim.physics.check import check_move
from dualarm_sim.physics.sensing import senses_for
from dualarm_sim.physics.simulation import PhysicsCell, randomized_cell
from dualarm_sim.randomization import load_preset
from dualarm_sim.self_calibration import ArmModel, fit

BASE = np.array([-0.21, 0.0])
TRUTH = ArmModel(BASE, np.array([0.004, -0.003, math.radians(2.0), 0.005, -0.02]))


def _reach_points(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r, a = rng.uniform(0.12, 0.30, n), rng.uniform(-1.2, 1.2, n)
    return BASE + np.column_stack([r * np.cos(a), r * np.sin(a)])


def test_aim_inverts_the_arm_model():
    w = _reach_points(200, 0)
    assert np.allclose(TRUTH.true(TRUTH.aim(w)), w, atol=1e-12)
    assert np.allclose(ArmModel(BASE).aim(w), w)  # no correction: aim where you want to be


def test_the_fit_recovers_an_arms_errors_from_its_gripper_sightings():
    w = _reach_points(12, 1)
    model = fit(BASE, w, TRUTH.true(w))
    test = _reach_points(50, 2)
    assert np.abs(TRUTH.true(model.aim(test)) - test).max() < 1e-3  # from 9 mm off to under 1 mm
    assert np.abs(TRUTH.true(test) - test).max() > 5e-3
    # Even one sighting (a 2 mm camera error on it) cuts the error by 40 %: the prior splits it sensibly.
    one = fit(BASE, w[:1], TRUTH.true(w[:1]) + 0.002)
    error = lambda m: np.linalg.norm(TRUTH.true(m.aim(test)) - test, axis=1).mean()  # noqa: E731
    assert error(one) < 0.6 * error(ArmModel(BASE))


@pytest.mark.physics
def test_a_cell_with_its_base_servo_three_degrees_off_calibrates_itself(cell):
    variation = load_preset("none").with_fixed("servo.calibration_offset_deg", 0.0).draw(np.random.default_rng(0))
    values = dict(variation.values)
    values["servo.calibration_offset_deg"] = (3.0,) + (0.0,) * 9  # the left base servo
    off = randomized_cell(cell, type(variation)("test", values), PhysicsCell(cell).cell)
    pick, place = np.array([-0.04, 0.04]), np.array([0.02, -0.01])
    before = check_move(off, 0, pick, place, 0.0).result
    off.senses = senses_for("rendered", off, cell, None, 0)  # the gripper's fiducial in rendered frames
    off.calibrate_hand_eye(6, np.random.default_rng(0))
    after = check_move(off, 0, pick, place, 0.0).result
    assert before.placement_error > 8e-3  # about 3 deg at 0.2 m
    assert after.lifted and after.placement_error < 3e-3, (before.placement_error, after.placement_error)
