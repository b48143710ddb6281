"""Camera calibration: where the camera really is, from the block put down at known marks on the table.

Vision maps pixels to the table through the pinhole of cell.toml [camera]. A
camera mounted a centimetre off moves every measurement by about that much,
and the policy then picks where the block is not. `dualarm calibrate-camera`
has the block put at marks spread over the table (by hand on the real cell,
by the virtual cell's hand in simulation), detects it at each, and fits the
pinhole to the detections.

What a flat table can tell: seen from straight above, a point on a plane at
height h lands at pixel

    u = c_u + s (x - x_c),    v = c_v - s (y - y_c),    s = f / (z_c - h)

so the marks fix the camera's x_c, y_c and the scale s: a linear least-squares
fit. The focal length f and the height z_c are not separable from one plane;
the fit keeps the lens's field of view (cell.toml) and puts the camera at the
height that gives the measured scale, which maps the table (and a block on it)
right. A residual above `MAX_RMS_PX` means a mark was missed or the camera is
tilted, and is an error rather than a file.

The result is a small TOML file (`[camera] position_mm, fovy_deg`) that
`dualarm deploy --camera-calibration FILE` measures with; the arms, the IK and
cell.toml are untouched.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Callable

import numpy as np

from dualarm_sim.config import CellConfig, bounded, parse_table, read_toml
from dualarm_sim.errors import ConfigError
from dualarm_sim.perception.camera_model import CameraModel
from hardware.errors import HardwareError

MAX_RMS_PX = 2.0  # the detector's centre is good to a fraction of a pixel
MIN_MARKS = 4
MARK_MARGIN_PX = 60  # marks this far inside cell.toml's view stay in a camera mounted a few cm off


class CameraCalibrationError(HardwareError):
    """Too few marks, or detections that no level pinhole explains."""


def marks(config: CellConfig, n: int, visible: Callable[[np.ndarray], bool] | None = None) -> np.ndarray:
    """n table points (m) spread over the workspace the camera sees: farthest-point sampling of M'."""
    from dualarm_sim.workspace import workspace_for

    ws = workspace_for(config)
    points = ws.points[ws.reach.any(axis=0)]
    if visible is not None:
        points = points[[visible(p) for p in points]]
    if len(points) < n:
        raise CameraCalibrationError(f"only {len(points)} workspace points are in view; asked for {n} marks")
    chosen = [int(np.argmin(np.linalg.norm(points - points.mean(axis=0), axis=1)))]
    distance = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < n:
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return points[chosen]


def fit_camera(nominal: CameraModel, world_xy, pixels, height: float) -> tuple[CameraModel, float]:
    """(the camera that maps the marks at `height` to their `pixels`, RMS residual in px)."""
    world_xy, pixels = np.asarray(world_xy, float), np.asarray(pixels, float)
    if len(world_xy) < MIN_MARKS:
        raise CameraCalibrationError(f"{len(world_xy)} marks detected; the fit needs at least {MIN_MARKS}")
    n = len(world_xy)
    a = np.zeros((2 * n, 3))
    a[:n, 0], a[:n, 1] = world_xy[:, 0], -1.0  # u - c_u = s x - s x_c
    a[n:, 0], a[n:, 2] = world_xy[:, 1], -1.0  # c_v - v = s y - s y_c
    b = np.concatenate([pixels[:, 0] - nominal.centre[0], nominal.centre[1] - pixels[:, 1]])
    (s, sx, sy), *_ = np.linalg.lstsq(a, b, rcond=None)
    if s <= 0:
        raise CameraCalibrationError("the detections are mirrored or collapsed: are the marks where they should be?")
    fitted = dataclasses.replace(nominal, position=np.array([sx / s, sy / s, height + nominal.focal / s]))
    rms = float(np.sqrt(np.mean(np.sum((fitted.project(np.column_stack([world_xy, np.full(n, height)]))
                                        - pixels) ** 2, axis=1))))
    if rms > MAX_RMS_PX:
        raise CameraCalibrationError(f"the marks do not fit a level camera: {rms:.2f} px RMS (at most {MAX_RMS_PX}); "
                                     "was the block off a mark, or is the camera tilted?")
    return fitted, rms


