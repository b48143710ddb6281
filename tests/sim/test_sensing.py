"""The simulator senses as the cell does: rendered frames through the perception library, or a model fitted to it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dualarm_sim.envs.physics import HandoverPhysicsBEnv
from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.eye import Eye
from dualarm_sim.physics.randomization import load_preset
from dualarm_sim.physics.sensing import ModelSenses, RenderedSenses, calibration_key, senses_for
from dualarm_sim.physics.simulation import PhysicsCell, randomized_cell
from dualarm_sim.sensing.sensing_model import (
    ErrorModel,
    SensingModel,
    fit,
    load_sensing_model,
    sample,
    save_sensing_model,
)
from dualarm_sim.task import moves
from hardware.deploy.log import DeployLog
from hardware.real_cell import Observer

pytestmark = pytest.mark.physics


class _Frames:
    """A camera that gives the frames it was handed, in turn."""

    def __init__(self, model, frames):
        self.model, self.frames, self.reads = model, frames, 0

    def read(self):
        self.reads += 1
        return self.frames[(self.reads - 1) % len(self.frames)]


@pytest.mark.render
def test_the_simulator_and_deploy_measure_the_block_with_the_same_perception(cell, tmp_path):
    """One code path: the rendered sensing's eye and deploy's observer give the same pose from the same frames."""
    physics = PhysicsCell(cell)
    senses = senses_for("rendered", physics, cell, None, 0)
    physics.reset((0.06, -0.05), 0.8)
    frames = [senses.camera.read() for _ in range(3)]
    log = DeployLog(tmp_path / "log.jsonl")
    deployed = Observer(Eye(_Frames(senses.eye.model, frames), cell, senses.eye.model), log, average=3)("start")
    log.close()
    senses.camera = senses.eye.camera = _Frames(senses.eye.model, frames)
    simulated = senses.eye.block(3)[0]
    assert isinstance(senses, RenderedSenses) and isinstance(senses.eye, Eye)
    assert np.array_equal(simulated.xy, deployed.xy) and simulated.yaw == deployed.yaw
    truth = physics.block_pose()
    assert np.linalg.norm(simulated.xy - truth.xy) < 1e-3


@pytest.mark.render
def test_a_gripper_two_mm_off_where_the_model_says_is_seen_two_mm_off(cell):
    """The true left base sits 2 mm further along x than cell.toml says: the same joint angles put the gripper
    2 mm off the model's point, and the camera (calibrated, through the fiducial) sees it there."""
    preset = load_preset("none").with_fixed("geometry.base_offset_mm", 0.0)
    variation = preset.draw(np.random.default_rng(0))
    values = dict(variation.values)
    values["geometry.base_offset_mm"] = (2.0, 0.0, 0.0, 0.0)
    off = randomized_cell(cell, type(variation)("test", values))
    senses = senses_for("rendered", off, cell, None, 0)
    for xy, height in (((0.0, 0.12), 0.06), ((-0.08, 0.05), 0.09)):
        q = moves.grasp_pose(cell, 0, np.array(xy), height)
        off.set_arm(0, q)
        sighting = senses.gripper(0)
        assert sighting is not None
        seen = sighting[0]
        assert np.linalg.norm(off.grasp_point(0) - [xy[0] + 0.002, xy[1], height]) < 0.3e-3  # the truth is 2 mm off
        assert np.linalg.norm(seen - [xy[0] + 0.002, xy[1], height]) < 1e-3, seen  # and seen there
        assert np.linalg.norm(seen - [*xy, height]) > 1.2e-3  # not where the model says


def test_the_pick_is_made_where_the_block_was_seen_not_where_it_lies(cell):
    """Ground truth never steers: a camera that sees the block 4 mm further along x sends the gripper there."""
    seen_off = SensingModel(block=ErrorModel(mean=(4.0, 0.0, 0.0)))
    env = HandoverPhysicsBEnv(config=cell)
    env.sensing_model = seen_off
    obs, info = env.reset(seed=3)
    truth = env.cell.block_pose()
    xy, _, _ = env.measured()
    assert np.allclose(xy - truth.xy, [0.004, 0.0], atol=1e-9)
    action = int(np.flatnonzero(env.action_masks())[0])
    env.step(action)
    assert np.allclose(env._last.pick_xy, xy)  # the move went where the controller saw the block


def test_a_model_senses_nothing_outside_the_true_cameras_image(cell):
    physics = PhysicsCell(cell)
    senses = ModelSenses(physics, SensingModel(), np.random.default_rng(0))
    physics.reset((0.0, 0.1), 0.0)
    assert senses.block() is not None
    physics.place_block((0.0, 0.45), 0.0)  # on the table, beyond the image's edge
    with pytest.raises(VisionError, match="outside the camera's image"):  # as the real cell's senses: a fault
        senses.block()
    assert senses.errors["block"][1] is None and senses.in_view["block"] == [True, False]


