"""`dualarm doctor`: the bring-up checks of a cell, each a line with what it found and, if it failed, the fix.

In the habits of LeRobot's find-port, find-cameras and calibrate: list what is plugged in (the serial
ports, pyserial's `list_ports`; the cameras, RealSense devices through pyrealsense2 and the OpenCV
devices that open), then check each part the way deploy will use it:

- the serial port exists, and an SSC-32 answers VER on it at the baud rate (when it does not, the other
  rates the board can be set to are tried, so the fix can name the one it answers at);
- each channel of both arms takes a pulse and reports it back (QP): the arm goes to the park pose as
  deploy's start brings it (homed where a servo is off), then every channel is moved NUDGE_US off its
  pulse and back, through the driver's limits (the servo calibration's pulse range and speed limit);
- the camera streams colour and depth at cell.toml's resolution, and the intrinsics it measures with
  (`camera.model`: the device's own where the driver reads them) against cell.toml's pinhole;
- the goal card and each gripper card are seen (`perception.eye.Eye`), each arm holding its gripper,
  level and open, at the clearance height over the point of its reach nearest the camera's axis;
- the servo and camera calibration files load and record this cell's hash (`CellConfig.hash`).

A check that needs a part that failed is skipped, and says which. `diagnose(cell, DoctorSettings(
virtual=True))` runs the same checks on the virtual cell (`hardware.deploy.rig.VirtualRig`: a virtual SSC-32 set
to the baud rate on a pty, and the rendered camera), the goal card laid in view by the rig. There the
nominal calibrations are the truth when the virtual cell is cell.toml's own; on the real cell, or a drawn
virtual one, a calibration not measured on the cell fails.

Here: the listing of ports and cameras, the run in order and its `Report`; the checks are `doctor_checks`'.
"""

from __future__ import annotations

import glob
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.errors import DualarmError
from dualarm_sim.perception.eye import Eye
from hardware.camera import open_camera
from hardware.doctor_checks import (
    Check,
    check_camera,
    check_camera_calibration,
    check_channels,
    check_goal_card,
    check_gripper_card,
    check_intrinsics,
    check_port,
    check_servo_calibration,
    check_ssc32,
    failed,
    skipped,
)
from hardware.errors import HardwareError
from hardware.servo_arms import ServoArms
from hardware.ssc32 import SSC32Config

if TYPE_CHECKING:
    from hardware.deploy.rig import VirtualRig

CHECKS = (
    "serial port",
    "SSC-32",
    "servo calibration",
    "left arm channels",
    "right arm channels",
    "camera",
    "camera intrinsics",
    "camera calibration",
    "goal card",
    "left gripper card",
    "right gripper card",
)
VIRTUAL_GOAL = ((0.0, -0.10), 0.3)  # m, rad: where the rig lays the goal card (in view, clear of block and arms)


class DoctorError(DualarmError):
    """A doctor run that cannot be (flags that contradict each other)."""


@dataclass
class Report:
    """What was plugged in and how each check went; `ok` only when every check passed."""

    ports: list[dict]
    cameras: list[dict]
    checks: list[Check] = field(default_factory=list)
    virtual: bool = False

    @property
    def ok(self) -> bool:
        return len(self.checks) == len(CHECKS) and all(c.passed for c in self.checks)

    def as_dict(self) -> dict:
        return {
            "ok": self.ok,
            "virtual": self.virtual,
            "ports": self.ports,
            "cameras": self.cameras,
            "checks": [asdict(c) for c in self.checks],
            "failed": [c.name for c in self.checks if not c.passed],
        }


@dataclass(frozen=True)
class DoctorSettings:
    """What to check: the real cell (`port`, None: the one USB serial port there is; `camera_spec`, None:
    realsense) or the `virtual` one (`seed`, `preset` / `virtual_cell`, `time_scale` as deploy takes them),
    at `baudrate`, with the calibration files deploy would be given (None: deploy's defaults)."""

    port: str | None = None
    virtual: bool = False
    camera_spec: str | None = None
    baudrate: int = SSC32Config.baudrate
    calibration: str | Path | None = None
    camera_calibration: str | Path | None = None
    seed: int = 0
    time_scale: float = 4.0
    preset: str | None = None
    virtual_cell: CellConfig | None = None

    def __post_init__(self) -> None:
        if self.virtual and self.port is not None:
            raise DoctorError("give either --port (the real cell) or --virtual, not both")
        if self.virtual and self.camera_spec is not None:
            raise DoctorError("--camera names the real cell's camera; the virtual cell's is its rendered one")
        if not self.virtual and (self.preset is not None or self.virtual_cell is not None):
            raise DoctorError("--preset and --virtual-cell draw the virtual cell: they need --virtual")


# -- what is plugged in ----------------------------------------------------------------------------


def serial_ports() -> list[dict]:
    """The serial ports pyserial finds: device, description, and whether it is a USB one (an SSC-32's is)."""
    from serial.tools import list_ports

    return [
        {"device": p.device, "description": p.description, "usb": p.vid is not None}
        for p in sorted(list_ports.comports(), key=lambda p: p.device)
    ]


