"""How far the points of a seen outline lie from the silhouette of a brick at a trial pose, compiled.

The block detector fits the brick's pose to its outline by least squares, which evaluates this some 25
times a frame (each iteration, and each of its finite differences); as numpy calls it was half of a
detection's time. One numba loop does what `BlockDetector.silhouette` and the distance did: the brick's
eight corners posed and projected through the camera model (`CameraModel.project`, its Brown-Conrady
distortion included), their convex hull, and each point's signed distance from the hull's edges.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dualarm_sim.perception.camera_model import CameraModel


def lens(camera: CameraModel) -> np.ndarray:
    """The camera's numbers as the kernel takes them: position (3), focal across and down, principal point
    (2), distortion k1 k2 p1 p2 k3 (zeros where the model has none)."""
    k = (*camera.distortion, 0.0, 0.0, 0.0, 0.0, 0.0)[:5]
    f = camera.focal
    return np.array([*camera.position, f * camera.aspect, f, *camera.centre, *k], dtype=float)


@njit(cache=True)
def outline_distance(pose: np.ndarray, points: np.ndarray, corners: np.ndarray, camera: np.ndarray) -> np.ndarray:
    """Signed distance (px, outside > 0) of `points` (n, 2) from the silhouette of a brick with `corners`
    (8, 3, in its own frame) at `pose` (x, y, yaw), seen through `camera` (`lens`), less half a pixel: the
    centres of a region's boundary pixels lie half a pixel inside its edge, on average."""
    x, y, yaw = pose[0], pose[1], pose[2]
    c, s = math.cos(yaw), math.sin(yaw)
    k1, k2, p1, p2, k3 = camera[7], camera[8], camera[9], camera[10], camera[11]
    seen = np.empty((8, 2))
    for j in range(8):
        px = corners[j, 0] * c - corners[j, 1] * s + x - camera[0]
        py = corners[j, 0] * s + corners[j, 1] * c + y - camera[1]
        depth = camera[2] - corners[j, 2]  # the camera looks down -z
        u, v = px / depth, -py / depth  # image right = +x, image down = -y
        r2 = u * u + v * v
        radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        du = u * radial + 2.0 * p1 * u * v + p2 * (r2 + 2.0 * u * u)
        dv = v * radial + p1 * (r2 + 2.0 * v * v) + 2.0 * p2 * u * v
        seen[j, 0] = camera[5] + camera[3] * du
        seen[j, 1] = camera[6] + camera[4] * dv
    hull = _hull(seen)
    k = hull.shape[0]
    normals = np.empty((k, 2))
    for e in range(k):
        ex, ey = hull[(e + 1) % k, 0] - hull[e, 0], hull[(e + 1) % k, 1] - hull[e, 1]
        length = math.sqrt(ex * ex + ey * ey)
        normals[e, 0], normals[e, 1] = ey / length, -ex / length  # outwards for `_hull`'s turning sense
    distance = np.empty(points.shape[0])
    for i in range(points.shape[0]):
        best = -np.inf
        for e in range(k):
            d = (points[i, 0] - hull[e, 0]) * normals[e, 0] + (points[i, 1] - hull[e, 1]) * normals[e, 1]
            best = max(best, d)
        distance[i] = best + 0.5
    return distance


@njit(cache=True)
def _hull(points: np.ndarray) -> np.ndarray:
    """The convex hull of a few 2-D points (Andrew's monotone chain), turning with increasing angle in
    (column, row) axes, without collinear or repeated vertices."""
    p = points.copy()
    n = p.shape[0]
    for i in range(1, n):  # sorted by column, then row (insertion: there are eight)
        j = i
        while j > 0 and (p[j - 1, 0] > p[j, 0] or (p[j - 1, 0] == p[j, 0] and p[j - 1, 1] > p[j, 1])):
            p[j - 1, 0], p[j, 0] = p[j, 0], p[j - 1, 0]
            p[j - 1, 1], p[j, 1] = p[j, 1], p[j - 1, 1]
            j -= 1
    hull = np.empty((2 * n, 2))
    m = 0
    for i in range(n):  # the lower chain, left to right
        while m >= 2 and _turn(hull[m - 2], hull[m - 1], p[i]) <= 0.0:
            m -= 1
        hull[m] = p[i]
        m += 1
    lower = m + 1
    for i in range(n - 2, -1, -1):  # the upper chain, back from the rightmost point
        while m >= lower and _turn(hull[m - 2], hull[m - 1], p[i]) <= 0.0:
            m -= 1
        hull[m] = p[i]
        m += 1
    return hull[: m - 1]  # its last point is its first


@njit(cache=True)
def _turn(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
