"""Frames of the table from above: a RealSense D435 (live, or a recording of one), or any OpenCV capture
device (the virtual cell's rendered camera is `hardware.virtual_cell.VirtualCamera`; the same frames
through librealsense, a software D435, `hardware.software_d435`).

Every camera gives `read() -> (height, width, 3) uint8 RGB`, `read_with_depth() -> (RGB, depth in metres
along the optical axis aligned to the colour frame, or None for a camera without depth)`, `has_depth` and
`close()`, and carries the `CameraModel` vision measures through: the lens the RealSense reports, or
else the pinhole of cell.toml [camera] (vertical field of view, width, height; square pixels, the
principal point at the image centre), placed at `camera.position`, looking straight
down with image right = world +x and image up = world +y (the MuJoCo cell's
`top` camera, `dualarm_sim.physics.cell_scene.build_cell`).

Pixel coordinates are continuous: pixel (column i, row j) covers
[i, i + 1) x [j, j + 1), so its centre is (i + 0.5, j + 0.5).

pyrealsense2 is the `camera` extra (`make` installs it; it needs the system's libusb-1.0); without it,
or without a camera on the USB bus, `RealSenseCamera` is a clear `CameraError`. An OpenCV camera has
no depth: what needs a gripper sighting (`deploy --closed-loop`, `--self-calibrate`) refuses it at start.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Self

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.perception.camera_model import CameraModel
from hardware.errors import HardwareError
from hardware.playback import Playback

WARMUP_FRAMES = 30  # a RealSense's auto exposure and white balance settle over its first second
STALE_FRAMES = 2  # frames a capture device may hold from before the arms moved
FPS = 30
# A tenth of a millimetre per depth unit (the D435's default is 1 mm): a table camera sees less than the
# 6.5 m this leaves a 16-bit frame, and a 1 mm unit would round the gripper card's height by up to 0.5 mm.
DEPTH_UNIT_M = 1e-4


class CameraError(HardwareError):
    """No camera, no driver for it, or no frame from it."""


class RecordingEndedError(CameraError):
    """A recording (--camera bag:FILE) played to its end."""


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
    """Colour and depth of an Intel RealSense (a D435 above the table) through librealsense's pipeline: the
    depth aligned to the colour frame (`rs.align`), in metres by the depth sensor's own scale, vision
    measuring through the lens the colour stream reports (its intrinsics and distortion) at cell.toml's
    camera position. On a live camera, auto exposure and white balance are locked after the warm-up, so
    that the frames of one look agree.

    Where the frames come from: the camera on the USB bus (`serial`, or the first one), a recording
    (`bag`: a file `record_to` wrote, played frame by frame), or a `device` already made, such as a
    software device (`hardware.software_d435`) whose `feed(depth)` pushes the next frame pair before each wait.
    `record_to`: also write every frame the pipeline streams to that file (.db3, rosbag2)."""

    has_depth = True

    def __init__(
        self,
        config: CellConfig,
        serial: str | None = None,
        timeout: float = 2.0,
        *,
        bag: str | Path | None = None,
        device: Any = None,
        feed: Callable[[bool], None] | None = None,
        record_to: str | Path | None = None,
    ):
        rs = _pyrealsense2()
        self._rs, self._feed, self._bag = rs, feed, bag
        self._playback: Playback | None = None
        self._timeout_ms = int(1000 * timeout)
        if bag is not None:
            self._open_recording(config, Path(bag))
            return
        live = device is None
        # A live camera streams on: frames queued before the arms stopped are dropped. A software device gives
        # each frame when asked, and a live camera's auto exposure needs its first second.
        self._stale, warmup = (STALE_FRAMES, WARMUP_FRAMES) if live else (0, 0)
        width, height = int(config.camera.width), int(config.camera.height)
        what = f"{width} x {height} colour and depth at {FPS} fps"
        if live and len(rs.context().query_devices()) == 0:
            raise CameraError(
                "no RealSense camera is attached (check the USB 3 cable; "
                "`rs-enumerate-devices` lists what the library sees)"
            )
        try:
            cfg = rs.config()
            self._pipeline = rs.pipeline()
            if device is not None:
                self._pipeline.set_device(device)
            elif serial is not None:
                cfg.enable_device(serial)
            if record_to is not None:
                cfg.enable_record_to_file(str(record_to))
            cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, FPS)
            cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, FPS)
            profile = self._pipeline.start(cfg)
        except RuntimeError as exc:  # what pyrealsense2 raises for a busy, missing or unsupported stream
            raise CameraError(f"the RealSense camera cannot stream {what}: {exc}") from None
        try:
            opened = profile.get_device()
            colour, depth = (_sensor_of(opened, s) for s in (rs.stream.color, rs.stream.depth))
            _set_if_writable(depth, rs.option.depth_units, DEPTH_UNIT_M)
            self.depth_scale = _depth_scale(rs, depth)
            self.model = _colour_model(rs, profile.get_stream(rs.stream.color), config)
            self._align = rs.align(rs.stream.color)
            for _ in range(warmup):
                self._pipeline.wait_for_frames(self._timeout_ms)
            for option in (rs.option.enable_auto_exposure, rs.option.enable_auto_white_balance):
                _set_if_writable(colour, option, 0.0)  # locked where the warm-up left them
        except (RuntimeError, CameraError) as exc:
            self.close()
            raise exc if isinstance(exc, CameraError) else CameraError(f"the RealSense camera: {exc}") from None

    def _open_recording(self, config: CellConfig, bag: Path) -> None:
        """Play `bag` through `Playback` rather than the pipeline, which drops a slow reader's frame sets."""
        if not bag.is_file():
            raise CameraError(f"--camera bag:{bag}: no such recording")
        try:
            self._playback = Playback(self._rs, bag, self._timeout_ms / 1000)
            self.depth_scale = _depth_scale(self._rs, self._playback.depth_sensor)
            self.model = _colour_model(self._rs, self._playback.colour_profile, config)
        except (RuntimeError, CameraError) as exc:  # PlaybackError is a RuntimeError
            self.close()
            raise CameraError(f"the recording {bag} cannot be played: {exc}") from None
        self._align = self._rs.align(self._rs.stream.color)

    def read(self) -> np.ndarray:
        colour = self._frame_set(depth=False).get_color_frame()  # aligning to colour leaves it as it is
        if not colour:
            raise CameraError("the RealSense camera sent a frame set without a colour frame")
        return np.asanyarray(colour.get_data()).copy()

    def read_with_depth(self) -> tuple[np.ndarray, np.ndarray]:
        """The colour frame and the depth frame aligned to it (m along the optical axis; NaN: no depth there)."""
        aligned = self._align.process(self._frame_set(depth=True))
        colour, depth_frame = aligned.get_color_frame(), aligned.get_depth_frame()
        if not colour or not depth_frame:
            raise CameraError("the RealSense camera sent a frame set without a colour or a depth frame")
        metres = np.asanyarray(depth_frame.get_data()).astype(np.float32) * np.float32(self.depth_scale)
        metres[metres == 0] = np.nan  # librealsense's 0: no depth measured at that pixel
        return np.asanyarray(colour.get_data()).copy(), metres

    def _frame_set(self, depth: bool) -> Any:
        """The next frame set, past the stale ones a live camera queued; `depth`: whether its depth is read."""
        try:
            if self._playback is not None:
                frames = self._playback.next_frames()
                if frames is None:
                    raise RecordingEndedError(f"the recording {self._bag} has no more frames")
                return frames
            for _ in range(self._stale + 1):
                if self._feed is not None:
                    self._feed(depth)  # a software device renders depth only where it is read
                frames = self._pipeline.wait_for_frames(self._timeout_ms)
            return frames
        except RuntimeError as exc:
            source = f"the recording {self._bag}" if self._bag is not None else "the RealSense camera"
            raise CameraError(f"no frame from {source} within {self._timeout_ms} ms: {exc}") from None

    def close(self) -> None:
        if self._playback is not None:
            self._playback.close()
        try:
            self._pipeline.stop()
        except (RuntimeError, AttributeError):  # never started, or already stopped
            pass


