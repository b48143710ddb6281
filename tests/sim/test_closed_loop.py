"""Camera-guided moves: the arm looks before it descends and corrects what it sees; a diverging move is retried."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm_sim.cell.interface import Guide
from dualarm_sim.envs.physics import HandoverPhysicsBEnv
from dualarm_sim.envs.tasks import evaluation_tasks
from dualarm_sim.errors import DualarmError
from dualarm_sim.experiments.evaluation import EvalSettings
from dualarm_sim.perception.eye import SIGHTING_FRAMES
from dualarm_sim.physics.check import check_move
from dualarm_sim.physics.randomization import load_preset
from dualarm_sim.physics.sensing import ModelSenses, senses_for
from dualarm_sim.physics.simulation import PhysicsCell, randomized_cell
from dualarm_sim.sensing.sensing_model import ErrorModel, SensingModel
from dualarm_sim.task.planner import PlannerPolicy
from dualarm_sim.task.workspace import workspace_for

pytestmark = pytest.mark.physics

PICK, PLACE = np.array([-0.04, 0.04]), np.array([0.02, -0.01])  # both in M'_L


def _miscalibrated(cell, pristine, left_offsets_deg):
    """The nominal cell with the left arm's servo zeros (base, shoulder, elbow, wrist, roll) off."""
    variation = load_preset("none").with_fixed("servo.calibration_offset_deg", 0.0).draw(np.random.default_rng(0))
    values = dict(variation.values)
    values["servo.calibration_offset_deg"] = tuple(float(v) for v in left_offsets_deg) + (0.0,) * 5
    return randomized_cell(cell, type(variation)("test", values), pristine)


@pytest.fixture(scope="module")
def pristine(cell):
    return PhysicsCell(cell).scene


def test_a_base_servo_three_degrees_off_places_within_three_mm_when_the_camera_guides(cell, pristine):
    """Guided through rendered frames: the gripper's fiducial, seen by the camera the controller calibrated."""
    off = _miscalibrated(cell, pristine, (3.0, 0, 0, 0, 0))
    open_loop = check_move(off, 0, PICK, PLACE, 0.0).result
    off.guide, off.senses = Guide(), senses_for("rendered", off, cell, None, 0)
    guided = check_move(off, 0, PICK, PLACE, 0.0).result
    assert open_loop.placement_error > 8e-3 and open_loop.looks == 0  # about 3 deg at 0.2 m
    assert guided.lifted and guided.placement_error < 3e-3 and guided.looks >= 1, guided


@pytest.mark.parametrize("offset", [-4.0, 4.0])
def test_shoulder_and_elbow_four_degrees_off_miss_open_loop_and_grasp_at_the_right_height_guided(
    cell, pristine, offset
):
    """A top camera alone cannot see the height; the depth camera's sighting puts the fingers back on it."""
    off = _miscalibrated(cell, pristine, (0, offset, offset, 0, 0))
    open_loop = check_move(off, 0, PICK, PLACE, 0.0).result
    frame_mm = 1.0  # per axis, on each of the frames a sighting averages
    noisy = ErrorModel(within_std=(frame_mm / math.sqrt(SIGHTING_FRAMES),) * 3)
    off.guide, off.senses = Guide(), ModelSenses(off, SensingModel(gripper=noisy), np.random.default_rng(0))
    guided = check_move(off, 0, PICK, PLACE, 0.0).result
    height = cell.task.grasp_height
    assert not open_loop.lifted and abs(open_loop.grasp_height - height) > 0.008
    assert guided.lifted and abs(guided.grasp_height - height) < 0.002, guided.grasp_height
    assert guided.placement_error < 5e-3


def test_a_move_that_diverges_is_run_again_at_half_the_timestep(cell):
    sim = PhysicsCell(cell)
    model = sim.copy_model()
    sim.reset(PICK, 0.0)
    # 300 times stiffer servos: unstable at 2 ms (explicit in kp), stable at 1 ms.
    model.actuator_gainprm[sim.scene.joint_actuators[0], 0] *= 300
    model.actuator_biasprm[sim.scene.joint_actuators[0], 1] *= 300
    model.actuator_forcerange[:] = [-1e9, 1e9]
    result = sim.pick_and_place(0, PICK, PLACE)
    assert result.timestep == pytest.approx(cell.physics.timestep / 2)
    assert model.opt.timestep == cell.physics.timestep  # the next move starts at the cell's own step
    assert result.lifted and result.placement_error < 3e-3


def test_with_base_shoulder_and_elbow_three_degrees_off_the_planner_fails_open_loop_and_succeeds_guided(cell):
    # Both arms. A wrist pitch's zero error is left out: the card over the gripper reads its tilt as a shift
    # no top view can tell from one (dualarm_sim/cell/interface.py, the closed loop).
    drawn = load_preset("none").with_fixed("servo.calibration_offset_deg", 0.0).draw(np.random.default_rng(0))
    off = type(drawn)("none", {**drawn.values, "servo.calibration_offset_deg": (3.0, 3.0, 3.0, 0.0, 0.0) * 2})
    tasks, _ = evaluation_tasks(workspace_for(cell), "b", 0, 3)
    outcomes = {}
    for closed_loop in (False, True):
        env = HandoverPhysicsBEnv(config=cell, randomize=off, closed_loop=closed_loop)
        planner, outcomes[closed_loop], corrections = PlannerPolicy(env), [], 0
        for task in tasks:
            obs, info = env.reset(seed=1, options={"task": task})
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(planner(obs, info))
                corrections += info["corrections"]
                done = terminated or truncated
            outcomes[closed_loop].append(info["outcome"])
        assert (corrections > 0) == closed_loop
    assert outcomes[True] == ["cr"] * len(tasks) and "cr" not in outcomes[False], outcomes
    with pytest.raises(DualarmError, match="add --env physics"):
        EvalSettings("kinematic", closed_loop=True)