def cameras() -> list[dict]:
    """The cameras there are: RealSense devices (through pyrealsense2, when installed), then OpenCV devices
    that open (on Linux each /dev/videoN; elsewhere the indices 0..9)."""
    found = []
    try:
        import pyrealsense2 as rs
    except ImportError:
        rs = None
    if rs is not None:
        try:
            for device in rs.context().query_devices():
                serial = device.get_info(rs.camera_info.serial_number)
                found.append({"spec": f"realsense:{serial}", "name": device.get_info(rs.camera_info.name)})
        except RuntimeError:  # librealsense without its USB back end (no libusb): no RealSense to list
            pass
    import cv2

    if sys.platform.startswith("linux"):
        nodes = (p.removeprefix("/dev/video") for p in glob.glob("/dev/video*"))
        indices = sorted(int(n) for n in nodes if n.isdigit())
    else:
        indices = list(range(10))
    for index in indices:
        capture = cv2.VideoCapture(index)
        if capture.isOpened():
            found.append({"spec": f"opencv:{index}", "name": capture.getBackendName()})
        capture.release()
    return found


# -- the run ---------------------------------------------------------------------------------------


def diagnose(cell: CellConfig, settings: DoctorSettings, on_check: Callable[[Check], None] | None = None) -> Report:
    """Every check of CHECKS in order, on the real cell or the virtual one; `on_check` after each."""
    report = Report(serial_ports(), cameras(), virtual=settings.virtual)

    def add(check: Check) -> None:
        report.checks.append(check)
        if on_check is not None:
            on_check(check)

    if not settings.virtual:
        spec = settings.camera_spec or "realsense"
        _run(cell, settings, settings.port, lambda: open_camera(spec, cell), time.sleep, {}, True, report, add)
        return report
    from hardware.deploy.rig import VIRTUAL_REPLY_TIMEOUT_S

    with virtual_rig(cell, settings) as rig:
        report.ports.append({"device": rig.port, "description": "the virtual SSC-32 (a pty)", "usb": False})
        report.cameras.append({"spec": "virtual", "name": "the virtual cell's rendered top camera"})
        options = {"reply_timeout": VIRTUAL_REPLY_TIMEOUT_S}  # the virtual board answers late on a loaded host
        _run(cell, settings, rig.port, lambda: nullcontext(rig.camera), rig.pause, options, rig.differs, report, add)
    return report


@contextmanager
def virtual_rig(cell: CellConfig, settings: DoctorSettings) -> Iterator[VirtualRig]:
    """The virtual cell deploy would run on, its SSC-32 set to the baud rate, the goal card laid in view."""
    from hardware.deploy.rig import VirtualRig
    from hardware.deploy.settings import DeploySettings

    truth = DeploySettings(
        virtual=True, seed=settings.seed, preset=settings.preset, virtual_cell=settings.virtual_cell
    ).truth()
    with VirtualRig(
        cell, time_scale=settings.time_scale, seed=settings.seed, truth=truth, baudrate=settings.baudrate
    ) as rig:
        rig.place_goal(np.array(VIRTUAL_GOAL[0]), VIRTUAL_GOAL[1])
        yield rig


def _run(
    cell: CellConfig,
    settings: DoctorSettings,
    port: str | None,
    camera: Callable[[], Any],
    pause: Callable[[float], None],
    options: dict,
    measured: bool,
    report: Report,
    add: Callable[[Check], None],
) -> None:
    """The checks on one cell: `camera()` opens its camera (a context manager); `measured`: whether the cell
    needs calibrations measured on it (not cell.toml's own virtual cell)."""
    port_check, port = check_port(port, report.ports)
    add(port_check)
    ssc32 = check_ssc32(port, settings.baudrate, **options) if port is not None else skipped("SSC-32", "a serial port")
    add(ssc32)
    servo_file, calibration = check_servo_calibration(cell, settings.calibration, not measured)
    add(servo_file)
    with ExitStack() as stack:
        arms, lost = None, ""
        if ssc32.passed and calibration is not None:
            assert port is not None  # the SSC-32 answered on it
            arms = ServoArms(cell, port, calibration, baudrate=settings.baudrate, **options)
            try:
                arms.connect()
                stack.callback(arms.disconnect)
            except HardwareError as exc:
                arms = None
                lost = str(exc)
        channels = []
        for arm in range(len(ARMS)):
            if arms is not None:
                channels.append(check_channels(arms, arm, pause))
            elif ssc32.passed and calibration is not None:
                channels.append(failed(f"{ARMS[arm]} arm channels", lost, "check the SSC-32's line and power"))
            else:
                channels.append(skipped(f"{ARMS[arm]} arm channels", "the SSC-32 and a servo calibration of this cell"))
            add(channels[-1])
        try:
            opened = stack.enter_context(camera())
            streams = check_camera(opened, cell)
        except HardwareError as exc:
            opened, streams = None, failed("camera", str(exc), "plug in the camera, or give --camera one listed")
        add(streams)
        camera_file, fitted = check_camera_calibration(cell, settings.camera_calibration, not measured)
        if opened is None:
            add(skipped("camera intrinsics", "a camera"))
            add(camera_file)
            for name in CHECKS[-3:]:
                add(skipped(name, "a camera"))
            return
        add(check_intrinsics(opened.model, cell, fitted is not None))
        add(camera_file)
        eye = Eye(opened, cell, fitted)
        add(check_goal_card(eye))
        for arm in range(len(ARMS)):
            name = f"{ARMS[arm]} gripper card"
            if arms is None or not channels[arm].passed:
                add(skipped(name, f"the {ARMS[arm]} arm's channels"))
            elif not streams.passed:
                add(skipped(name, "a camera streaming colour and depth"))
            else:
                add(check_gripper_card(eye, arms, arm, pause))
