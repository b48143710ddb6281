"""Vision on frames rendered by the MuJoCo cell's top camera: the block's pose against the simulation's truth,
and frames it cannot be measured from are errors, never guesses."""

from __future__ import annotations

import copy
import json
import math
import sys

import mujoco
import numpy as np
import pytest

from dualarm_sim.perception.block import (
    AmbiguousBlockError,
    BlockDetector,
    BlockNotFoundError,
    Detection,
    VisionError,
    mean_detection,
)
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.eye import Eye
from dualarm_sim.physics.randomization import PARAMETERS, Variation, apply_to_model, load_preset
from dualarm_sim.physics.simulation import PhysicsCell
from dualarm_sim.task.kinematics import angle_error
from hardware.camera import CameraError, OpenCVCamera, RealSenseCamera
from hardware.deploy.log import DeployLog
from hardware.real_cell import Observer
from hardware.virtual_cell import VirtualCamera

pytestmark = [pytest.mark.physics, pytest.mark.render]

TARGET_POSITION_MM, TARGET_YAW_DEG = 2.0, 1.5  # medians the deploy loop needs
# Near the view's centre, at its edges and corners (the side faces in sight), every quarter of yaw.
POSES = [
    ((0.0, 0.0), 0.0),
    ((0.03, -0.02), math.radians(91.0)),
    ((-0.19, 0.15), math.radians(-135.0)),
    ((0.18, -0.17), math.radians(179.0)),
    ((0.12, 0.19), math.radians(33.0)),
    ((-0.05, -0.19), math.radians(-62.0)),
]


@pytest.fixture(scope="module")
def scene(cell):
    physics = PhysicsCell(cell)
    camera = VirtualCamera(physics)
    yield physics, camera, BlockDetector(camera.model, cell)
    camera.close()


def _errors(detector, camera, physics) -> tuple[float, float]:
    seen = detector.detect(camera.read())
    truth = physics.block_pose()
    return (
        1e3 * float(np.linalg.norm(seen.xy - truth.xy)),
        math.degrees(float(angle_error(seen.yaw, truth.yaw, 2 * math.pi))),
    )


def test_the_camera_model_projects_points_where_the_renderer_draws_them(scene, cell):
    physics, camera, _ = scene
    physics.reset((0.12, -0.08), 0.4)
    model = CameraModel.from_config(cell)
    marker = physics.data.site_xpos[physics.scene.sites["block/marker"]]
    u, v = model.project(marker)
    frame = camera.read()
    assert frame.shape == (cell.camera.height, cell.camera.width, 3)
    r, g, b = (int(c) for c in frame[int(v), int(u)])
    assert r > 200 and g > 180 and b < 160  # the yellow marker cap, where the model says
    assert np.allclose(model.to_plane(model.project([0.1, -0.2, 0.0]), 0.0), [0.1, -0.2])


def test_vision_recovers_the_block_pose_from_rendered_frames(scene):
    physics, camera, detector = scene
    errors = []
    for xy, yaw in POSES:
        physics.reset(xy, yaw)
        errors.append(_errors(detector, camera, physics))
    position, yaw = np.array(errors).T
    assert np.median(position) <= TARGET_POSITION_MM and np.median(yaw) <= TARGET_YAW_DEG, errors
    assert position.max() <= 0.5 and yaw.max() <= 1.0, errors  # sub-pixel fits: about 0.05 mm and 0.1 deg


def test_vision_holds_under_the_wide_presets_light_and_colours(cell):
    """Appearance only (light, brick and table colours): the camera's pose stays the one vision assumes."""
    physics = PhysicsCell(cell)
    pristine = copy.deepcopy(physics.model)
    camera, wide, rng = VirtualCamera(physics), load_preset("wide"), np.random.default_rng(3)
    detector = BlockDetector(camera.model, cell)
    errors = []
    for xy, yaw in POSES:
        drawn = wide.draw(rng)
        v = Variation(
            "wide appearance",
            {
                k: x if k.startswith("appearance.") else (PARAMETERS[k].nominal,) * PARAMETERS[k].count
                for k, x in drawn.values.items()
            },
        )
        physics.model = copy.deepcopy(pristine)
        apply_to_model(physics.model, physics.data, physics.scene, v)
        physics.data = mujoco.MjData(physics.model)
        physics.reset(xy, yaw)
        errors.append(_errors(detector, camera, physics))
    camera.close()
    position, yaw = np.array(errors).T
    assert np.median(position) <= TARGET_POSITION_MM and np.median(yaw) <= TARGET_YAW_DEG, errors


class _ShakyCamera(VirtualCamera):
    """Frames of the block at rest seen through a noisy camera: each frame shows it off its true pose by
    the next of `offsets` ((dx m, dy m, dyaw rad); None: a frame the block is not in)."""

    def __init__(self, physics, offsets):
        super().__init__(physics)
        self.offsets, self.reads = offsets, 0

    def read(self) -> np.ndarray:
        offset = self.offsets[self.reads % len(self.offsets)]
        self.reads += 1
        truth = self.physics.block_pose()
        if offset is None:
            self.physics.place_block((0.6, 0.5), 0.0)  # off the table, out of the view
        else:
            self.physics.place_block(truth.xy + offset[:2], truth.yaw + offset[2])
        try:
            return super().read()
        finally:
            self.physics.place_block(truth.xy, truth.yaw)


