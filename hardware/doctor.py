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
"""

from __future__ import annotations

import glob
import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_sim.arguments import SSC32_BAUD_RATES
from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.errors import ConfigError, DualarmError
from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.eye import Eye
from dualarm_sim.task import moves
from hardware.calibration import SERVOS, Calibration, load_calibration
from hardware.camera import Camera, CameraError, open_camera
from hardware.camera_calibration import load_camera_calibration, read_camera_calibration
from hardware.errors import (
    HardwareError,
    NoReplyError,
    PortBusyError,
    PortNotFoundError,
    PulseLimitError,
    ReplyError,
)
from hardware.real_cell import SETTLE
from hardware.servo_arms import ServoArms
from hardware.ssc32 import QP_RESOLUTION_US, SSC32, SSC32Config

if TYPE_CHECKING:
    from hardware.deploy.rig import VirtualRig

PASS, FAIL, SKIP = "pass", "fail", "skip"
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
# us each channel is moved off its pulse and back: 3 QP steps (10 us each) apart, so a channel that kept its
# old pulse cannot read as the new one; about 2.7 deg on a 637 us/rad hobby servo.
NUDGE_US = 30
# A focal length 1 % off scales every position measured on the table by 1 %: 2.5 mm at the edge of M'
# (about 0.25 m off the optical axis), a quarter of the 10 mm grid.
FOCAL_TOLERANCE = 0.01
# A principal point d px off the centre moves every position by d Z / f: 1.2 mm per px at 0.75 m and 625 px.
CENTRE_TOLERANCE_PX = 2.0
# The D435's depth has an invalid band at its left edge (a tenth of the frame or so); with less than half the
# frame measured the emitter is off, the view covered or the table outside the depth range.
MIN_DEPTH_SHARE = 0.5
VIRTUAL_GOAL = ((0.0, -0.10), 0.3)  # m, rad: where the rig lays the goal card (in view, clear of block and arms)
MEASURE_SERVOS = "measure this cell's servos: dualarm calibrate --port DEV, then give --calibration calibration.toml"
MEASURE_CAMERA = (
    "measure the camera's mount: dualarm calibrate-camera --camera SPEC, then give --camera-calibration camera.toml"
)


class DoctorError(DualarmError):
    """A doctor run that cannot be (flags that contradict each other)."""


@dataclass(frozen=True)
class Check:
    """One line of the checklist: its name, pass / fail / skip, what it found, and the fix when it failed."""

    name: str
    status: str
    found: str
    fix: str = ""

    @property
    def passed(self) -> bool:
        return self.status == PASS


def passed(name: str, found: str) -> Check:
    return Check(name, PASS, found)


def failed(name: str, found: str, fix: str) -> Check:
    return Check(name, FAIL, found, fix)


def skipped(name: str, needs: str) -> Check:
    """A check not made: the part it needs failed (that line says the fix)."""
    return Check(name, SKIP, f"not checked: it needs {needs}")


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


# -- the serial line and the SSC-32 ----------------------------------------------------------------


def check_port(port: str | None, ports: list[dict]) -> tuple[Check, str | None]:
    """The port to talk to: --port if it exists, else the one USB serial port there is."""
    name, listed = "serial port", ", ".join(p["device"] for p in ports) or "none"
    if port is None:
        usb = [p for p in ports if p["usb"]]
        if len(usb) == 1:
            only = usb[0]
            return passed(name, f"{only['device']} ({only['description']}), the one USB serial port"), only["device"]
        if not usb:
            return failed(
                name,
                f"no USB serial port (ports: {listed})",
                "plug in the SSC-32's USB cable and power it (`ls /dev/ttyUSB* /dev/ttyACM*` shows its port), "
                "or give --port DEV",
            ), None
        return failed(
            name,
            f"{len(usb)} USB serial ports: {', '.join(p['device'] for p in usb)}",
            "give --port DEV (unplug the SSC-32 and run doctor again: the port that went is its)",
        ), None
    if not os.path.exists(port):
        return failed(
            name,
            f"no device at {port} (ports: {listed})",
            "plug in the SSC-32's USB cable and power it, or give --port one of the ports listed",
        ), None
    described = next((f" ({p['description']})" for p in ports if p["device"] == port), "")
    return passed(name, f"{port}{described}"), port


def check_ssc32(port: str, baudrate: int, **options: Any) -> Check:
    """An SSC-32 answers VER on `port` at `baudrate` (`options` for SSC32Config: reply_timeout, retries)."""
    name = "SSC-32"
    try:
        return passed(name, f"{_firmware(port, baudrate, **options)} at {baudrate} baud on {port}")
    except PortNotFoundError as exc:
        return failed(name, str(exc), "plug in the SSC-32's USB cable, or give --port its port")
    except PortBusyError as exc:
        return failed(name, str(exc), "close the program that holds the port, or join the 'dialout' group")
    except ReplyError as exc:
        heard = "no answer" if isinstance(exc, NoReplyError) else "a garbled answer"
        reply = exc
    except HardwareError as exc:  # it answered, but as another device, or the port failed
        return failed(name, str(exc), "give --port the SSC-32's port")
    for other in SSC32_BAUD_RATES:
        if other == baudrate:
            continue
        try:
            firmware = _firmware(port, other, **{**options, "retries": 0})
        except HardwareError:
            continue
        return failed(
            name,
            f"{heard} at {baudrate} baud; {firmware} answers at {other} baud",
            f"give --baud {other}, or set the board to {baudrate} baud (its baud button; SSC-32U user guide, 'Baud')",
        )
    return failed(
        name,
        f"{reply}; no answer at any of {', '.join(map(str, SSC32_BAUD_RATES))} baud",
        "power the SSC-32's logic (its LED lights), check the USB cable, and that --port is the SSC-32's",
    )


def _firmware(port: str, baudrate: int, **options: Any) -> str:
    with SSC32(SSC32Config(port=port, limits={}, baudrate=baudrate, **options)) as driver:
        assert driver.firmware is not None  # read at connect
        return driver.firmware


def check_channels(arms: ServoArms, arm: int, pause: Callable[[float], None] = time.sleep) -> Check:
    """Each channel of `arm` takes a pulse and reports it back (QP): the arm parked (`park`; homed pulses read
    back), then every channel NUDGE_US off its pulse and back, each move within the driver's limits."""
    name, driver = f"{ARMS[arm]} arm channels", arms.driver
    channels = arms.calibration.channels[arm]
    names = {ch: f"{ARMS[arm]} {servo}" for ch, servo in zip(channels, SERVOS, strict=True)}
    try:
        homed = park(arms, arm, pause)
        if homed is not None:
            wrong = _misreported(driver, homed, names)
            if wrong:
                return failed(name, wrong, _CHANNEL_FIX)
        start = {ch: driver.position(ch) or 0 for ch in channels}
        limits = driver.config.limits
        nudged = {
            ch: p + NUDGE_US if p + NUDGE_US <= limits[ch].pulse_max_us else p - NUDGE_US for ch, p in start.items()
        }
        for targets in (nudged, start):
            driver.move(targets)
            driver.wait()
            wrong = _misreported(driver, targets, names)
            if wrong:
                return failed(name, wrong, _CHANNEL_FIX)
    except HardwareError as exc:
        return failed(name, str(exc), "check the SSC-32's line (cable, baud) and power, then run doctor again")
    shown = ", ".join(map(str, channels))
    return passed(name, f"channels {shown} ({SERVOS[0]} .. {SERVOS[-1]}): each took a pulse and reported it back")


