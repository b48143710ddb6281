"""The RealSense driver through librealsense itself: a software D435 (librealsense's software device) streams
frames rendered by the virtual cell, and the driver reads them through its pipeline, `rs.align` and the
stream's intrinsics as it reads a real D435's; a recording of it replays to the same poses."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dualarm_sim.cli import main
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.eye import Eye
from dualarm_sim.physics.simulation import PhysicsCell
from dualarm_sim.task import moves
from hardware.camera import DEPTH_UNIT_M, RecordingEndedError, open_camera
from hardware.virtual_cell import VirtualCamera

rs = pytest.importorskip("pyrealsense2", reason="the camera extra (make installs it)")
from hardware.software_d435 import software_realsense  # noqa: E402  # needs pyrealsense2

pytestmark = [pytest.mark.physics, pytest.mark.render]

POSITION_MM, YAW_DEG = 0.5, 0.3  # the software path against the rendered camera, on the same frames


@pytest.fixture(scope="module")
def scene(cell):
    """A still cell: the block, the goal card, and both grippers held level over the table, cards up."""
    physics = PhysicsCell(cell)
    physics.reset((0.03, 0.05), 0.4)
    physics.place_goal(np.array([0.1, -0.12]), -0.7)
    for arm, xy in ((0, (-0.08, 0.04)), (1, (0.09, 0.06))):
        physics.set_arm(arm, moves.grasp_pose(cell, arm, np.array(xy), 0.07))
    rendered = VirtualCamera(physics)
    yield physics, rendered
    rendered.close()


def _software(cell, physics, rendered, record_to=None):
    return software_realsense(cell, rendered.read_with_depth, CameraModel.from_config(physics.truth), record_to)


def _poses(eye: Eye) -> list[tuple[np.ndarray, float]]:
    block = eye.block(2)[0]
    return [(block.xy, block.yaw), eye.goal(2), eye.gripper(0, 2), eye.gripper(1, 2)]


def _near(a: list, b: list) -> None:
    for (p, yaw), (q, yaw_q) in zip(a, b, strict=True):
        assert 1e3 * np.linalg.norm(np.asarray(p) - q) < POSITION_MM, (p, q)
        assert abs(math.degrees(yaw - yaw_q)) < YAW_DEG, (yaw, yaw_q)


def test_the_driver_reads_colour_depth_and_intrinsics_through_librealsense(cell, scene):
    physics, rendered = scene
    with _software(cell, physics, rendered) as camera:
        lens = CameraModel.from_config(physics.truth)
        assert camera.has_depth and camera.depth_scale == pytest.approx(DEPTH_UNIT_M)
        assert camera.model.focal == pytest.approx(lens.focal) and np.allclose(camera.model.centre, lens.centre)
        assert camera.model.aspect == pytest.approx(1.0) and camera.model.distortion == ()
        colour, depth = camera.read_with_depth()
    truth_colour, truth_depth = rendered.read_with_depth()
    assert np.array_equal(colour, truth_colour)
    assert depth.shape == truth_depth.shape and depth.dtype == np.float32
    # Aligned to colour: the depth of the pixels the left gripper's card covers, as rendered, to the unit.
    card = np.round(CameraModel.from_config(cell).project(physics.fiducial_pose(0)[0])).astype(int)
    window = (slice(card[1] - 3, card[1] + 4), slice(card[0] - 3, card[0] + 4))
    assert np.abs(depth[window] - truth_depth[window]).max() <= DEPTH_UNIT_M
    assert np.mean(np.abs(depth - truth_depth) <= DEPTH_UNIT_M) > 0.95  # all but the edges of things


def test_the_software_d435_gives_eye_the_rendered_cameras_poses(cell, scene):
    physics, rendered = scene
    with _software(cell, physics, rendered) as camera:
        through_librealsense = _poses(Eye(camera, cell))
    _near(through_librealsense, _poses(Eye(rendered, cell)))
    grasp = physics.grasp_point(0)
    assert np.linalg.norm(through_librealsense[2][0] - grasp) < 1e-3  # and the gripper where it truly is


def test_a_recording_replays_through_the_pipeline_to_the_same_poses(cell, scene, tmp_path, capsys):
    physics, rendered = scene
    path = tmp_path / "session.db3"
    with _software(cell, physics, rendered, record_to=path) as camera:
        live = _poses(Eye(camera, cell))
    with open_camera(f"bag:{path}", cell) as replay:
        assert replay.depth_scale == pytest.approx(DEPTH_UNIT_M)
        assert replay.model.focal == camera.model.focal and np.array_equal(replay.model.centre, camera.model.centre)
        replayed = _poses(Eye(replay, cell))
        with pytest.raises(RecordingEndedError, match="no more frames"):
            replay.read()
    for (p, yaw), (q, yaw_q) in zip(live, replayed, strict=True):
        assert np.array_equal(p, q) and yaw == yaw_q  # the same frames, bit for bit

    # Offline, after the session: every recorded frame through perception.
    assert main(["look", "--camera", f"bag:{path}", "--json"]) == 0
    looked = json.loads(capsys.readouterr().out)
    assert looked["frames"] == 8  # the live session's: 2 frames for each of its four looks
    # The block's and the goal's looks read colour alone (the software D435 streamed no depth with them).
    assert looked["seen"] == {"block": 8, "goal": 8, "left": 4, "right": 4}
    left = looked["looks"][4]["left"]
    assert np.linalg.norm(np.array([left["x_mm"], left["y_mm"], left["z_mm"]]) - 1e3 * live[2][0]) < 0.5


def test_a_recording_that_is_not_there_is_a_camera_error(cell, tmp_path, capsys):
    assert main(["look", "--camera", f"bag:{tmp_path / 'none.db3'}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such recording" in err