def test_an_observation_averages_its_frames_and_outlasts_a_frame_without_the_block(scene, cell, tmp_path):
    physics, _, detector = scene
    physics.reset((0.05, -0.04), math.radians(178.0))  # frames either side of 180 deg
    d, a = 0.002, math.radians(3.0)
    camera = _ShakyCamera(physics, [(d, 0, a), (-d, 0, -a), None, (0, d, a), (0, -d, -a)])
    log = DeployLog(tmp_path / "log.jsonl")
    observer = Observer(
        Eye(camera, cell), log, truth=lambda: (physics.block_pose().xy, physics.block_pose().yaw), average=5
    )
    seen = observer("start")
    truth = physics.block_pose()
    # Each frame is 2 mm and 3 deg off; their mean is within the vision's own error of the truth.
    assert np.linalg.norm(seen.xy - truth.xy) < 0.3e-3
    assert math.degrees(angle_error(seen.yaw, truth.yaw, 2 * math.pi)) < 0.3
    log.close()
    record = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()][-1]
    assert (record["ok"], record["frames"], record["failed_frames"]) == (True, 4, 1)
    assert (observer.observations, observer.frames) == (1, 5)


def test_an_observation_no_frame_of_which_shows_the_block_is_a_clear_error(scene, cell, tmp_path):
    physics, _, detector = scene
    physics.reset((0.0, 0.0), 0.0)
    log = DeployLog(tmp_path / "log.jsonl")
    with pytest.raises(BlockNotFoundError, match="no block in the frame"):
        Observer(Eye(_ShakyCamera(physics, [None]), cell), log, average=3)("start")
    log.close()
    record = json.loads((tmp_path / "log.jsonl").read_text().splitlines()[-1])
    assert record["ok"] is False and "no block" in record["error"]


def test_the_mean_of_detections_is_circular_in_yaw():
    def at(x, yaw_deg):
        return Detection(np.array([x, 0.0]), math.radians(yaw_deg), np.zeros(2), np.zeros(2), 100, 0.1)

    mean = mean_detection([at(0.01, 179.0), at(0.03, -179.0)])
    assert np.allclose(mean.xy, [0.02, 0.0])
    assert abs(abs(math.degrees(mean.yaw)) - 180.0) < 1e-6  # not 0: the frames lie either side of 180
    assert math.isclose(math.degrees(mean_detection([at(0, 10.0), at(0, 20.0)]).yaw), 15.0)


def test_a_frame_without_the_block_is_a_clear_error(scene):
    physics, camera, detector = scene
    physics.reset((0.0, 0.0), 0.0)
    physics.place_block((0.6, 0.5), 0.0)  # off the table, out of the view
    with pytest.raises(BlockNotFoundError, match="no block in the frame"):
        detector.detect(camera.read())


def test_a_block_partly_under_a_parked_arm_is_refused_not_guessed(scene):
    physics, camera, detector = scene
    physics.reset((0.2, 0.0), 0.3)  # half under the right arm's parked forearm
    with pytest.raises(VisionError, match="hidden|does not fit"):
        detector.detect(camera.read())


def test_a_block_cut_by_the_image_border_is_refused(scene):
    physics, camera, detector = scene
    physics.reset(detector.camera.to_plane([320.0, 6.0], 0.0), 0.0)  # its centre 6 px inside the top edge
    with pytest.raises(BlockNotFoundError, match="edge of the camera's view|not whole"):
        detector.detect(camera.read())


def test_two_bricks_in_view_are_ambiguous(scene):
    physics, camera, detector = scene
    physics.reset((0.05, 0.05), 0.2)
    frame = camera.read()
    u, v = (int(c) for c in detector.camera.project([0.05, 0.05, 0.0]))
    patch = frame[v - 30 : v + 30, u - 30 : u + 30].copy()
    frame[v + 60 : v + 120, u - 150 : u - 90] = patch  # a second brick beside the first
    with pytest.raises(AmbiguousBlockError, match="2 regions look like the block"):
        detector.detect(frame)


def test_a_brick_without_its_marker_has_no_yaw(scene):
    physics, camera, detector = scene
    physics.reset((0.05, 0.05), 0.2)
    frame = camera.read()
    brick, marker = detector.masks(frame)
    frame[marker] = frame[brick][0]  # paint the marker stud the brick's colour
    with pytest.raises(VisionError, match="marker stud is not seen"):
        detector.detect(frame)


def test_without_pyrealsense2_the_realsense_camera_says_how_to_install_it(cell, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails as when it is not installed
    with pytest.raises(CameraError, match=r"pyrealsense2.*pip install 'dualarm\[camera\]'"):
        RealSenseCamera(cell)


def test_with_no_realsense_attached_the_camera_says_so(cell, monkeypatch):
    class NoDevices:
        def query_devices(self):
            return []

    fake = type(sys)("pyrealsense2")
    fake.context = NoDevices
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake)
    with pytest.raises(CameraError, match="no RealSense camera is attached"):
        RealSenseCamera(cell)


def test_an_opencv_device_that_is_not_there_is_a_camera_error(cell, tmp_path):
    with pytest.raises(CameraError, match="no camera at OpenCV device"):
        OpenCVCamera(cell, str(tmp_path / "video9"))


def test_the_table_colour_is_each_channels_median():
    """The detector's table colour (its contrast mask's reference) is np.median's, odd and even counts alike."""
    from dualarm_sim.perception.block import _channel_medians

    rng = np.random.default_rng(11)
    for shape in ((120, 160, 3), (121, 161, 3), (1, 2, 3), (1, 1, 3)):
        frame = rng.integers(0, 256, shape, dtype=np.uint8)
        assert np.array_equal(_channel_medians(frame), np.median(frame.reshape(-1, 3), axis=0))
        few = rng.integers(0, 3, shape, dtype=np.uint8)  # many ties
        assert np.array_equal(_channel_medians(few), np.median(few.reshape(-1, 3), axis=0))