def park(arms: ServoArms, arm: int, pause: Callable[[float], None] = time.sleep) -> dict[int, int] | None:
    """`arm` to the park pose, gripper open, as deploy's start brings it: within the speed limits, or, where a
    servo is off (its position unknown), homed at the servos' own speed; the pulses homed (None: moved)."""
    q, opened = moves.park_pose(arms.config, arm), arms.config.arm.gripper_opening
    if all(arms.driver.position(ch) is not None for ch in arms.calibration.channels[arm]):
        arms.write(arm, q, opened)
        arms.wait()
        return None
    sent = arms.home(arm, q, opened).pulses
    pause(SETTLE)  # the SSC-32 reports a home done at once; the servos take their own time
    return sent


_CHANNEL_FIX = (
    "a channel that reads 0 lost its pulses (a board that resets when the servos draw current: power its logic "
    "apart from the servos); one that keeps its old pulse is a dead output: plug the servo into a free channel "
    "and write it in cell.toml [servos.channels]"
)


def _misreported(driver: SSC32, sent: dict[int, int], names: dict[int, str]) -> str:
    """What QP reports for channels it does not report as `sent` ('' when every one does)."""
    reported = driver.query_pulses(sorted(sent))
    return "; ".join(
        f"channel {ch} ({names[ch]}) was sent {sent[ch]} us and reports {reported[ch] or 'no pulse'}"
        + (" us" if reported[ch] else "")
        for ch in sorted(sent)
        if abs(reported[ch] - sent[ch]) >= QP_RESOLUTION_US  # QP reads in 10 us steps
    )


# -- the camera ------------------------------------------------------------------------------------


_CAMERA_FIX = "check the camera's USB cable (a D435 wants a USB 3 port), then run doctor again"


