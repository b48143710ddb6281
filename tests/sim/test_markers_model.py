"""The printed ArUco cards in the MuJoCo cell: the top camera's frames show the goal card where it was laid and
each gripper's fiducial where its site is, with the right ids and directions, as a real camera would see them."""

from __future__ import annotations

import copy
import math

import cv2
import mujoco
import numpy as np
import pytest

from dualarm_sim.config import load_config
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.markers import CARD_THICKNESS, DICTIONARY, GOAL_ID, GRIPPER_IDS, MARKER_CELLS, card_side
from dualarm_sim.physics.cell_scene import compile_cell
from dualarm_sim.physics.randomization import PARAMETERS, Variation, apply_to_model
from dualarm_sim.physics.rendering import TopCamera
from dualarm_sim.physics.simulation import PhysicsCell
from dualarm_sim.task import moves
from dualarm_sim.task.kinematics import wrap

pytestmark = [pytest.mark.physics, pytest.mark.render]

# Near the view's centre and out towards its corners, at yaws of every quadrant.
GOALS = [
    ((0.0, 0.0), 0.0),
    ((0.05, -0.06), math.radians(30.0)),
    ((-0.15, 0.12), math.radians(-100.0)),
    ((0.17, 0.10), math.radians(175.0)),
]
HOLDS = ((-0.06, 0.03), (0.07, 0.06))  # where each arm holds its gripper over the table, at approach height


@pytest.fixture(scope="module")
def scene(cell):
    physics = PhysicsCell(cell)
    camera = TopCamera(cell.camera.width, cell.camera.height)
    yield physics, camera
    camera.close()


def _frame(physics: PhysicsCell, camera: TopCamera) -> np.ndarray:
    return camera.frames(physics.model, physics.data, physics.scene.camera)[0]


def _markers(image: np.ndarray) -> dict[int, np.ndarray]:
    """id -> (4, 2) corners in model pixels (pixel i spans [i, i + 1]; OpenCV puts its centre at i)."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX  # sub-pixel corners, for the 1 deg check
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARY), params)
    corners, ids, _ = detector.detectMarkers(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
    return {} if ids is None else {int(i): c[0] + 0.5 for i, c in zip(ids.ravel(), corners, strict=False)}


def _seen_yaw(corners: np.ndarray) -> float:
    """The world yaw of a flat card's +x (corner 0 -> 1, and 3 -> 2), from the image (its y runs down)."""
    u, v = (corners[1] - corners[0]) + (corners[2] - corners[3])
    return math.atan2(-v, u)


def _hold_over_the_table(physics: PhysicsCell, config) -> None:
    for arm, xy in enumerate(HOLDS):
        physics.hold(
            arm,
            moves.grasp_pose(config, arm, xy, config.task.grasp_height + config.task.approach_height),
            "holding over the table",
        )


def test_the_goal_card_is_seen_where_it_was_laid_with_its_yaw(scene, cell):
    physics, camera = scene
    pinhole = CameraModel.from_config(cell)
    physics.reset((0.0, 0.18), 0.0)  # the block clear of every goal, the arms parked
    for xy, yaw in GOALS:
        physics.place_goal(xy, yaw)
        centre = np.array([*xy, CARD_THICKNESS])  # the printed face's centre, the card lying on the table
        assert physics.data.site_xpos[physics.scene.sites["goal_card"]] == pytest.approx(centre, abs=1e-9)
        seen = _markers(_frame(physics, camera))
        assert GOAL_ID in seen, (xy, yaw, sorted(seen))
        corners = seen[GOAL_ID]
        assert np.linalg.norm(corners.mean(axis=0) - pinhole.project(centre)) < 1.0, (xy, corners)
        assert abs(math.degrees(wrap(_seen_yaw(corners) - yaw))) < 1.0, (xy, yaw, corners)
        # At true size: the black square spans goal_size at the card's depth.
        side = np.linalg.norm(corners[1] - corners[0])
        expect = cell.markers.goal_size * pinhole.focal / (pinhole.position[2] - CARD_THICKNESS)
        assert side == pytest.approx(expect, abs=1.0)


def test_a_goal_taken_away_or_never_laid_is_not_in_the_image(scene):
    physics, camera = scene
    physics.reset((0.0, 0.18), 0.0)
    assert GOAL_ID not in _markers(_frame(physics, camera))  # a new episode starts without one
    physics.place_goal((0.02, -0.03), 0.4)
    assert GOAL_ID in _markers(_frame(physics, camera))
    physics.place_goal(None)
    assert GOAL_ID not in _markers(_frame(physics, camera))


