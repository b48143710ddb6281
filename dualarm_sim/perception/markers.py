"""Printed ArUco markers: the goal card laid on the table and a fiducial on each gripper.

A card is a marker of the 4x4 dictionary (6 x 6 cells: 4 x 4 bits inside a black border) with a white
quiet zone of one cell around it, so it reads on a dark servo or a tinted table alike. `size` is the
side of the black square (cell.toml [markers]); the card is CARD_CELLS / MARKER_CELLS of it.

The card's frame: x along the marker image's rows (left to right as printed), y up the image, z out of
the print. A card laid flat has its yaw where its x points: the goal's yaw, or the gripper's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike

from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.camera_model import CameraModel

DICTIONARY = cv2.aruco.DICT_4X4_50
GOAL_ID = 0
GRIPPER_IDS = (1, 2)  # the left arm's fiducial, the right arm's
MARKER_CELLS = 6  # 4 bits and the black border, each side
CARD_CELLS = MARKER_CELLS + 2  # and one white cell of quiet zone all round
CARD_THICKNESS = 0.5e-3  # m: printed on card stock, a card's face lies this far above what it lies on


def card_image(marker_id: int, cell_px: int = 16) -> np.ndarray:
    """(CARD_CELLS * cell_px, same, 3) uint8 RGB: the printed card, marker and quiet zone, row 0 at its top."""
    dictionary = cv2.aruco.getPredefinedDictionary(DICTIONARY)
    marker = cv2.aruco.generateImageMarker(dictionary, marker_id, MARKER_CELLS * cell_px)
    card = np.full((CARD_CELLS * cell_px,) * 2, 255, np.uint8)
    card[cell_px:-cell_px, cell_px:-cell_px] = marker
    return np.repeat(card[:, :, None], 3, axis=2)


def card_side(size: float) -> float:
    """The side of the card (m) whose black square is `size` (m)."""
    return size * CARD_CELLS / MARKER_CELLS


def card_corners(xy: np.ndarray, yaw: float, side: float, z: float) -> np.ndarray:
    """(4, 3) world corners of a level square of `side` centred at xy, height z, its +x at `yaw`, in the
    order of the printed image's: top-left, top-right, bottom-right, bottom-left (its +y is the image's up)."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = 0.5 * side * np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]])
    return np.column_stack([xy[0] + local @ np.array([c, -s]), xy[1] + local @ np.array([s, c]), np.full(4, z)])


class MarkerError(VisionError):
    """A marker whose pose cannot be measured from the frame: not there, hidden, cut by the border, doubled."""


@dataclass(frozen=True)
class Sighting:
    """One marker found in a frame: its black square's corners in ArUco's order (the card's top-left,
    top-right, bottom-right, bottom-left as printed), in pixels, refined to a fraction of one."""

    marker_id: int
    corners_px: np.ndarray  # (4, 2)

    @property
    def centre_px(self) -> np.ndarray:
        """Where the diagonals cross: the image of the square's centre (a perspective keeps it, not the mean)."""
        p0, p1, p2, p3 = self.corners_px
        d1, d2, r = p2 - p0, p3 - p1, p1 - p0

        def cross(a: np.ndarray, b: np.ndarray) -> float:
            return a[0] * b[1] - a[1] * b[0]

        return p0 + cross(r, d2) / cross(d1, d2) * d1

    @property
    def side_px(self) -> float:
        """The square's mean side in pixels."""
        return float(np.mean(np.linalg.norm(self.corners_px - np.roll(self.corners_px, -1, axis=0), axis=1)))


class MarkerDetector:
    """Finds the cards of `DICTIONARY` in RGB frames of a camera looking straight down."""

    BORDER_PX = 2.0  # a quad this close to the image's edge may be cut by it: refused, never guessed

    def __init__(self, camera: CameraModel):
        self.camera = camera
        parameters = cv2.aruco.DetectorParameters()
        parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARY), parameters)

    def find(self, frame: np.ndarray, marker_id: int) -> Sighting:
        """The one card `marker_id` in the frame; MarkerError if it is not there whole, or there twice."""
        gray = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2GRAY)
        corners, ids, rejected = self._detector.detectMarkers(gray)
        # OpenCV puts a pixel's centre at its integer coordinates; CameraModel at +0.5 (hardware/camera.py).
        found = [
            c.reshape(4, 2).astype(float) + 0.5
            for c, i in zip(corners, [] if ids is None else ids.ravel(), strict=False)
            if i == marker_id
        ]
        if len(found) > 1:
            raise MarkerError(f"marker {marker_id} is in the frame {len(found)} times: which one is meant is ambiguous")
        if not found:
            cut = any(not self._inside(c.reshape(4, 2) + 0.5) for c in rejected)
            raise MarkerError(
                f"marker {marker_id} not found"
                + (
                    " (a marker-like shape is cut by the image's border)"
                    if cut
                    else " (out of view, hidden or too dark)"
                )
            )
        if not self._inside(found[0]):
            raise MarkerError(f"marker {marker_id} touches the image's border: it may be cut, its pose is not measured")
        return Sighting(marker_id, found[0])

    def _inside(self, corners: np.ndarray) -> bool:
        return bool(self.camera.in_view(corners, self.BORDER_PX).all())


def card_yaw(camera: CameraModel, sighting: Sighting, z: float) -> float:
    """The yaw (rad) of a card lying flat at height z: where its printed rows (corner 0 -> 1, 3 -> 2) point."""
    p = camera.to_plane(sighting.corners_px, z)
    along = (p[1] - p[0]) + (p[2] - p[3])
    return float(np.arctan2(along[1], along[0]))


def card_on_table(camera: CameraModel, sighting: Sighting, z: float = 0.0) -> tuple[np.ndarray, float]:
    """(xy, yaw) of a card lying on the table (its printed face at height z): the goal's pose."""
    return camera.to_plane(sighting.centre_px, z), card_yaw(camera, sighting, z)


def grasp_offset(fiducial_to_grasp: ArrayLike, yaw: ArrayLike) -> np.ndarray:
    """(..., 3) cell.toml's `fiducial_to_grasp` (the gripper's frame: x forward, y left, z up) turned by the
    card's yaw (...,) about z: what a sighting adds to the card's centre to give the grasp point."""
    fx, fy, fz = np.asarray(fiducial_to_grasp, float)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([fx * c - fy * s, fx * s + fy * c, np.full_like(c, fz)], -1)


def card_in_space(camera: CameraModel, sighting: Sighting, depth: np.ndarray) -> tuple[np.ndarray, float]:
    """(xyz, yaw) of a level card at an unknown height (a gripper's fiducial), from the colour frame's
    sighting and the aligned depth frame (metres along the optical axis).

    The height is the depth's median over the square's inside; the square's size in the image would give
    it too, but a tenth of a pixel on its side is millimetres of depth (rendered: 10 mm median, against
    0.3 mm from depth)."""
    inside = np.zeros(depth.shape, np.uint8)
    centre = sighting.centre_px
    shrunk = centre + 0.6 * (sighting.corners_px - centre)  # clear of the edges, where depth mixes card and beyond
    cv2.fillConvexPoly(inside, np.round(shrunk - 0.5).astype(np.int32), 1)
    values = depth[(inside > 0) & np.isfinite(depth) & (depth > 0)]
    if values.size == 0:
        raise MarkerError(f"marker {sighting.marker_id}: no depth over it")
    z = float(camera.position[2] - np.median(values))
    xy = camera.to_plane(centre, z)
    return np.array([xy[0], xy[1], z]), card_yaw(camera, sighting, z)