def _moved_camera(cell, dx):
    return dataclasses.replace(
        cell,
        camera=dataclasses.replace(cell.camera, position=(cell.camera.position[0] + dx, *cell.camera.position[1:])),
    )


def _servo_off(cell, degrees):
    servo = cell.physics.servo
    offsets = dataclasses.replace(servo.calibration_offset, left=(math.radians(degrees), 0.0, 0.0, 0.0, 0.0))
    return dataclasses.replace(
        cell, physics=dataclasses.replace(cell.physics, servo=dataclasses.replace(servo, calibration_offset=offsets))
    )


def test_a_cached_camera_calibration_is_only_ever_the_same_true_cells(cell):
    """A true cell whose camera hangs 2 cm off is calibrated for itself, not handed the nominal cell's
    calibration from the cache; the same cell (another object of the same content) is calibrated once."""

    def calibration(truth):
        senses = senses_for("rendered", PhysicsCell(cell, truth=truth), cell, None, 0)
        senses.close()
        return senses.eye.model

    nominal = calibration(cell)
    moved = calibration(_moved_camera(cell, 0.02))
    assert moved is not nominal and abs(moved.position[0] - nominal.position[0] - 0.02) < 0.005  # found it moved
    assert calibration(dataclasses.replace(cell)) is nominal


def test_the_calibration_key_names_the_whole_true_cell(cell):
    """[camera] and the servo offsets, which the cell hash leaves out, each make another cell to calibrate."""
    nominal = PhysicsCell(cell)
    key = calibration_key(nominal, cell, None, 0)
    for truth in (_moved_camera(cell, 0.001), _servo_off(cell, 0.5)):
        assert truth.hash == cell.hash  # the kinematic hash cannot tell them apart
        assert calibration_key(PhysicsCell(cell, scene=nominal.scene, truth=truth), cell, None, 0) != key
    assert (
        calibration_key(PhysicsCell(cell, scene=nominal.scene, truth=dataclasses.replace(cell)), cell, None, 0) == key
    )


def test_the_calibration_key_names_the_variation_not_the_move_index(cell):
    """`fit-noise` draws move k's cell from (seed, k): two seeds' cells of move k are two cells."""
    wide = load_preset("wide")
    keys = set()
    for seed in (1, 2):
        v = wide.draw(np.random.default_rng([seed, 0]))
        keys.add(calibration_key(randomized_cell(cell, v), cell, v, 0))
    assert len(keys) == 2


def test_the_fit_recovers_a_models_bias_spread_and_refusals():
    truth = ErrorModel(refused=0.1, mean=(0.5, -0.3, 0.2), between_std=(0.4, 0.2, 0.1), within_std=(0.3, 0.6, 0.5))
    rng = np.random.default_rng(0)
    in_view = [[True] * 30 for _ in range(300)]
    fitted = fit(sample(truth, "block", in_view, rng), "block", in_view)
    assert fitted.refused == pytest.approx(0.1, abs=0.01)
    assert np.allclose(fitted.mean, truth.mean, atol=0.06)
    assert np.allclose(fitted.within_std, truth.within_std, rtol=0.05)
    assert np.allclose(fitted.between_std, truth.between_std, rtol=0.15)


def test_a_sensing_model_file_reads_back_and_a_broken_one_is_a_clear_error(tmp_path):
    from dualarm_sim.errors import ConfigError

    model = SensingModel(
        preset="wide",
        fitted_by="dualarm fit-sensing --preset wide",
        gripper=ErrorModel(refused=0.05, mean=(0.1, 0.2, 0.3), within_std=(1.0, 1.0, 0.5), looks=9),
    )
    path = tmp_path / "wide.toml"
    save_sensing_model(model, path)
    again = load_sensing_model(path)
    assert again.gripper.looks == 9 and np.allclose(again.gripper.mean, model.gripper.mean, atol=1e-4)
    path.write_text(path.read_text().replace("refused = 0.0500", "refused = 1.5"))
    with pytest.raises(ConfigError, match=r"gripper.refused' must be <= 1"):
        load_sensing_model(path)


