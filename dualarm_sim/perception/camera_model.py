"""The pinhole camera vision measures through: world points to pixels and pixels back to the table."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from dualarm_sim.config import CellConfig

if TYPE_CHECKING:
    from dualarm_sim.workspace import Workspace


@dataclass(frozen=True)
class CameraModel:
    """The pinhole camera of cell.toml [camera], looking straight down."""

    width: int
    height: int
    fovy: float  # rad, vertical
    position: np.ndarray  # (3,) m, world frame

    @classmethod
    def from_config(cls, config: CellConfig) -> CameraModel:
        c = config.camera
        return cls(
            width=int(c.width), height=int(c.height), fovy=float(c.fovy), position=np.asarray(c.position, dtype=float)
        )

    @property
    def focal(self) -> float:
        """Focal length in pixels (square pixels: the same across and down)."""
        return 0.5 * self.height / math.tan(0.5 * self.fovy)

    @property
    def centre(self) -> np.ndarray:
        return np.array([0.5 * self.width, 0.5 * self.height])

    def project(self, points: ArrayLike) -> np.ndarray:
        """World points (..., 3) -> pixel coordinates (..., 2); the points must lie below the camera."""
        p = np.asarray(points, dtype=float) - self.position
        depth = -p[..., 2]  # the camera looks down -z
        # image right = +x, image down = -y
        return self.centre + self.focal * np.stack([p[..., 0], -p[..., 1]], axis=-1) / depth[..., None]

    def to_plane(self, pixels: ArrayLike, z: float) -> np.ndarray:
        """The world xy (..., 2) where each pixel's ray meets the horizontal plane at height z."""
        uv = (np.asarray(pixels, dtype=float) - self.centre) / self.focal
        depth = self.position[2] - z
        return self.position[:2] + depth * np.stack([uv[..., 0], -uv[..., 1]], axis=-1)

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
    return bool(camera.in_view(camera.project(block_hull(xy, size)), margin).all())


def camera_coverage(ws: Workspace, config: CellConfig) -> float:
    """The share of M' (`ws`, a Workspace) where cell.toml's camera sees a block whole, at any yaw."""
    camera = CameraModel.from_config(config)
    return float(np.mean([block_in_view(camera, config.block.size, xy) for xy in ws.points]))