def check_camera(camera: Camera, cell: CellConfig) -> Check:
    """Colour and depth frames at cell.toml's resolution, the depth aligned to the colour and mostly measured."""
    name, (w, h) = "camera", (cell.camera.width, cell.camera.height)
    try:
        rgb, depth = camera.read_with_depth()
    except HardwareError as exc:
        return failed(name, str(exc), _CAMERA_FIX)
    if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
        return failed(
            name,
            f"colour frames of {rgb.shape[1]} x {rgb.shape[0]} ({rgb.dtype}); cell.toml [camera] is {w} x {h}",
            "set cell.toml [camera] width and height to a mode the camera streams (the D435: 640 x 480)",
        )
    if depth is None:
        return failed(
            name,
            f"colour {w} x {h}, no depth ({type(camera).__name__})",
            "use a depth camera (--camera realsense, a D435): the gripper cards are measured in depth",
        )
    if depth.shape != (h, w):
        return failed(
            name,
            f"depth frames of {depth.shape[1]} x {depth.shape[0]}, colour {w} x {h}",
            "align the depth to the colour frame (rs.align to the colour stream)",
        )
    measured = np.isfinite(depth) & (depth > 0)
    share = float(measured.mean())
    if share < MIN_DEPTH_SHARE:
        return failed(
            name,
            f"depth at {100 * share:.0f} % of the frame's pixels",
            "uncover the camera, turn its IR emitter on, and hang it 0.3 to 3 m over the table",
        )
    centre = depth[h // 2 - 4 : h // 2 + 4, w // 2 - 4 : w // 2 + 4]
    at_centre = float(np.median(centre[np.isfinite(centre) & (centre > 0)])) if measured.any() else math.nan
    return passed(
        name,
        f"colour and depth {w} x {h}, depth at {100 * share:.0f} % of the pixels, {at_centre:.3f} m at the centre "
        f"(cell.toml: the camera {cell.camera.position[2]:.3f} m up)",
    )


def check_intrinsics(model: CameraModel, cell: CellConfig, calibrated: bool) -> Check:
    """The intrinsics the camera measures with against cell.toml's pinhole: focal length and principal point (px).

    A principal point off the centre is taken in by a camera calibration (`calibrated`): for a camera
    looking straight down at a plane it is a shift of the camera's fitted position."""
    name, nominal = "camera intrinsics", CameraModel.from_config(cell)
    df = model.focal / nominal.focal - 1.0
    dc = np.asarray(model.centre) - nominal.centre
    found = (
        f"focal length {model.focal:.1f} px against cell.toml's {nominal.focal:.1f} px ({100 * df:+.2f} %); "
        f"principal point ({dc[0]:+.1f}, {dc[1]:+.1f}) px off the image centre"
    )
    if abs(df) > FOCAL_TOLERANCE:
        return failed(
            name,
            found,
            f"set cell.toml [camera] fovy_deg = {math.degrees(model.fovy):.2f} (the camera's own field), so the "
            f"simulator renders what the camera sees",
        )
    if not calibrated and float(np.abs(dc).max()) > CENTRE_TOLERANCE_PX:
        return failed(name, found, MEASURE_CAMERA + " (the fitted mount takes the shift in)")
    return passed(name, found)


# -- the calibration files -------------------------------------------------------------------------


def check_servo_calibration(
    cell: CellConfig, path: str | Path | None, nominal_is_true: bool
) -> tuple[Check, Calibration | None]:
    """The servo calibration deploy would use loads and was made for this cell; the calibration to move with
    (None where it is not this cell's: the arms are not moved through another cell's limits)."""
    name = "servo calibration"
    try:
        calibration = load_calibration(cell, path)
    except ConfigError as exc:
        return failed(name, str(exc), MEASURE_SERVOS), None
    if path is None:
        if not nominal_is_true:
            return failed(name, f"the nominal map ({calibration.source}): not measured on this cell", MEASURE_SERVOS), (
                calibration
            )
    return _hash_check(name, calibration.source, calibration.cell_hash, cell, MEASURE_SERVOS), (
        calibration if calibration.cell_hash == cell.hash else None
    )


def check_camera_calibration(
    cell: CellConfig, path: str | Path | None, nominal_is_true: bool
) -> tuple[Check, CameraModel | None]:
    """The camera calibration deploy would use loads and was made for this cell; the model it gives (None:
    cell.toml's camera, or a file that is not this cell's)."""
    name = "camera calibration"
    if path is None:
        found = "none given: vision measures through cell.toml [camera]'s mount"
        if nominal_is_true:
            return passed(name, found + ", the virtual camera's own"), None
        return failed(name, found + ", not measured on this cell", MEASURE_CAMERA), None
    try:
        recorded = read_camera_calibration(path).cell_hash
        model = load_camera_calibration(path, cell)
    except ConfigError as exc:
        return failed(name, str(exc), MEASURE_CAMERA), None
    check = _hash_check(name, str(path), recorded, cell, MEASURE_CAMERA)
    return check, model if check.passed else None


def _hash_check(name: str, source: str, recorded: str, cell: CellConfig, fix: str) -> Check:
    if not recorded:
        return failed(name, f"{source} records no cell hash (written before files recorded it)", fix)
    if recorded != cell.hash:
        return failed(name, f"{source} was made for cell {recorded}; this cell ({cell.source}) is {cell.hash}", fix)
    return passed(name, f"{source}, made for this cell ({cell.hash})")


# -- the cards -------------------------------------------------------------------------------------


def check_goal_card(eye: Eye) -> Check:
    name = "goal card"
    try:
        xy, yaw = eye.goal()
    except CameraError as exc:
        return failed(name, str(exc), _CAMERA_FIX)
    except VisionError as exc:
        return failed(
            name,
            f"not in view: {exc}",
            "lay the goal card (ArUco id 0, printed at true size: `dualarm markers`) flat on the table in the "
            "camera's view, the arms clear of it",
        )
    return passed(name, f"at ({_mm(xy)}) mm, {math.degrees(yaw):.1f} deg")


def check_gripper_card(eye: Eye, arms: ServoArms, arm: int, pause: Callable[[float], None] = time.sleep) -> Check:
    """The arm's gripper card is seen with the gripper held up to the camera (`show_pose`), the arm parked
    before and after."""
    name, cell = f"{ARMS[arm]} gripper card", arms.config
    try:
        xy, q = show_pose(cell, arms.calibration, arm)
        park(arms, arm, pause)
        arms.write(arm, q, cell.arm.gripper_opening)
        arms.wait()
        pause(SETTLE)
        try:
            seen, _ = eye.gripper(arm)
            check = passed(
                name,
                f"grasp point seen at ({_mm(seen)}) mm, held over ({_mm(xy)}) mm",
            )
        except CameraError as exc:
            check = failed(name, str(exc), _CAMERA_FIX)
        except VisionError as exc:
            check = failed(
                name,
                f"not seen with the gripper held over ({_mm(xy)}) mm: {exc}",
                f"stick the {ARMS[arm]} gripper's card (ArUco id {1 + arm}, `dualarm markers`) flat on its servo's "
                f"top, facing up, and light the table",
            )
        park(arms, arm, pause)
        return check
    except HardwareError as exc:
        return failed(name, str(exc), "check the SSC-32's line and power, then run doctor again")


def _mm(point: np.ndarray) -> str:
    return ", ".join(f"{v:.0f}" for v in np.round(1e3 * np.asarray(point)) + 0.0)  # + 0.0: no "-0"


def show_pose(cell: CellConfig, calibration: Calibration, arm: int) -> tuple[np.ndarray, np.ndarray]:
    """(xy, joint angles) where `arm` shows its gripper to the camera, as the hand-eye calibration holds it:
    level and open at the clearance height, over the point of its reach nearest the camera's axis that the
    calibration's pulse limits allow."""
    from dualarm_sim.errors import UnreachableError
    from dualarm_sim.task.workspace import workspace_for

    ws = workspace_for(cell)
    points = ws.points[np.flatnonzero(ws.reach[arm])]
    order = np.argsort(np.linalg.norm(points - np.asarray(cell.camera.position[:2]), axis=1))
    height = moves.heights(cell)[2]
    for xy in points[order]:
        try:
            q = moves.grasp_pose(cell, arm, xy, height)
            calibration.pulses(arm, q, cell.arm.gripper_opening)
        except (UnreachableError, PulseLimitError):
            continue
        return xy, q
    raise PulseLimitError(f"no point of the {ARMS[arm]} arm's reach is within its calibrated pulse limits")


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
        for arm in range(len(ARMS)):
            if arms is not None:
                add(check_channels(arms, arm, pause))
            elif ssc32.passed and calibration is not None:
                add(failed(f"{ARMS[arm]} arm channels", lost, "check the SSC-32's line and power"))
            else:
                add(skipped(f"{ARMS[arm]} arm channels", "the SSC-32 and a servo calibration of this cell"))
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
            if arms is None or not report.checks[3 + arm].passed:
                add(skipped(name, f"the {ARMS[arm]} arm's channels"))
            elif not streams.passed:
                add(skipped(name, "a camera streaming colour and depth"))
            else:
                add(check_gripper_card(eye, arms, arm, pause))
