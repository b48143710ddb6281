"""Frames of the table from above: a RealSense D435 or any OpenCV capture device (the virtual cell's
rendered camera is `hardware.virtual_cell.VirtualCamera`).

Every camera gives `read() -> (height, width, 3) uint8 RGB`, `read_with_depth() -> (RGB, depth in metres
along the optical axis aligned to the colour frame, or None for a camera without depth)`, `has_depth` and
`close()`, and carries the `CameraModel` vision measures through: the pinhole of cell.toml
[camera] (vertical field of view, width, height; square pixels, the principal
point at the image centre) placed at `camera.position`, looking straight
down with image right = world +x and image up = world +y (the MuJoCo cell's
`top` camera, `dualarm_sim.physics.cell_scene.build_cell`).

Pixel coordinates are continuous: pixel (column i, row j) covers
[i, i + 1) x [j, j + 1), so its centre is (i + 0.5, j + 0.5).

pyrealsense2 is optional (`pip install 'dualarm[camera]'`); without it, or
without a camera on the USB bus, `RealSenseCamera` is a clear `CameraError`.
"""

from __future__ import annotations

from typing import Self

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.perception.camera_model import CameraModel
from hardware.errors import HardwareError

WARMUP_FRAMES = 5  # a RealSense's auto exposure settles over its first frames
STALE_FRAMES = 2  # frames a capture device may hold from before the arms moved


class CameraError(HardwareError):
    """No camera, no driver for it, or no frame from it."""


class Camera:
    """A source of RGB frames; `model` is what vision measures with."""

    model: CameraModel
    has_depth: bool = False  # whether read_with_depth gives a depth frame (the gripper sighting needs one)

    def read(self) -> np.ndarray:
        raise NotImplementedError

    def read_with_depth(self) -> tuple[np.ndarray, np.ndarray | None]:
        return self.read(), None

    def close(self) -> None:
        pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RealSenseCamera(Camera):
    """The colour stream of an Intel RealSense (a D435 above the table) through pyrealsense2."""

    def __init__(self, config: CellConfig, serial: str | None = None, timeout: float = 2.0):
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise CameraError(
                "the RealSense camera needs pyrealsense2, which is not installed: "
                "pip install 'dualarm[camera]' (or use --camera opencv:N for another camera)"
            ) from None
        self.model = CameraModel.from_config(config)
        self._timeout_ms = int(1000 * timeout)
        try:
            devices = rs.context().query_devices()
            if len(devices) == 0:
                raise CameraError(
                    "no RealSense camera is attached (check the USB 3 cable; "
                    "`rs-enumerate-devices` lists what the library sees)"
                )
            cfg = rs.config()
            if serial is not None:
                cfg.enable_device(serial)
            cfg.enable_stream(rs.stream.color, self.model.width, self.model.height, rs.format.rgb8, 30)
            self._pipeline = rs.pipeline()
            self._pipeline.start(cfg)
            for _ in range(WARMUP_FRAMES):
                self._pipeline.wait_for_frames(self._timeout_ms)
        except RuntimeError as exc:  # what pyrealsense2 raises for a busy, missing or unsupported stream
            raise CameraError(
                f"the RealSense camera cannot stream {self.model.width} x {self.model.height} RGB at 30 fps: {exc}"
            ) from None

    def read(self) -> np.ndarray:
        try:
            for _ in range(STALE_FRAMES):
                self._pipeline.wait_for_frames(self._timeout_ms)
            frame = self._pipeline.wait_for_frames(self._timeout_ms).get_color_frame()
            if not frame:
                raise CameraError("the RealSense camera sent a frame set without a colour frame")
            return np.asanyarray(frame.get_data()).copy()
        except RuntimeError as exc:
            raise CameraError(f"no frame from the RealSense camera within {self._timeout_ms} ms: {exc}") from None

    def close(self) -> None:
        try:
            self._pipeline.stop()
        except RuntimeError:
            pass


class OpenCVCamera(Camera):
    """Any camera OpenCV can open (a device index such as 0, or a path such as /dev/video2)."""

    def __init__(self, config: CellConfig, device: int | str = 0):
        import cv2

        self.model = CameraModel.from_config(config)
        self._cv2, self.device = cv2, device
        self._capture = cv2.VideoCapture(device)
        if not self._capture.isOpened():
            raise CameraError(f"no camera at OpenCV device {device!r} (is it plugged in, and not in use?)")
        self._capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.model.width)
        self._capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.model.height)

    def read(self) -> np.ndarray:
        for _ in range(STALE_FRAMES):
            self._capture.grab()
        ok, frame = self._capture.read()
        if not ok or frame is None:
            raise CameraError(f"OpenCV device {self.device!r} gave no frame (unplugged?)")
        if frame.shape[:2] != (self.model.height, self.model.width):
            raise CameraError(
                f"OpenCV device {self.device!r} gives {frame.shape[1]} x {frame.shape[0]} frames, "
                f"but cell.toml [camera] is {self.model.width} x {self.model.height}: the intrinsics "
                f"would not fit"
            )
        return self._cv2.cvtColor(frame, self._cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self._capture.release()


def open_camera(spec: str, config: CellConfig) -> Camera:
    """--camera: 'realsense', 'realsense:SERIAL', 'opencv:N' (a device index) or 'opencv:PATH'."""
    kind, _, arg = spec.partition(":")
    if kind == "realsense":
        return RealSenseCamera(config, serial=arg or None)
    if kind == "opencv":
        return OpenCVCamera(config, int(arg) if arg.isdigit() else (arg or 0))
    raise CameraError(f"--camera {spec!r}: expected 'realsense', 'realsense:SERIAL', 'opencv:N' or 'opencv:PATH'")
