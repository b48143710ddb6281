"""The printed markers seen by the camera model: a card's pose from its corners, and a refusal (never a guess)
when a card is hidden, cut by the image's border or there twice. Frames here are cards warped into an
image through the pinhole model alone; tests/sim/test_markers_model.py renders them in the MuJoCo cell."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.markers import (
    CARD_CELLS,
    GOAL_ID,
    GRIPPER_IDS,
    MarkerDetector,
    MarkerError,
    card_corners,
    card_image,
    card_in_space,
    card_on_table,
    card_side,
)

CAMERA = CameraModel(width=640, height=480, fovy=math.radians(42.0), position=np.array([0.0, 0.0, 0.6]))
GOAL_SIZE = 0.040


SUPERSAMPLE = 4  # cards are drawn at 4x and averaged down: each pixel the light of its whole area


def _frame(cards, background: int = 140) -> np.ndarray:
    """An RGB frame of cards (marker id, xy, yaw, z, black-square size) lying flat, seen by CAMERA."""
    k, size_px = SUPERSAMPLE, (SUPERSAMPLE * CAMERA.width, SUPERSAMPLE * CAMERA.height)
    frame = np.full((size_px[1], size_px[0], 3), background, np.uint8)
    for marker_id, xy, yaw, z, size in cards:
        image = card_image(marker_id)
        n = image.shape[0]
        pixels = k * CAMERA.project(card_corners(xy, yaw, card_side(size), z)) - 0.5  # OpenCV's pixel centres
        warp = cv2.getPerspectiveTransform(np.float32([[0, 0], [n, 0], [n, n], [0, n]]), np.float32(pixels))
        layer = cv2.warpPerspective(image, warp, size_px, flags=cv2.INTER_LINEAR)
        mask = cv2.warpPerspective(np.full((n, n), 255, np.uint8), warp, size_px) > 127
        frame[mask] = layer[mask]
    return cv2.resize(frame, (CAMERA.width, CAMERA.height), interpolation=cv2.INTER_AREA)


@pytest.mark.parametrize("xy, yaw_deg", [((0.0, 0.0), 0.0), ((0.15, -0.08), 37.0), ((-0.18, 0.1), -150.0)])
def test_the_goal_card_gives_the_goal_pose(xy, yaw_deg):
    frame = _frame([(GOAL_ID, xy, math.radians(yaw_deg), 0.0, GOAL_SIZE)])
    found_xy, yaw = card_on_table(CAMERA, MarkerDetector(CAMERA).find(frame, GOAL_ID))
    assert np.linalg.norm(found_xy - xy) < 0.5e-3
    assert abs(math.degrees(math.remainder(yaw - math.radians(yaw_deg), 2 * math.pi))) < 0.7


def test_a_gripper_two_millimetres_off_is_seen_two_millimetres_off():
    size, height = 0.018, 0.09
    frames = []
    for x in (0.100, 0.102):  # the fiducial where the model says, and 2 mm along +x
        frame = _frame([(GRIPPER_IDS[0], (x, 0.05), 0.3, height, size)])
        depth = np.full(frame.shape[:2], CAMERA.position[2] - height)  # a depth frame of the card's plane
        frames.append(card_in_space(CAMERA, MarkerDetector(CAMERA).find(frame, GRIPPER_IDS[0]), depth)[0])
    shift = frames[1] - frames[0]
    assert abs(shift[0] - 0.002) < 0.3e-3 and abs(shift[1]) < 0.3e-3 and abs(shift[2]) < 1e-9
    assert abs(frames[0][2] - height) < 1e-9


def test_a_hidden_goal_card_is_refused():
    frame = _frame([(GOAL_ID, (0.05, 0.02), 0.4, 0.0, GOAL_SIZE)])
    centre = CAMERA.project([0.05, 0.02, 0.0]).astype(int)
    frame[centre[1] - 40 : centre[1] + 40, centre[0] : centre[0] + 40] = 30  # an arm across half of it
    with pytest.raises(MarkerError, match="not found"):
        MarkerDetector(CAMERA).find(frame, GOAL_ID)


def test_a_goal_card_cut_by_the_border_is_refused():
    edge_x = CAMERA.to_plane(np.array([CAMERA.width, 0.5 * CAMERA.height]), 0.0)[0]
    frame = _frame([(GOAL_ID, (edge_x - 0.3 * card_side(GOAL_SIZE), 0.0), 0.0, 0.0, GOAL_SIZE)])
    with pytest.raises(MarkerError, match=f"marker {GOAL_ID}"):
        MarkerDetector(CAMERA).find(frame, GOAL_ID)


def test_two_goal_cards_are_refused_as_ambiguous_and_another_marker_is_not_the_goal():
    two = _frame([(GOAL_ID, (-0.1, 0.0), 0.0, 0.0, GOAL_SIZE), (GOAL_ID, (0.1, 0.0), 1.0, 0.0, GOAL_SIZE)])
    with pytest.raises(MarkerError, match="2 times"):
        MarkerDetector(CAMERA).find(two, GOAL_ID)
    fiducial_only = _frame([(GRIPPER_IDS[1], (0.0, 0.0), 0.0, 0.0, GOAL_SIZE)])
    with pytest.raises(MarkerError, match="not found"):
        MarkerDetector(CAMERA).find(fiducial_only, GOAL_ID)


def test_a_card_is_its_marker_and_a_white_cell_all_round():
    image = card_image(GOAL_ID, cell_px=10)
    assert image.shape == (CARD_CELLS * 10, CARD_CELLS * 10, 3)
    assert (image[:10] == 255).all() and (image[:, -10:] == 255).all()  # the quiet zone
    assert (image[10:20, 10:70] == 0).all()  # the marker's black border