def test_each_grippers_fiducial_is_seen_where_its_site_projects_along_the_gripper_axis(scene, cell):
    physics, camera = scene
    pinhole = CameraModel.from_config(cell)
    physics.reset((0.0, 0.18), 0.0)
    _hold_over_the_table(physics, cell)
    seen = _markers(_frame(physics, camera))
    for arm, marker in enumerate(GRIPPER_IDS):
        site = physics.scene.site(arm, "fiducial")
        assert marker in seen, (arm, sorted(seen))
        corners = seen[marker]
        assert np.linalg.norm(corners.mean(axis=0) - pinhole.project(physics.data.site_xpos[site])) < 1.0
        axes = physics.data.site_xmat[site].reshape(3, 3)
        gripper_yaw = math.atan2(axes[1, 0], axes[0, 0])  # the site's x: the gripper axis, outwards
        # A 23 px square: half a pixel of corner error turns its edge by over a degree.
        assert abs(math.degrees(wrap(_seen_yaw(corners) - gripper_yaw))) < 3.0, (arm, corners)


def test_the_fiducial_lies_on_the_gripper_servo_in_the_grasp_frame(cell):
    """Level, the card faces up 47.1 mm above the grasp point and 24 mm behind it, its x the gripper axis:
    where cell.toml's [markers] fiducial_to_grasp says the grasp point lies from the card."""
    cell_model = compile_cell(cell)
    m, data = cell_model.model, mujoco.MjData(cell_model.model)
    mujoco.mj_kinematics(m, data)
    for arm in range(2):
        grasp, fiducial = cell_model.site(arm, "grasp"), cell_model.site(arm, "fiducial")
        frame = data.site_xmat[grasp].reshape(3, 3)
        assert data.site_xmat[fiducial] == pytest.approx(data.site_xmat[grasp], abs=1e-12)
        offset = frame.T @ (data.site_xpos[fiducial] - data.site_xpos[grasp])
        assert offset == pytest.approx([-0.024, 0.0, 0.0283 + 0.0183 + CARD_THICKNESS], abs=1e-9)
        assert -offset == pytest.approx(cell.markers.fiducial_to_grasp, abs=1e-6)
        geom = cell_model.fiducial_geoms[arm]
        assert m.geom_size[geom, :2] == pytest.approx([card_side(cell.markers.gripper_size) / 2] * 2)
        # Paper: no contact and no mass, so the arm's dynamics are as they were (the gripper servo and palm's).
        assert m.geom_contype[geom] == m.geom_conaffinity[geom] == 0
        assert m.body_mass[m.geom_bodyid[geom]] == pytest.approx(0.0455 + 0.012, abs=1e-12)


def test_the_cards_take_their_size_from_cell_toml(cell_file):
    bigger = load_config(cell_file(goal_size="goal_size = 0.060", gripper_size="gripper_size = 0.015"))
    m = compile_cell(bigger)
    assert m.model.geom_size[m.goal_geom, :2] == pytest.approx([card_side(0.060) / 2] * 2)
    assert m.model.geom_size[m.fiducial_geoms, :2] == pytest.approx(np.full((2, 2), card_side(0.015) / 2))


def test_a_tinted_print_still_reads_and_shows_its_tint(scene, cell):
    """appearance.card_rgb multiplies the print: the white yellows, the black stays black, the id still reads."""
    physics, camera = scene
    pinhole = CameraModel.from_config(cell)
    size, cell_side = cell.markers.goal_size, cell.markers.goal_size / MARKER_CELLS
    # The middles of the quiet zone above the square and of the black border left of its centre.
    points = {
        "white": [0.0, (size + cell_side) / 2, CARD_THICKNESS],
        "black": [(cell_side - size) / 2, 0.0, CARD_THICKNESS],
    }
    yellowed = Variation(
        "yellowed paper",
        {**{k: (p.nominal,) * p.count for k, p in PARAMETERS.items()}, "appearance.card_rgb": (0.0, -0.1, -0.4)},
    )
    pristine, colours = physics.model, []
    try:
        for v in (None, yellowed):
            physics.model = copy.deepcopy(pristine)
            if v is not None:
                apply_to_model(physics.model, physics.data, physics.scene, v)
            physics.data = mujoco.MjData(physics.model)
            physics.reset((0.0, 0.18), 0.0)
            physics.place_goal((0.0, 0.0), 0.0)
            image = _frame(physics, camera)
            assert GOAL_ID in _markers(image)
            colours.append(
                {
                    name: image[int(uv[1]), int(uv[0])].astype(int)
                    for name, uv in zip(points, pinhole.project(np.array(list(points.values()))), strict=True)
                }
            )
    finally:
        physics.model, physics.data = pristine, mujoco.MjData(pristine)
    plain, tinted = colours
    assert tinted["white"][2] < plain["white"][2] - 25 and tinted["white"][0] == plain["white"][0]
    assert tinted["black"] == pytest.approx(plain["black"], abs=3) and plain["black"].max() < 60
