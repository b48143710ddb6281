"""A D435 made of software: librealsense's `software_device` with a colour and a depth sensor streaming
frames it is given, so that the RealSense driver (`hardware.camera.RealSenseCamera`: pipeline, `rs.align`,
depth scale, intrinsics) runs on frames rendered by the virtual cell as it runs on the real camera's.

Each `feed()` takes one frame pair from `frames` (colour, and depth in metres along the optical axis
aligned to it, as `dualarm_sim.physics.rendering.CellCamera.read_with_depth(depth)` renders them) and streams
it as a D435 does: colour RGB8 at cell.toml's resolution with the intrinsics of the lens the frames were
rendered through; depth Z16 in units of `DEPTH_UNIT_M` from the depth sensor's own, wider lens, so that
the driver's alignment has work to do (without it, the depth would lie at the wrong pixels). The real
D435's depth origin sits about 15 mm beside its colour sensor's; here both share one centre (the
extrinsics are the identity), which `rs.align` takes as it takes the real one's.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.perception.camera_model import CameraModel
from hardware.camera import DEPTH_UNIT_M, FPS, CameraError, RealSenseCamera, _pyrealsense2

# The depth stream's focal length at 480 rows: what rs-enumerate-devices reports for a D435's depth at
# 640 x 480 (380-390 px, unit to unit; an 87 x 58 deg stereo field of view against colour's 69 x 42).
D435_DEPTH_FOCAL_PX_AT_480 = 383.0
SERIAL = "software-d435"

Frames = Callable[[bool], tuple[np.ndarray, np.ndarray | None]]  # (colour, depth m or None), asked for depth or not


class SoftwareD435:
    """librealsense's software device with a D435's colour and depth streams, fed by `frames`; `lens` is
    the camera the colour frames were rendered through (the intrinsics the device reports, as a real one
    reports its factory calibration)."""

    def __init__(self, frames: Frames, lens: CameraModel):
        rs = self._rs = _pyrealsense2()
        self._frames, self._count = frames, 0
        self._held: tuple[np.ndarray, ...] = ()
        w, h = lens.width, lens.height
        f = lens.focal
        cu, cv = lens.centre
        colour = _intrinsics(rs, w, h, f * lens.aspect, f, cu - 0.5, cv - 0.5)
        fd = D435_DEPTH_FOCAL_PX_AT_480 * h / 480
        depth = _intrinsics(rs, w, h, fd, fd, 0.5 * w - 0.5, 0.5 * h - 0.5)
        self.device = rs.software_device()
        self.device.register_info(rs.camera_info.name, "Intel RealSense D435 (software device)")
        self.device.register_info(rs.camera_info.serial_number, SERIAL)
        self._depth_sensor = self.device.add_sensor("Stereo Module")
        self._colour_sensor = self.device.add_sensor("RGB Camera")
        self._depth_profile = _stream(rs, self._depth_sensor, rs.stream.depth, rs.format.z16, 2, 0, depth)
        self._colour_profile = _stream(rs, self._colour_sensor, rs.stream.color, rs.format.rgb8, 3, 1, colour)
        self._depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNIT_M)
        for option in (rs.option.enable_auto_exposure, rs.option.enable_auto_white_balance):
            self._colour_sensor.add_option(option, rs.option_range(0, 1, 1, 1), True)
        identity = rs.extrinsics()
        identity.rotation, identity.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
        self._depth_profile.register_extrinsics_to(self._colour_profile, identity)
        self.device.create_matcher(rs.matchers.default)
        # Where each depth pixel's ray meets the colour frame (both lenses share a centre: a homography).
        j, i = np.mgrid[0:h, 0:w].astype(np.float32) + np.float32(0.5)
        self._map_u = ((i - 0.5 * w) / fd * f * lens.aspect + cu - 0.5).astype(np.float32)
        self._map_v = ((j - 0.5 * h) / fd * f + cv - 0.5).astype(np.float32)

    def feed(self, depth: bool = True) -> None:
        """Stream the next frame pair: colour as given, depth seen through the depth sensor's lens. `depth`
        False: the reader wants colour alone, and the depth frame is all zeros (librealsense's "no depth"),
        which saves rendering one (half a frame's time in software rendering)."""
        rs = self._rs
        colour, metres = self._frames(depth)
        if depth and metres is None:
            raise CameraError("the software D435's frames came without depth")
        units = np.zeros(self._map_u.shape, np.uint16)
        if metres is not None:
            seen = cv2.remap(
                np.nan_to_num(metres, nan=0.0).astype(np.float32),
                self._map_u,
                self._map_v,
                cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0.0,
            )
            units = np.clip(np.rint(seen / DEPTH_UNIT_M), 0, 65535).astype(np.uint16)
        self._count += 1
        self._held = (np.ascontiguousarray(colour), units)  # alive while librealsense reads them
        for sensor, profile, pixels, bpp in (
            (self._depth_sensor, self._depth_profile, units, 2),
            (self._colour_sensor, self._colour_profile, self._held[0], 3),
        ):
            frame = rs.software_video_frame()
            frame.pixels, frame.bpp, frame.stride = pixels, bpp, bpp * pixels.shape[1]
            frame.timestamp, frame.frame_number = self._count * 1000.0 / FPS, self._count
            frame.domain = rs.timestamp_domain.hardware_clock
            frame.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(frame)


def software_realsense(
    config: CellConfig, frames: Frames, lens: CameraModel, record_to: str | Path | None = None
) -> RealSenseCamera:
    """The RealSense driver on a software D435 fed by `frames` (rendered through `lens`)."""
    d435 = SoftwareD435(frames, lens)  # kept alive by the camera's hold on its feed
    return RealSenseCamera(config, device=d435.device, feed=d435.feed, record_to=record_to)


def _intrinsics(rs: Any, w: int, h: int, fx: float, fy: float, ppx: float, ppy: float) -> Any:
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = w, h, fx, fy, ppx, ppy
    i.model, i.coeffs = rs.distortion.brown_conrady, [0.0] * 5  # a render's pinhole
    return i


def _stream(rs: Any, sensor: Any, kind: Any, fmt: Any, bpp: int, uid: int, intrinsics: Any) -> Any:
    s = rs.video_stream()
    s.type, s.fmt, s.bpp, s.index, s.uid, s.fps = kind, fmt, bpp, 0, uid, FPS
    s.width, s.height, s.intrinsics = intrinsics.width, intrinsics.height, intrinsics
    return sensor.add_video_stream(s, True)