def calibration_toml(camera: CameraModel, rms: float, n: int, header: str) -> str:
    p = 1e3 * camera.position
    return "\n".join([*(f"# {line}" for line in header.splitlines()), "",
                      "[camera]", f"position_mm = [{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}]",
                      f"fovy_deg = {math.degrees(camera.fovy):.4f}", f"rms_px = {rms:.4f}", f"marks = {n}", ""])


@dataclasses.dataclass(frozen=True)
class CameraFit:
    """[camera] of a calibration file, in the file's units."""

    position_mm: tuple[float, float, float] = dataclasses.field(metadata={"lo": -5000.0, "hi": 5000.0})
    fovy_deg: float = dataclasses.field(metadata={"lo": 10.0, "hi": 120.0})  # a lens a table camera could have
    rms_px: float = bounded(0.0, 0.0)
    marks: int = bounded(0, 0)


@dataclasses.dataclass(frozen=True)
class CameraCalibrationFile:
    camera: CameraFit = dataclasses.field(metadata={"table": True})


def load_camera_calibration(path: str | Path, config: CellConfig) -> CameraModel:
    """The camera of a `calibrate-camera` file (image size from cell.toml); ConfigError naming what is wrong."""
    path = Path(path)
    fit = parse_table(read_toml(path, "camera calibration"), CameraCalibrationFile, path).camera
    if fit.position_mm[2] <= 1e3 * config.block.size[2]:
        raise ConfigError(f"{path}: 'camera.position_mm' puts the camera {fit.position_mm[2]} mm up, "
                          "below a block's top")
    nominal = CameraModel.from_config(config)
    return dataclasses.replace(nominal, position=np.asarray(fit.position_mm, float) * 1e-3,
                               fovy=math.radians(fit.fovy_deg))


def calibrate(camera, detector, place: Callable[[int, np.ndarray], None], points: np.ndarray,
              on_mark: Callable[[int, dict], None] | None = None) -> tuple[CameraModel, float]:
    """Put the block at each point (`place`), detect it with `detector` (the nominal camera), fit the camera.

    The detector's top-face centre is its pixel; a mark where the block is not found is an error
    naming the mark, as a guess would bend the fit."""
    from dualarm_sim.perception.block import VisionError

    pixels = []
    for k, xy in enumerate(points):
        place(k, xy)
        try:
            detection = detector.detect(camera.read())
        except VisionError as exc:
            raise CameraCalibrationError(f"mark {k + 1} at ({1e3 * xy[0]:.0f}, {1e3 * xy[1]:.0f}) mm: {exc}") from None
        pixels.append(detection.centre_px)
        if on_mark:
            on_mark(k, {"mark_mm": [round(1e3 * float(v), 1) for v in xy], "pixel": [round(float(v), 2)
                                                                                   for v in detection.centre_px]})
    return fit_camera(camera.model, points, np.array(pixels), float(detector.size[2]))


def mounted_off(config: CellConfig, offset) -> tuple[object, object]:
    """(physics, camera) of a virtual cell whose camera sits `offset` (m, xyz) off cell.toml's: the camera
    renders the true mount and believes cell.toml's, as a real one does before calibration."""
    from dualarm_sim.physics.simulation import PhysicsCell
    from hardware.camera import VirtualCamera

    camera = dataclasses.replace(config.camera, position=tuple(np.add(config.camera.position, offset)))
    physics = PhysicsCell(config, truth=dataclasses.replace(config, camera=camera))
    return physics, VirtualCamera(physics, config)


def calibrate_virtual(config: CellConfig, offset, n_marks: int, on_mark=None) -> tuple[CameraModel, float, np.ndarray]:
    """`calibrate` on the virtual cell with its camera `offset` off, the block put at each mark by hand:
    (fitted camera, RMS px, the marks)."""
    from hardware.camera import sees_block
    from dualarm_sim.perception.block import BlockDetector

    physics, camera = mounted_off(config, offset)
    with camera:
        points = marks(config, n_marks, lambda xy: sees_block(physics, config, xy, margin=MARK_MARGIN_PX))
        fitted, rms = calibrate(camera, BlockDetector(camera.model, config),
                                lambda k, xy: physics.reset(xy, 0.7 * k), points, on_mark)
    return fitted, rms, points
