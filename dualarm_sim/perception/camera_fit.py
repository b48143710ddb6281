"""Camera calibration's fit: where the camera really is, from a block put down at known marks on the table.

A pinhole looking straight down maps a point of the table's plane at height h to

    u = c_u + s (x - x_c),    v = c_v - s (y - y_c),    s = f / (z_c - h)

so marks at known places fix x_c, y_c and the scale s: a linear least-squares fit. The focal length f
and the height z_c are not separable from one plane; the fit keeps the lens's field of view and puts
the camera at the height that gives the measured scale, which maps the table (and a block on it)
right. A residual above MAX_RMS_PX means a mark was missed or the camera is tilted: an error, not a
camera. The real cell (`dualarm calibrate-camera`) and the simulator's randomized cells run the same
procedure (`calibrate`), each with its own frames and its own hand that puts the block down.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.perception.block import BlockDetector, VisionError
from dualarm_sim.perception.camera_model import CameraModel, block_in_view

MAX_RMS_PX = 2.0  # the detector's centre is good to a fraction of a pixel
MIN_MARKS = 4
FRAMES_PER_MARK = 8  # averaged: a still block, the camera's noise down by the square root
# Before calibration the camera's scale may be off by a few per cent (a lens's field of view, a mount's
# height), and the brick's outline then fits its model to about 1 px, not 0.3: the marks are in clear
# view, so the looser fit still tells a block from a hidden one.
CALIBRATION_FIT_RMS_PX = 2.0
MARK_MARGIN_PX = 60  # marks this far inside cell.toml's view stay in a camera mounted a few cm off


class CameraCalibrationError(VisionError):
    """Too few marks, or detections that no level pinhole explains."""


def marks(config: CellConfig, n: int, visible: Callable[[np.ndarray], bool] | None = None) -> np.ndarray:
    """n table points (m) spread over the workspace the camera sees: farthest-point sampling of M'.

    `visible` (default: a block there lies MARK_MARGIN_PX inside cell.toml's camera image) is what the
    person calibrating knows before the camera is calibrated; a mark an arm hides is left out by
    `calibrate`, as on the real cell."""
    from dualarm_sim.task.workspace import workspace_for

    if visible is None:
        nominal = CameraModel.from_config(config)
        visible = lambda xy: block_in_view(nominal, config.block.size, xy, MARK_MARGIN_PX)  # noqa: E731
    ws = workspace_for(config)
    points = ws.points[ws.reach.any(axis=0)]
    points = points[[visible(p) for p in points]]
    if len(points) < n:
        raise CameraCalibrationError(f"only {len(points)} workspace points are in view; asked for {n} marks")
    chosen = [int(np.argmin(np.linalg.norm(points - points.mean(axis=0), axis=1)))]
    distance = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < n:
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return points[chosen]


def fit_camera(
    nominal: CameraModel, world_xy: np.ndarray, pixels: np.ndarray, height: float, table_distance: float | None = None
) -> tuple[CameraModel, float]:
    """(the camera that maps the marks at `height` to their `pixels`, RMS residual in px).

    `table_distance`: the depth camera's distance to the table (m). With it the camera's height is
    measured and the focal length (the field of view) fitted from the scale; without it the lens's
    field of view is kept and the height fitted, which maps the marks' plane right but not a plane
    far above it (a gripper)."""
    world_xy, pixels = np.asarray(world_xy, float), np.asarray(pixels, float)
    if len(world_xy) < MIN_MARKS:
        raise CameraCalibrationError(f"{len(world_xy)} marks detected; the fit needs at least {MIN_MARKS}")
    n = len(world_xy)
    # The lens's own distortion and aspect (a camera's reported intrinsics) are kept, and taken out first.
    ray = nominal.rays(pixels) * nominal.focal
    a = np.zeros((2 * n, 3))
    a[:n, 0], a[:n, 1] = world_xy[:, 0], -1.0  # (u - c_u) / aspect = s x - s x_c
    a[n:, 0], a[n:, 2] = world_xy[:, 1], -1.0  # c_v - v = s y - s y_c
    b = np.concatenate([ray[:, 0], -ray[:, 1]])
    (s, sx, sy), *_ = np.linalg.lstsq(a, b, rcond=None)
    if s <= 0:
        raise CameraCalibrationError("the detections are mirrored or collapsed: are the marks where they should be?")
    if table_distance is None:
        fitted = dataclasses.replace(nominal, position=np.array([sx / s, sy / s, height + nominal.focal / s]))
    else:
        focal = s * (table_distance - height)
        fitted = dataclasses.replace(
            nominal,
            position=np.array([sx / s, sy / s, table_distance]),
            fovy=2.0 * math.atan(0.5 * nominal.height / focal),
        )
    rms = float(
        np.sqrt(
            np.mean(np.sum((fitted.project(np.column_stack([world_xy, np.full(n, height)])) - pixels) ** 2, axis=1))
        )
    )
    if rms > MAX_RMS_PX:
        raise CameraCalibrationError(
            f"the marks do not fit a level camera: {rms:.2f} px RMS (at most {MAX_RMS_PX}); "
            "was the block off a mark, or is the camera tilted?"
        )
    return fitted, rms


def calibrate(
    camera: Any,
    config: CellConfig,
    place: Callable[[int, np.ndarray], object],
    points: np.ndarray,
    on_mark: Callable[[int, dict], None] | None = None,
    depth: bool = False,
) -> tuple[CameraModel, float]:
    """Put the block at each point (`place`), detect it through the camera's present model, fit the camera.

    The detector's top-face centre is its pixel, in the mean of FRAMES_PER_MARK frames of the block at rest;
    a mark where the block is not seen clearly is left out (a guess would bend the fit), and fewer than
    MIN_MARKS seen is an error naming each mark and why. `depth`: the camera's depth frames measure its
    distance to the table too (the frame's median: the table fills most of it), and the fit takes
    the field of view from it (`fit_camera`'s table_distance)."""
    detector = BlockDetector(camera.model, config, max_fit_rms_px=CALIBRATION_FIT_RMS_PX)
    pixels, distances, used, refused = [], [], [], []
    for k, xy in enumerate(points):
        place(k, xy)
        frame, depth_frame = still_frame(camera, depth)
        try:
            detection = detector.detect(frame)
        except VisionError as exc:  # left out, never guessed: a wrong pixel would bend the fit
            refused.append(f"mark {k + 1} at ({1e3 * xy[0]:.0f}, {1e3 * xy[1]:.0f}) mm: {exc}")
            continue
        pixels.append(detection.centre_px)
        used.append(xy)
        if depth_frame is not None:
            distances.append(float(np.nanmedian(depth_frame)))  # NaN: no depth at that pixel
        if on_mark:
            on_mark(
                k,
                {
                    "mark_mm": [round(1e3 * float(v), 1) for v in xy],
                    "pixel": [round(float(v), 2) for v in detection.centre_px],
                },
            )
    if len(used) < MIN_MARKS:
        raise CameraCalibrationError(
            f"the block was seen at {len(used)} of {len(points)} marks, at least {MIN_MARKS} "
            f"are needed; {'; '.join(refused)}"
        )
    return fit_camera(
        camera.model,
        np.array(used),
        np.array(pixels),
        float(detector.size[2]),
        float(np.median(distances)) if distances else None,
    )


def still_frame(
    camera: Any, depth: bool = False, frames: int = FRAMES_PER_MARK
) -> tuple[np.ndarray, np.ndarray | None]:
    """The mean of `frames` frames (and depth frames) of a scene at rest: the sensor's noise averages out."""
    colour: np.ndarray | None = None
    distance: np.ndarray | None = None
    for _ in range(frames):  # summed in order as they come: np.mean's sum (its types too), without the stack
        frame, depth_frame = camera.read_with_depth() if depth else (camera.read(), None)
        colour = frame.astype(np.float32) if colour is None else np.add(colour, frame, out=colour)
        if depth_frame is not None:
            distance = (
                depth_frame.astype(np.result_type(depth_frame, np.float32))
                if distance is None
                else np.add(distance, depth_frame, out=distance)
            )
    assert colour is not None  # frames >= 1
    mean = np.clip(np.rint(colour / np.float32(frames)), 0, 255).astype(np.uint8)
    return mean, None if distance is None else distance / np.float32(frames)
