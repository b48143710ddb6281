"""The camera model of a camera's own lens (a D435's reported intrinsics): it projects as OpenCV does, and
`to_plane` takes a pixel back to the table point it came from."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from dualarm_sim.config import load_config
from dualarm_sim.perception.camera_fit import fit_camera
from dualarm_sim.perception.camera_model import CameraModel

# About what a D435's colour stream reports at 640 x 480 (fx, fy, ppx, ppy), with a few per cent of
# Brown-Conrady distortion, more than its lens has, so that a wrong sign or term shows.
LENS = dict(width=640, height=480, fx=616.3, fy=615.9, ppx=318.2, ppy=243.7)
DISTORTION = (0.09, -0.21, 0.0012, -0.0008, 0.07)
POSITION = np.array([0.004, -0.003, 0.75])
POINTS = np.array([[x, y, z] for x in (-0.25, 0.0, 0.21) for y in (-0.2, 0.03, 0.18) for z in (0.0, 0.05)])


def _lens(distortion=DISTORTION) -> CameraModel:
    return CameraModel.from_intrinsics(**LENS, distortion=distortion, position=POSITION)


def test_a_reported_lens_projects_as_opencv_does():
    camera = _lens()
    # OpenCV's camera frame: x right, y down, z forward; ours looks down -z with image up = world +y.
    in_camera = (POINTS - POSITION) * [1.0, -1.0, -1.0]
    matrix = np.array([[LENS["fx"], 0, LENS["ppx"]], [0, LENS["fy"], LENS["ppy"]], [0, 0, 1]])
    expected, _ = cv2.projectPoints(in_camera, np.zeros(3), np.zeros(3), matrix, np.array(DISTORTION))
    # OpenCV's pixel centres are at integers, the model's at +0.5.
    assert np.allclose(camera.project(POINTS), expected.reshape(-1, 2) + 0.5, atol=1e-6)


@pytest.mark.parametrize("distortion", [DISTORTION, ()])
def test_to_plane_takes_a_pixel_back_to_its_table_point(distortion):
    camera = _lens(distortion)
    for z in (0.0, 0.05):
        points = POINTS[POINTS[:, 2] == z]
        assert np.allclose(camera.to_plane(camera.project(points), z), points[:, :2], atol=1e-9)


def test_cell_tomls_pinhole_is_a_lens_with_its_principal_point_at_the_centre():
    pinhole = CameraModel(width=640, height=480, fovy=math.radians(42.0), position=POSITION)
    f = pinhole.focal
    same = CameraModel.from_intrinsics(640, 480, f, f, 319.5, 239.5, (0.0,) * 5, POSITION)
    assert np.allclose(same.project(POINTS), pinhole.project(POINTS), atol=1e-9) and same.distortion == ()


def test_calibration_keeps_the_lens_and_finds_the_mount():
    truth = dataclasses.replace(_lens(), position=np.array([0.012, -0.008, 0.765]))
    marks = np.array([[x, y] for x in (-0.2, -0.05, 0.1, 0.2) for y in (-0.15, 0.0, 0.15)])
    height = 0.0192
    pixels = truth.project(np.column_stack([marks, np.full(len(marks), height)]))
    fitted, rms = fit_camera(_lens(), marks, pixels, height, table_distance=0.765)
    assert rms < 1e-6 and np.allclose(fitted.position, truth.position, atol=1e-6)
    assert fitted.fovy == pytest.approx(truth.fovy) and fitted.distortion == DISTORTION


@pytest.mark.parametrize("distortion", [DISTORTION, ()])
def test_the_compiled_outline_distance_is_the_camera_models_silhouette(distortion):
    """The block fit's residual: each point's signed distance from the hull of the brick's corners as the
    camera model projects them (scipy's hull, float64), whatever the pose and the lens."""
    from scipy.spatial import ConvexHull

    from dualarm_sim.perception.outline_distance import lens, outline_distance

    camera = _lens(distortion)
    sx, sy, sz = load_config().block.size  # cell.toml's 2x2 DUPLO brick
    corners = np.array([[x, y, z] for z in (0.0, sz) for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)])
    rng = np.random.default_rng(7)
    for _ in range(50):
        x, y, yaw = rng.uniform(-0.2, 0.2), rng.uniform(-0.15, 0.15), rng.uniform(-math.pi, math.pi)
        c, s = math.cos(yaw), math.sin(yaw)
        seen = camera.project(corners @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + [x, y, 0])
        hull = ConvexHull(seen)
        points = seen[rng.integers(0, 8, 40)] + rng.normal(0.0, 3.0, (40, 2))
        # scipy's facets: unit outward normals n and offsets b with n . p + b = 0 on the edge.
        expected = (points @ hull.equations[:, :2].T + hull.equations[:, 2]).max(axis=1) + 0.5
        got = outline_distance(np.array([x, y, yaw]), points, corners, lens(camera))
        np.testing.assert_allclose(got, expected, atol=1e-9)