@pytest.mark.render
def test_the_shipped_model_reproduces_rendered_errors_on_held_out_cells(cell):
    """assets/sensing/wide.toml against rendered episodes of cells it was not fitted on (other seeds).

    The gripper's sightings steer the closed loop: their errors' distributions must match (KS, per axis).
    The block's and the goal's errors are a hundredth of a grid spacing; there the sizes must match (their
    looks cluster by cell, which a KS p-value over looks does not allow for)."""
    from dualarm_sim.sensing import sensing_fit

    model = SensingModel.for_preset(load_preset("wide"))
    assert model.fitted, "assets/sensing/wide.toml is missing: dualarm fit-sensing --preset wide"
    looks = sensing_fit.collect(cell, load_preset("wide"), 4, seed=7919)
    check = sensing_fit.held_out_check(model, looks, seed=1)
    gripper = check["gripper"]
    assert gripper["looks"] >= 40
    for axis in ("x_mm", "y_mm", "z_mm"):
        assert gripper[axis]["residuals"]["ks_statistic"] < 0.15, (axis, gripper[axis])  # the look-to-look noise
        spread = gripper[axis]["cell_mean_std"]  # the cells' biases: four cells tell their size, not their shape
        assert spread["rendered"] < 3 * spread["model"] and spread["model"] < 3 * spread["rendered"], (axis, spread)
    for sense in ("block", "goal"):
        rendered, modelled = (np.array(check[sense]["abs_error_mm"][k]) for k in ("rendered", "model"))
        assert np.all(modelled < 3 * rendered + 0.05) and np.all(rendered < 3 * modelled + 0.05), (sense, check[sense])
    for sense in ("block", "gripper", "goal"):
        rates = check[sense]["refused_rate"]
        assert abs(rates["rendered"] - rates["model"]) < 0.1, (sense, rates)


def test_the_unfitted_model_of_a_preset_says_so():
    model = SensingModel.for_preset(load_preset("nominal"))
    assert not model.fitted and model.block.within_std[0] > 0
    assert math.isclose(model.block.within_std[0], model.block.within_std[1])


@pytest.mark.slow
@pytest.mark.render
def test_a_policys_success_agrees_under_rendered_and_model_sensing(cell):
    """The same tasks and cells, camera-guided: what the fast model says a policy achieves is what rendered
    sensing gives (the closing note's 200-task figure comes from `dualarm compare`)."""
    from dualarm_sim.envs.tasks import evaluation_tasks
    from dualarm_sim.experiments.evaluation import EvalSettings, evaluate_parallel
    from dualarm_sim.task.workspace import workspace_for
    from training.policy import DQNPolicy

    policy = DQNPolicy("checkpoints/arch_b_randomized", cell)
    tasks, _ = evaluation_tasks(workspace_for(cell), "b", 0, 30)
    success = {
        mode: evaluate_parallel(
            policy.for_env,
            "b",
            tasks,
            None,
            cell,
            EvalSettings("physics", randomize=load_preset("wide"), closed_loop=True, sensing=mode, workers=2),
            policy.terms,
        ).summary()["success_rate"]
        for mode in ("rendered", "model")
    }
    assert abs(success["rendered"] - success["model"]) <= 0.15, success
    assert success["rendered"] >= 0.75, success


def test_the_fit_keeps_the_shape_of_errors_that_are_not_normal():
    """A tilted gripper's errors are skewed: the fitted model draws from their quantiles, not a normal."""
    from scipy.stats import ks_2samp

    rng = np.random.default_rng(1)
    cells = [[np.array([1e-3 * rng.exponential(1.0), 0.0, 0.0]) for _ in range(20)] for _ in range(200)]
    model = fit(cells, "gripper")
    drawn = sample(model, "gripper", [[True] * 20 for _ in range(200)], rng)
    x = lambda cs: [e[0] for c in cs for e in c]  # noqa: E731
    normal = ErrorModel(mean=model.mean, between_std=model.between_std, within_std=model.within_std)
    kept = ks_2samp(x(cells), x(drawn)).statistic
    lost = ks_2samp(x(cells), x(sample(normal, "gripper", [[True] * 20] * 200, rng))).statistic
    # What is left is the cells' own means' noise, which a bias and a look drawn apart cannot undo.
    assert kept < 0.08 and kept < 0.6 * lost, (kept, lost)


@pytest.mark.render
def test_rendered_sensing_runs_in_worker_processes_after_this_process_rendered(cell):
    """A forked child of a process holding an EGL context hangs at its first frame; rendering workers start
    from a clean server process instead (make demo renders, then evaluates in a pool)."""
    from dualarm_sim.envs.tasks import evaluation_tasks
    from dualarm_sim.experiments.evaluation import EvalSettings, evaluate_parallel
    from dualarm_sim.physics.rendering import CellCamera
    from dualarm_sim.task.planner import PlannerPolicy
    from dualarm_sim.task.workspace import workspace_for

    physics = PhysicsCell(cell)
    physics.reset((0.0, 0.1), 0.0)
    with CellCamera(physics) as camera:
        camera.read()
    tasks, _ = evaluation_tasks(workspace_for(cell), "b", 0, 2)
    run = evaluate_parallel(
        PlannerPolicy, "b", tasks, None, cell, EvalSettings("physics", sensing="rendered", workers=2)
    )
    assert [e.outcome for e in run.episodes] == ["cr", "cr"]
    assert all(e.sensing["block"]["errors"][0] is not None for e in run.episodes)  # seen in rendered frames
