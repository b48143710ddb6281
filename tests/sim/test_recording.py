"""Rerun recordings: read back with the Rerun SDK, they hold the cell, the episode and what the camera saw."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_process import dualarm
from PIL import Image
from rrd_file import Rrd
from scipy.spatial.transform import Rotation

from dualarm_sim.cli import main
from dualarm_sim.envs.tasks import evaluation_tasks
from dualarm_sim.experiments.cell_drawing import body_paths
from dualarm_sim.experiments.evaluation import EvalSettings, evaluate
from dualarm_sim.experiments.plots import LEFT_COLOUR, MUTUAL_COLOUR, RIGHT_COLOUR
from dualarm_sim.experiments.recording import Recording
from dualarm_sim.task.planner import PlannerPolicy
from dualarm_sim.task.workspace import workspace_for

RERUN = Path(sys.executable).parent / "rerun"
FPS, CAMERA_FPS = 30.0, 5.0  # the camera below its default rate: the test renders a third as many images
TASK_SEED = 1  # architecture b, seed 1: a two-move task, the block ends clear of the parked arms
# The camera-guided recording's: on `wide` seed 1 the first look finds no block (the run stops there, as a
# real cell's does); seed 2's task runs nine decisions.
CLOSED_LOOP_SEED = 2
PHYSICS = EvalSettings("physics")


def _record_physics(path: Path, cell, rate=(FPS, CAMERA_FPS)):
    envs = []

    def factory(env):
        envs.append(env)
        return PlannerPolicy(env)

    tasks, final_arms = evaluation_tasks(workspace_for(cell), "b", TASK_SEED, 1)
    if rate is None:  # the same episode, nothing recorded
        return evaluate(factory, "b", tasks, final_arms, cell, PHYSICS, seed=TASK_SEED), envs[0], None
    recording = Recording(path, cell, physics=True, fps=rate[0], camera_fps=rate[1])
    result = evaluate(
        recording.watch(factory), "b", tasks, final_arms, cell, PHYSICS, seed=TASK_SEED, on_step=recording.log_step
    )
    return result, envs[0], recording.close()


@pytest.fixture(scope="module")
def physics_run(cell, tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    result, env, summary = _record_physics(path, cell)
    return result, env, summary, Rrd(path)


def _block_pose(env) -> tuple[np.ndarray, np.ndarray]:
    q = env.unwrapped.cell.data.qpos[env.unwrapped.cell.scene.block_qpos :][:7]
    return q[:3].copy(), q[[4, 5, 6, 3]].copy()  # position, quaternion x y z w


def _same_rotation(a, b, atol=1e-5) -> bool:
    return (Rotation.from_quat(a).inv() * Rotation.from_quat(b)).magnitude() < atol


# -- the physics recording ------------------------------------------------------------------------


@pytest.mark.physics
@pytest.mark.render
def test_physics_recording_holds_the_cell_geoms_bases_and_the_three_spaces(cell, physics_run):
    _, _, _, rrd = physics_run
    for entity, component in [
        ("/world/table", "Boxes3D:half_sizes"),
        ("/world/block/brick", "Mesh3D:vertex_positions"),
        ("/world/block/marker", "Cylinders3D:radii"),
        ("/world/block/toothpick", "Cylinders3D:radii"),
        ("/world/left/base_link/base_housing", "Cylinders3D:radii"),
        ("/world/right/base_link/turntable/humerus/forearm/forearm_tube", "Cylinders3D:radii"),
        ("/world/left/base_link/turntable/humerus/forearm/hand/gripper/finger1/finger1_pad", "Boxes3D:half_sizes"),
        ("/world/bases/left", "Arrows3D:vectors"),
        ("/world/bases/right", "Arrows3D:vectors"),
        ("/world/camera", "Pinhole:image_from_camera"),
    ]:
        assert component in rrd.static[entity], (entity, sorted(rrd.static[entity]))
    assert "/world/left/base_link/turntable/humerus/humerus_hull" not in rrd.static  # collision hulls stay out
    ws = workspace_for(cell)
    left, right = ws.reach
    for name, count, colour in (
        ("left_only", (left & ~right).sum(), LEFT_COLOUR),
        ("right_only", (right & ~left).sum(), RIGHT_COLOUR),
        ("mutual", len(ws.mutual), MUTUAL_COLOUR),
    ):
        points = rrd.static[f"/world/workspace/{name}"]
        assert len(points["Points3D:positions"]) == count
        rgba = points["Points3D:colors"][0]
        assert [(rgba >> s) & 0xFF for s in (24, 16, 8)] == [int(colour[i : i + 2], 16) for i in (1, 3, 5)]


@pytest.mark.physics
@pytest.mark.render
def test_frames_images_and_steps_follow_their_timelines(physics_run):
    result, env, summary, rrd = physics_run
    times, _ = rrd.series("/world/block", "Transform3D:translation", "sim_time")
    assert len(times) == summary.frames > 0
    assert np.all(np.diff(times) > 0)
    # One frame per 1/fps of simulated time (a physics step late at most), plus the episode's final state.
    assert abs(len(times) - summary.sim_time_s * FPS) <= 2
    assert np.median(np.diff(times)) == pytest.approx(1 / FPS, abs=2 * env.unwrapped.cell.model.opt.timestep)
    for body in ("/world/left/base_link/turntable/humerus/forearm", "/world/right/base_link/turntable"):
        assert len(rrd.series(body, "Transform3D:quaternion", "sim_time")[0]) == summary.frames
    assert len(rrd.series("/plots/gripper_mm/left", "Scalars:scalars", "sim_time")[0]) == summary.frames
    images, _ = rrd.series("/world/camera/image", "EncodedImage:blob", "sim_time")
    assert len(images) == summary.images
    assert abs(len(images) - summary.sim_time_s * CAMERA_FPS) <= 2
    steps = sum(e.steps for e in result.episodes)
    assert len(rrd.series("/log/decisions", "TextLog:text", "step")[0]) == steps == summary.steps
    assert len(rrd.series("/plots/step/orientation_error_deg", "Scalars:scalars", "step")[0]) == steps
    _, outcomes = rrd.series("/log/outcomes", "TextLog:text", "step")
    assert len(outcomes) == 1 and outcomes[0][0].startswith(f"episode 1: {result.episodes[0].outcome} ")
    assert rrd.timelines("/world/block") == {"sim_time"}  # frames only on sim_time, no wall-clock stamps


@pytest.mark.physics
@pytest.mark.render
def test_the_last_frame_holds_the_simulated_block_pose(physics_run):
    _, env, _, rrd = physics_run
    position, quaternion = _block_pose(env)
    _, translations = rrd.series("/world/block", "Transform3D:translation", "sim_time")
    _, rotations = rrd.series("/world/block", "Transform3D:quaternion", "sim_time")
    np.testing.assert_allclose(translations[-1][0], position, atol=1e-6)
    assert _same_rotation(rotations[-1][0], quaternion)
    first = np.array(translations[0][0])
    assert np.linalg.norm(first[:2] - position[:2]) > 0.01  # it was carried: not one pose logged throughout


@pytest.mark.physics
@pytest.mark.render
def test_logged_geoms_sit_where_mujoco_puts_them_at_the_last_frame(physics_run):
    _, env, _, rrd = physics_run
    model, data = env.unwrapped.cell.model, env.unwrapped.cell.data
    paths = body_paths(model)

    def world_pose(path: str) -> tuple[np.ndarray, Rotation]:
        position, rotation = np.zeros(3), Rotation.identity()
        parts = path.strip("/").split("/")
        for k in range(2, len(parts) + 1):  # /world itself carries no transform
            entity = "/" + "/".join(parts[:k])
            static = rrd.static.get(entity, {})
            if "Transform3D:translation" in static:
                t, q = static["Transform3D:translation"][0], static["Transform3D:quaternion"][0]
            elif entity in rrd.temporal_entities:
                t = rrd.series(entity, "Transform3D:translation", "sim_time")[1][-1][0]
                q = rrd.series(entity, "Transform3D:quaternion", "sim_time")[1][-1][0]
            else:
                continue
            position, rotation = position + rotation.apply(t), rotation * Rotation.from_quat(q)
        return position, rotation

    checked = 0
    for g in range(model.ngeom):
        name = model.geom(g).name.split("/")[-1]
        entity = f"/{paths[model.geom_bodyid[g]]}/{name}"
        shape = rrd.static.get(entity, {})
        key = next((k for k in ("Boxes3D:centers", "Cylinders3D:centers") if k in shape), None)
        if key is None or name == "table":
            continue
        position, rotation = world_pose(f"/{paths[model.geom_bodyid[g]]}")
        np.testing.assert_allclose(
            position + rotation.apply(shape[key][0]), data.geom_xpos[g], atol=2e-5, err_msg=entity
        )
        checked += 1
    assert checked >= 40  # every box and cylinder of both arms and the block


@pytest.mark.physics
@pytest.mark.render
def test_camera_image_shows_the_block_colour_at_its_projected_pixel(cell, physics_run):
    _, env, _, rrd = physics_run
    _, blobs = rrd.series("/world/camera/image", "EncodedImage:blob", "sim_time")
    image = np.asarray(Image.open(io.BytesIO(bytes(blobs[-1][0]))).convert("RGB")).astype(float)
    model, c = env.unwrapped.cell.model, env.unwrapped.cell.scene
    height, width = cell.camera.height, cell.camera.width
    assert image.shape == (height, width, 3) and image.std() > 10  # not blank

    # The top camera looks straight down, image right = world +x, image up = +y, square pixels.
    camera, fovy = model.cam_pos[c.camera], math.radians(model.cam_fovy[c.camera])
    focal = (height / 2) / math.tan(fovy / 2)

    def colour_at(point) -> np.ndarray:
        depth = camera[2] - point[2]
        u = width / 2 + focal * (point[0] - camera[0]) / depth
        v = height / 2 - focal * (point[1] - camera[1]) / depth
        i, j = int(v), int(u)
        return np.median(image[i - 1 : i + 2, j - 1 : j + 2].reshape(-1, 3), axis=0)

    def red(rgb) -> bool:
        return rgb[0] > 100 and rgb[0] > 2 * rgb[1] and rgb[0] > 2 * rgb[2]

    brick = 255 * model.geom_rgba[c.block_geom][:3]
    assert red(brick)  # the DUPLO brick is red, the table is not
    position, quaternion = _block_pose(env)
    # On the top face between the two studs away from the marker, clear of the toothpick at the centre.
    top = position + Rotation.from_quat(quaternion).apply([-0.005, 0.0, cell.block.size[2]])
    assert red(colour_at(top)), colour_at(top)
    for away in ([0.06, 0.0, 0.0], [0.0, -0.06, 0.0]):
        table = position + away
        assert not red(colour_at(table)), (away, colour_at(table))


@pytest.mark.physics
def test_recording_leaves_the_simulation_unchanged(cell, physics_run, tmp_path):
    result, env, _, _ = physics_run
    bare, bare_env, _ = _record_physics(tmp_path / "unused.rrd", cell, rate=None)
    assert not (tmp_path / "unused.rrd").exists()
    assert bare.episodes == result.episodes
    np.testing.assert_array_equal(bare_env.unwrapped.cell.data.qpos, env.unwrapped.cell.data.qpos)


@pytest.mark.physics
@pytest.mark.render
def test_a_randomized_env_is_recorded_through_its_recomposed_cells(cell, tmp_path):
    from dualarm_sim.envs.physics import HandoverPhysicsBEnv

    env = HandoverPhysicsBEnv(config=cell, randomize="nominal")  # a new PhysicsCell every reset
    # Every look finds what it looks at: a refused one (the preset's drop rate) would stop an episode early.
    model = env.sensing_model
    env.sensing_model = dataclasses.replace(
        model, block=dataclasses.replace(model.block, refused=0.0), goal=dataclasses.replace(model.goal, refused=0.0)
    )
    recording = Recording(tmp_path / "r.rrd", cell, physics=True, camera_fps=1.0)
    policy = recording.watch(PlannerPolicy)(env)
    first_cell = env.cell
    for episode in range(2):
        obs, info = env.reset(seed=episode)
        recording.log_step(env, None, 0.0, info)
        done = False
        while not done:
            action = policy(obs, info)
            obs, reward, terminated, truncated, info = env.step(action)
            recording.log_step(env, action, reward, info)
            done = terminated or truncated
    summary = recording.close()
    assert env.cell is not first_cell
    rrd = Rrd(summary.path)
    times, translations = rrd.series("/world/block", "Transform3D:translation", "sim_time")
    assert np.all(np.diff(times) > 0) and len(times) == summary.frames
    # Each episode's cell is made and settled inside reset, before the recording can hook it.
    assert abs(len(times) - (summary.sim_time_s - 2 * cell.physics.settle_time) * FPS) <= 3 * 2
    np.testing.assert_allclose(translations[-1][0], _block_pose(env)[0], atol=1e-6)
    assert len(rrd.series("/world/camera/image", "EncodedImage:blob", "sim_time")[0]) == summary.images >= 2


@pytest.mark.physics
@pytest.mark.render
@pytest.mark.skipif(not RERUN.exists(), reason="the rerun CLI is not installed beside this python")
def test_rerun_verifies_the_physics_recording(physics_run):
    path = physics_run[2].path
    proc = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "verified without error" in proc.stdout + proc.stderr


# -- the kinematic env -------------------------------------------------------------------------------


def test_kinematic_recording_logs_the_block_pose_per_step(cell, tmp_path):
    envs = []

    def factory(env):
        envs.append(env)
        return PlannerPolicy(env)

    tasks, final_arms = evaluation_tasks(workspace_for(cell), "b", 7, 3)
    recording = Recording(tmp_path / "k.rrd", cell, physics=False)
    result = evaluate(recording.watch(factory), "b", tasks, final_arms, cell, seed=7, on_step=recording.log_step)
    summary = recording.close()
    rrd = Rrd(summary.path)

    steps = sum(e.steps for e in result.episodes)
    assert summary.frames == summary.images == 0 and summary.steps == steps
    assert all(rrd.timelines(e) == {"step"} for e in rrd.temporal_entities)  # no physics frames
    times, translations = rrd.series("/world/block", "Transform3D:translation", "step")
    assert list(times) == list(range(len(tasks) + steps))  # every reset and every decision
    _, rotations = rrd.series("/world/block", "Transform3D:quaternion", "step")
    state = envs[0].state
    np.testing.assert_allclose(translations[-1][0], [*envs[0].workspace.points[state.pos], 0.0], atol=1e-6)
    assert _same_rotation(rotations[-1][0], Rotation.from_euler("z", state.theta).as_quat())
    assert "Mesh3D:vertex_positions" in rrd.static["/world/block/brick"]
    assert len(rrd.series("/world/left/base_link/turntable/humerus", "Transform3D:quaternion", "step")[0]) == 1
    assert len(rrd.series("/log/outcomes", "TextLog:text", "step")[0]) == len(tasks)


# -- the CLI ------------------------------------------------------------------------------------------


def test_record_cli_writes_a_recording_rerun_verifies(tmp_path):
    proc = dualarm(
        "record",
        "--policy",
        "planner",
        "--env",
        "kinematic",
        "--episodes",
        "3",
        "--seed",
        "2",
        "--out",
        "k.rrd",
        "--json",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["episodes"] == 3 and out["env"] == "kinematic" and out["success_rate"] == 1.0
    assert out["out"] == "k.rrd" and out["size_mb"] == pytest.approx(
        (tmp_path / "k.rrd").stat().st_size / 1e6, abs=1e-3
    )
    if RERUN.exists():
        verify = subprocess.run([str(RERUN), "rrd", "verify", "k.rrd"], capture_output=True, text=True, cwd=tmp_path)
        assert verify.returncode == 0, verify.stderr


def test_eval_records_only_when_asked(tmp_path, capsys):
    assert (
        main(
            [
                "eval",
                "--policy",
                "planner",
                "--episodes",
                "4",
                "--seed",
                "1",
                "--out",
                str(tmp_path / "plain"),
                "--json",
            ]
        )
        == 0
    )
    assert "recording" not in json.loads(capsys.readouterr().out) and not list(tmp_path.rglob("*.rrd"))
    path = tmp_path / "eval.rrd"
    assert (
        main(
            [
                "eval",
                "--policy",
                "planner",
                "--episodes",
                "4",
                "--seed",
                "1",
                "--out",
                str(tmp_path / "rec"),
                "--record",
                str(path),
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["recording"]["episodes"] == 4 and str(path) in out["files"]
    rrd = Rrd(path)
    assert len(rrd.series("/log/outcomes", "TextLog:text", "step")[0]) == 4  # the policy's runs, not the optimum's


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--out", "run.mp4"], "argument --out: must be a .rrd file"),
        (["--camera-fps", "-1"], "argument --camera-fps: must lie in [0, 100] Hz"),
        (["--fps", "0"], "argument --fps: must lie in (0, 1000] Hz"),
        (["--episodes", "0"], "argument --episodes: must be a whole number in [1,"),
        (["--closed-loop"], "--closed-loop changes how the physics cell moves or senses: add --env physics"),
        (["--perturb", "0.2"], "--perturb moves the block or the goal by hand in the physics cell: add --env physics"),
    ],
)
def test_record_mistakes_are_one_line_errors(tmp_path, capsys, argv, message):
    base = ["record", "--policy", "planner", "--env", "kinematic", "--out", str(tmp_path / "run.rrd")]
    assert main([*base, *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


# -- what the controller saw and believed --------------------------------------------------------------


def _jpeg(blob) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(bytes(blob))).convert("RGB"))


@pytest.fixture(scope="module")
def rendered_run(cell, tmp_path_factory):
    """One episode whose controller looks at rendered frames (the looks drawn), read back."""
    path = tmp_path_factory.mktemp("looks") / "looks.rrd"
    tasks, final_arms = evaluation_tasks(workspace_for(cell), "b", TASK_SEED, 1)
    recording = Recording(path, cell, physics=True, fps=FPS, camera_fps=1.0, looks=True)
    settings = EvalSettings("physics", sensing="rendered")
    evaluate(
        recording.watch(PlannerPolicy),
        "b",
        tasks,
        final_arms,
        cell,
        settings,
        seed=TASK_SEED,
        on_step=recording.log_step,
    )
    return recording.close(), Rrd(path)


def _at(times: np.ndarray, values: list, t: float):
    """The value logged at exactly time t (the look's frame and what was found in it share their time)."""
    hits = np.flatnonzero(np.abs(times - t) < 1e-9)
    assert len(hits) == 1, (t, times)
    return values[hits[0]]


@pytest.mark.physics
@pytest.mark.render
def test_the_looks_overlays_sit_on_the_pixels_the_detectors_find_in_the_frame_read_back(cell, rendered_run):
    from dualarm_sim.perception.block import BlockDetector
    from dualarm_sim.perception.camera_model import CameraModel
    from dualarm_sim.perception.markers import GOAL_ID, MarkerDetector

    summary, rrd = rendered_run
    image_t, blobs = rrd.series("/seen/image", "EncodedImage:blob", "sim_time")
    assert len(image_t) == summary.looks >= 3  # the start's block, the goal card, the block after each move
    model = CameraModel.from_config(cell)
    card_t, corners = rrd.series("/seen/found/goal/corners", "Points2D:positions", "sim_time")
    assert len(card_t) >= 1
    for t, logged in zip(card_t, corners, strict=True):
        found = MarkerDetector(model).find(_jpeg(_at(image_t, blobs, t)[0]), GOAL_ID)
        # The same four corners in the same order; a flat card's to a fraction of a pixel through the JPEG (a
        # drawing in OpenCV's pixel convention, half a pixel off, fails).
        assert np.abs(np.array(logged) - found.corners_px).max() < 0.25
    outline_t, strips = rrd.series("/seen/found/block/outline", "LineStrips2D:strips", "sim_time")
    assert len(outline_t) >= 2  # at the start and after the move
    for t, logged in zip(outline_t, strips, strict=True):
        found = BlockDetector(model, cell).detect(_jpeg(_at(image_t, blobs, t)[0]))
        drawn = np.array(logged[0])
        np.testing.assert_allclose(drawn[0], drawn[-1])  # a closed outline
        # Each drawn vertex within a pixel of the silhouette the detector fits to the frame.
        assert np.linalg.norm(drawn[:-1, None] - found.outline_px[None], axis=2).min(axis=1).max() < 1.0
    _, texts = rrd.series("/log/looks", "TextLog:text", "sim_time")
    assert len(texts) == summary.looks and texts[0][0].startswith(("block at", "goal at"))


@pytest.mark.physics
def test_record_closed_loop_holds_the_believed_block_beside_the_true_one(tmp_path):
    proc = dualarm(
        "record",
        "--policy",
        "planner",
        "--closed-loop",
        "--randomize",
        "wide",  # its fitted sensing model errs, as a camera does (the nominal cell's senses perfectly)
        "--episodes",
        "1",
        "--seed",
        str(CLOSED_LOOP_SEED),
        "--camera-fps",
        "0",
        "--out",
        "cl.rrd",
        "--json",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["closed_loop"] is True and out["sensing"] == "model"
    rrd = Rrd(tmp_path / "cl.rrd")
    belief_t, centres = rrd.series("/world/belief/block", "Boxes3D:centers", "sim_time")
    assert len(belief_t) == out["steps"] + 1  # at the start and after every decision
    truth_t, translations = rrd.series("/world/block", "Transform3D:translation", "sim_time")
    for t, centre in zip(belief_t, centres, strict=True):
        true_xy = np.array(translations[np.searchsorted(truth_t, t + 1e-9) - 1][0][:2])
        assert np.linalg.norm(np.array(centre[0][:2]) - true_xy) < 0.01  # the belief is the seen block
    off_t, off = rrd.series("/plots/belief/position_mm", "Scalars:scalars", "sim_time")
    assert list(off_t) == list(belief_t) and all(0 <= v[0] < 10 for v in off)
    assert max(v[0] for v in off) > 0.01  # what the camera saw, not the truth copied: the sensing errs
