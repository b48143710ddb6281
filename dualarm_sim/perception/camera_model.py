"""The pinhole camera vision measures through: world points to pixels and pixels back to the table."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from dualarm_sim.config import CellConfig

if TYPE_CHECKING:
    from dualarm_sim.task.workspace import Workspace

UNDISTORT_STEPS = 20


@dataclass(frozen=True)
class CameraModel:
    """A camera looking straight down: cell.toml [camera]'s pinhole (square pixels, the principal point at the
    image's centre, no distortion), or the lens a camera reports for itself (`from_intrinsics`).

    Pixel coordinates are continuous, a pixel's centre at +0.5 (hardware/camera.py); OpenCV and
    librealsense put it at the integer, so their principal point is this one's less half a pixel."""

    width: int
    height: int
    fovy: float  # rad, vertical: the focal length down the image, fy = height / (2 tan(fovy / 2))
    position: np.ndarray  # (3,) m, world frame
    aspect: float = 1.0  # fx / fy: a sensor's pixels a little off square
    principal: tuple[float, float] | None = None  # px, continuous coordinates; None: the image's centre
    distortion: tuple[float, ...] = ()  # Brown-Conrady k1, k2, p1, p2, k3 (OpenCV's model and order); (): none

    @classmethod
    def from_config(cls, config: CellConfig) -> CameraModel:
        c = config.camera
        return cls(
            width=int(c.width), height=int(c.height), fovy=float(c.fovy), position=np.asarray(c.position, dtype=float)
        )

    @classmethod
    def from_intrinsics(
        cls,
        width: int,
        height: int,
        fx: float,
        fy: float,
        ppx: float,
        ppy: float,
        distortion: tuple[float, ...],
        position: np.ndarray,
    ) -> CameraModel:
        """A camera's own lens (OpenCV's / librealsense's intrinsics: the principal point at integer pixel
        centres), placed at `position`."""
        return cls(
            width=int(width),
            height=int(height),
            fovy=2.0 * math.atan(0.5 * height / fy),
            position=np.asarray(position, dtype=float),
            aspect=float(fx / fy),
            principal=(float(ppx) + 0.5, float(ppy) + 0.5),
            distortion=tuple(float(k) for k in distortion) if any(distortion) else (),
        )

    def mounted_as(self, fitted: CameraModel) -> CameraModel:
        """This lens (principal point, aspect, distortion) where a calibration put the camera: `fitted`'s
        position and field of view."""
        return dataclasses.replace(self, position=fitted.position, fovy=fitted.fovy)

    @property
    def focal(self) -> float:
        """Focal length in pixels down the image (fy; across it is `aspect` times this)."""
        return 0.5 * self.height / math.tan(0.5 * self.fovy)

    @property
    def centre(self) -> np.ndarray:
        """The principal point (px)."""
        return np.array(self.principal if self.principal is not None else (0.5 * self.width, 0.5 * self.height))

    def project(self, points: ArrayLike) -> np.ndarray:
        """World points (..., 3) -> pixel coordinates (..., 2); the points must lie below the camera."""
        p = np.asarray(points, dtype=float) - self.position
        depth = -p[..., 2]  # the camera looks down -z
        # image right = +x, image down = -y
        ray = np.stack([p[..., 0], -p[..., 1]], axis=-1) / depth[..., None]
        return self._to_pixels(self._distort(ray) if self.distortion else ray)

    def to_plane(self, pixels: ArrayLike, z: float) -> np.ndarray:
        """The world xy (..., 2) where each pixel's ray meets the horizontal plane at height z."""
        uv = self.rays(pixels)
        depth = self.position[2] - z
        return self.position[:2] + depth * np.stack([uv[..., 0], -uv[..., 1]], axis=-1)

    def rays(self, pixels: ArrayLike) -> np.ndarray:
        """Pixels (..., 2) -> their rays' (x / z, y / z) in the camera's frame (image right, image down)."""
        f = self.focal * np.array([self.aspect, 1.0])
        uv = (np.asarray(pixels, dtype=float) - self.centre) / f
        return self._undistort(uv) if self.distortion else uv

    def _to_pixels(self, ray: np.ndarray) -> np.ndarray:
        return self.centre + self.focal * np.array([self.aspect, 1.0]) * ray

    def _distort(self, ray: np.ndarray) -> np.ndarray:
        k1, k2, p1, p2, k3 = (*self.distortion, 0.0, 0.0, 0.0, 0.0, 0.0)[:5]
        x, y = ray[..., 0], ray[..., 1]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        return np.stack(
            [x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y],
            axis=-1,
        )

    def _undistort(self, distorted: np.ndarray) -> np.ndarray:
        # Fixed-point inversion of `_distort`, as OpenCV's undistortPoints does: a lens's few-per-cent
        # distortion converges to far below a micro-pixel in a handful of steps.
        ray = distorted.copy()
        for _ in range(UNDISTORT_STEPS):
            ray = ray - (self._distort(ray) - distorted)
        return ray

    def in_view(self, pixels: ArrayLike, margin: float = 0.0) -> np.ndarray:
        """Whether pixels (..., 2) lie inside the image, `margin` pixels clear of its border."""
        uv = np.asarray(pixels, dtype=float)
        return np.all((uv >= margin) & (uv <= np.array([self.width, self.height]) - margin), axis=-1)


def block_hull(xy: np.ndarray, size: tuple[float, float, float]) -> np.ndarray:
    """(32, 3) points a block at xy may reach at any yaw: 16 on the circle through its corners, bottom and top."""
    sx, sy, sz = size
    radius, turns = 0.5 * math.hypot(sx, sy), np.linspace(0.0, 2 * math.pi, 16, endpoint=False)
    return np.array([[xy[0] + radius * math.cos(a), xy[1] + radius * math.sin(a), z] for a in turns for z in (0.0, sz)])


def block_in_view(camera: CameraModel, size: tuple[float, float, float], xy: np.ndarray, margin: float = 0.0) -> bool:
    """Whether a block at xy, at any yaw, is inside the image, `margin` pixels clear of its border."""
    return bool(blocks_in_view(camera, size, np.asarray(xy, float)[None], margin)[0])


def blocks_in_view(
    camera: CameraModel, size: tuple[float, float, float], xy: np.ndarray, margin: float = 0.0
) -> np.ndarray:
    """(n,) bool: `block_in_view` at each of n points xy (n, 2), all projected at once."""
    hull = block_hull(np.zeros(2), size)
    points = hull + np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)[:, None, :]
    return np.asarray(camera.in_view(camera.project(points), margin).all(axis=-1))


def camera_coverage(ws: Workspace, config: CellConfig) -> float:
    """The share of M' (`ws`, a Workspace) where cell.toml's camera sees a block whole, at any yaw."""
    return float(np.mean(blocks_in_view(CameraModel.from_config(config), config.block.size, ws.points)))
