"""`dualarm doctor`'s checks, one function per part, each a `Check`: pass with what it found, fail with what it
found and the fix, or skip naming the part it needs. The serial line and the SSC-32, both arms' channels,
the camera and its intrinsics, the servo and camera calibration files, the goal and gripper cards; each
part checked the way deploy uses it. `doctor` lists what is plugged in and runs them in order.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_sim.arguments import SSC32_BAUD_RATES
from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.errors import ConfigError
from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.eye import Eye
from dualarm_sim.task import moves
from hardware.calibration import SERVOS, Calibration, load_calibration
from hardware.camera import Camera, CameraError
from hardware.camera_calibration import load_camera_calibration, read_camera_calibration
from hardware.errors import (
    HardwareError,
    NoReplyError,
    PortBusyError,
    PortNotFoundError,
    PulseLimitError,
    ReplyError,
)
from hardware.servo_arms import ServoArms
from hardware.ssc32 import QP_RESOLUTION_US, SSC32, SSC32Config

PASS, FAIL, SKIP = "pass", "fail", "skip"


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


MEASURE_SERVOS = "measure this cell's servos: dualarm calibrate --port DEV, then give --calibration calibration.toml"
MEASURE_CAMERA = (
    "measure the camera's mount: dualarm calibrate-camera --camera SPEC, then give --camera-calibration camera.toml"
)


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
    pause(moves.SETTLE)  # the SSC-32 reports a home done at once; the servos take their own time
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
        pause(moves.SETTLE)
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