def _pyrealsense2() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise CameraError(
            "the RealSense camera needs pyrealsense2, which is not installed: "
            "pip install 'dualarm[camera]' (or use --camera opencv:N for another camera)"
            + (f"; it needs the system's libusb-1.0 too ({exc})" if "libusb" in str(exc) else "")
        ) from None
    return rs


def _sensor_of(device: Any, stream: Any) -> Any:
    """The device's sensor that streams `stream` (a software device's sensors have no colour/depth class)."""
    for sensor in device.query_sensors():
        if any(p.stream_type() == stream for p in sensor.get_stream_profiles()):
            return sensor
    raise CameraError(f"the RealSense device has no {stream} sensor")


def _set_if_writable(sensor: Any, option: Any, value: float) -> None:
    if sensor.supports(option) and not sensor.is_option_read_only(option):
        sensor.set_option(option, value)


def _depth_scale(rs: Any, depth: Any) -> float:
    """Metres per unit of the z16 frame; a recording's sensors keep the depth sensor's option, not its class."""
    if depth.is_depth_sensor():
        return float(depth.as_depth_sensor().get_depth_scale())
    return float(depth.get_option(rs.option.depth_units))


def _colour_model(rs: Any, colour: Any, config: CellConfig) -> CameraModel:
    """The camera model of the colour stream's (`colour`, its profile) own intrinsics, at cell.toml's camera
    position."""
    i = colour.as_video_stream_profile().get_intrinsics()
    coeffs = tuple(float(k) for k in i.coeffs)
    if any(coeffs) and i.model not in (rs.distortion.brown_conrady, rs.distortion.none):
        # The model applies OpenCV's Brown-Conrady; another model's coefficients would be misread.
        raise CameraError(
            f"the colour stream reports {i.model} distortion {coeffs}, which the camera model does not apply: "
            "calibrate the lens (cv2.calibrateCamera on a chessboard at cell.toml's resolution) and write it "
            "to the camera with Intel's calibration tools as Brown-Conrady"
        )
    return CameraModel.from_intrinsics(
        i.width,
        i.height,
        i.fx,
        i.fy,
        i.ppx,
        i.ppy,
        coeffs if i.model == rs.distortion.brown_conrady else (),
        np.asarray(config.camera.position, dtype=float),
    )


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


CAMERA_SPECS = "'realsense', 'realsense:SERIAL', 'bag:FILE' (a RealSense recording), 'opencv:N' or 'opencv:PATH'"


def open_camera(spec: str, config: CellConfig, record_to: str | Path | None = None) -> Camera:
    """--camera: one of CAMERA_SPECS; `record_to`: a RealSense camera also writes what it streams there."""
    kind, _, arg = spec.partition(":")
    if record_to is not None and kind != "realsense":
        raise CameraError(f"--camera {spec!r}: only a RealSense camera records its frames (--camera-record)")
    if kind == "realsense":
        return RealSenseCamera(config, serial=arg or None, record_to=record_to)
    if kind == "bag" and arg:
        return RealSenseCamera(config, bag=arg)
    if kind == "opencv":
        return OpenCVCamera(config, int(arg) if arg.isdigit() else (arg or 0))
    raise CameraError(f"--camera {spec!r}: expected {CAMERA_SPECS}")
