"""Servo calibration as data: each servo's joint angle -> SSC-32 pulse map, read from a TOML file.

A joint servo's map is linear about a reference pose:

    pulse = offset_us + (angle - reference) * us_per_rad        (rounded to 1 us)

`us_per_rad` carries the sign (a servo mounted the other way round turns the
other way). The gripper maps the finger gap linearly between its `closed_us`
(gap 0) and `open_us` (the cell's full `gripper_opening`) pulses. Every servo
has pulse limits; a target whose pulse falls outside them raises
`PulseLimitError` naming the servo, and is never clipped. Joint angles reach
the SSC-32 through `Calibration.pulses` and nothing else.

`nominal.toml` (beside this module's calibration folder) is the map the
simulated servos use (`dualarm_sim.physics.servo.ArmServos.pulse_of` of the
nominal cell). `calibrate` measures a real cell's map by having the user jog
each servo to reference poses, and writes it in the same format. A file records
the hash of the cell it was made for (`cell_hash`, `CellConfig.hash`), which
`dualarm doctor` checks: a map measured for other links, limits or channels is
another cell's.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from dualarm_sim.config import ARMS, JOINTS, CellConfig, parse_table, read_toml
from dualarm_sim.errors import ConfigError
from hardware.errors import PulseLimitError
from hardware.ssc32 import SSC32, ChannelLimits, SSC32Config

CALIBRATION_DIR = Path(__file__).resolve().parent / "calibration"
NOMINAL_CALIBRATION_PATH = CALIBRATION_DIR / "nominal.toml"
SERVOS = (*JOINTS, "gripper")

# The gripper's full stroke takes about this long (its servo's quarter turn at about 375 deg/s);
# the same figure as dualarm_sim.task.moves.GRIPPER_TIME, which the simulated cell waits.
GRIPPER_STROKE_TIME = 0.25  # s


def _number(lo: float, hi: float, *, deg: bool = False) -> Any:  # Any: as dataclasses.field
    """A required numeric field and its allowed range (SI units; `deg`: degrees in the file)."""
    return field(metadata={"lo": lo, "hi": hi, "strict_lo": False, "deg": deg})


def _table() -> Any:
    return field(default=None, metadata={"table": True})


@dataclass(frozen=True)
class JointCalibration:
    """One joint servo: pulse = offset_us + (angle - reference) * us_per_rad."""

    reference: float = _number(-math.pi, math.pi, deg=True)  # rad, the joint angle of the reference pose
    offset_us: float = _number(0.0, 3000.0)  # the pulse that holds the joint at `reference`
    us_per_rad: float = _number(-5000.0, 5000.0)  # sign included
    pulse_min_us: int = _number(0, 3000)
    pulse_max_us: int = _number(0, 3000)

    def pulse_of(self, angle: ArrayLike) -> np.ndarray:
        """The pulse (us, integer) for a joint angle (rad); not checked against the limits."""
        return np.rint(self.offset_us + (np.asarray(angle, dtype=float) - self.reference) * self.us_per_rad).astype(
            np.int64
        )

    def angle_of(self, pulse: ArrayLike) -> np.ndarray:
        """The joint angle (rad) a pulse holds the joint at."""
        return self.reference + (np.asarray(pulse, dtype=float) - self.offset_us) / self.us_per_rad


@dataclass(frozen=True)
class GripperCalibration:
    """The gripper servo: the finger gap runs linearly from `closed_us` (0) to `open_us` (fully open)."""

    closed_us: float = _number(0.0, 3000.0)
    open_us: float = _number(0.0, 3000.0)
    pulse_min_us: int = _number(0, 3000)
    pulse_max_us: int = _number(0, 3000)

    def pulse_of(self, fraction: ArrayLike) -> np.ndarray:
        """The pulse for an opening `fraction` (0 closed, 1 fully open)."""
        return np.rint(self.closed_us + np.asarray(fraction, dtype=float) * (self.open_us - self.closed_us)).astype(
            np.int64
        )

    def fraction_of(self, pulse: ArrayLike) -> np.ndarray:
        return (np.asarray(pulse, dtype=float) - self.closed_us) / (self.open_us - self.closed_us)


@dataclass(frozen=True)
class ArmCalibration:
    base: JointCalibration = _table()
    shoulder: JointCalibration = _table()
    elbow: JointCalibration = _table()
    wrist_pitch: JointCalibration = _table()
    wrist_roll: JointCalibration = _table()
    gripper: GripperCalibration = _table()

    @property
    def joints(self) -> tuple[JointCalibration, ...]:
        """The five joint maps, in JOINTS order."""
        return tuple(getattr(self, joint) for joint in JOINTS)


@dataclass(frozen=True)
class CalibrationFile:
    """What a calibration file holds: one table per arm, one sub-table per servo, and the cell's hash."""

    left: ArmCalibration = _table()
    right: ArmCalibration = _table()
    cell_hash: str = ""  # CellConfig.hash of the cell it was made for ("": not recorded)


@dataclass(frozen=True)
class Calibration:
    """Both arms' servo maps joined to the cell's SSC-32 channels: joint targets -> pulses."""

    arms: tuple[ArmCalibration, ArmCalibration]
    channels: tuple[tuple[int, ...], tuple[int, ...]]  # per arm, SERVOS order (cell.toml [servos.channels])
    gripper_opening: float  # m, the finger gap at `open_us`
    source: str = field(default="<built-in>", compare=False)
    cell_hash: str = field(default="", compare=False)  # the file's: the cell it was made for ("": not recorded)

    def pulses(self, arm: int, q: ArrayLike | None = None, gap: float | None = None) -> dict[int, int]:
        """SSC-32 channel -> pulse for joint angles q (5, rad) and/or a finger gap (m) of `arm`.

        Raises PulseLimitError naming the servo if any pulse falls outside its limits; then none is given.
        """
        cal, channels = self.arms[arm], self.channels[arm]
        out: dict[int, int] = {}
        if q is not None:
            q = np.asarray(q, dtype=float)
            if q.shape != (len(JOINTS),):
                raise ValueError(f"q must hold the {len(JOINTS)} joint angles ({', '.join(JOINTS)}), got {q.shape}")
            for joint, servo, channel, angle in zip(JOINTS, cal.joints, channels, q, strict=False):
                if not math.isfinite(angle):
                    raise PulseLimitError(f"{ARMS[arm]} {joint}: target angle {angle} is not a number")
                pulse = int(servo.pulse_of(angle))
                self._check(arm, joint, servo, pulse, f"{math.degrees(angle):.2f} deg")
                out[channel] = pulse
        if gap is not None:
            if not math.isfinite(gap):
                raise PulseLimitError(f"{ARMS[arm]} gripper: target gap {gap} is not a number")
            pulse = int(cal.gripper.pulse_of(gap / self.gripper_opening))
            self._check(arm, "gripper", cal.gripper, pulse, f"a gap of {1e3 * gap:.1f} mm")
            out[channels[len(JOINTS)]] = pulse
        return out

    def angles(self, arm: int, pulses: Mapping[int, int]) -> tuple[np.ndarray, float | None]:
        """Joint angles (rad; NaN where a pulse is missing) and finger gap (m or None) that pulses hold `arm` at."""
        cal, channels = self.arms[arm], self.channels[arm]
        q = np.array(
            [
                servo.angle_of(pulses[ch]) if pulses.get(ch) else math.nan
                for servo, ch in zip(cal.joints, channels, strict=False)
            ],
            dtype=float,
        )
        grip = pulses.get(channels[len(JOINTS)])
        gap = float(cal.gripper.fraction_of(grip) * self.gripper_opening) if grip else None
        return q, gap

    def driver_config(self, port: str, joint_speed: float, **options: Any) -> SSC32Config:
        """The SSC-32 driver's config for the cell's channels, with this calibration's limits (`channel_limits`).

        `joint_speed` (rad/s) is the fastest any joint may turn, typically the simulated servos'
        speed (cell.toml [physics.servo] speed_deg_s), so the real cell moves as the simulated one.
        """
        return SSC32Config(port=port, limits=self.channel_limits(joint_speed), **options)

    def channel_limits(self, joint_speed: float) -> dict[int, ChannelLimits]:
        """The driver's safety limits: calibrated pulse range, and the speed (us/s) of `joint_speed` rad/s.

        The gripper's speed limit is its full stroke in GRIPPER_STROKE_TIME.
        """
        limits = {}
        for cal, channels in zip(self.arms, self.channels, strict=True):
            for servo, channel in zip(cal.joints, channels, strict=False):
                limits[channel] = ChannelLimits(
                    servo.pulse_min_us, servo.pulse_max_us, abs(servo.us_per_rad) * joint_speed
                )
            g = cal.gripper
            limits[channels[len(JOINTS)]] = ChannelLimits(
                g.pulse_min_us, g.pulse_max_us, abs(g.open_us - g.closed_us) / GRIPPER_STROKE_TIME
            )
        return limits

    def _check(
        self, arm: int, servo_name: str, servo: JointCalibration | GripperCalibration, pulse: int, what: str
    ) -> None:
        if not servo.pulse_min_us <= pulse <= servo.pulse_max_us:
            raise PulseLimitError(
                f"{ARMS[arm]} {servo_name}: {what} needs a pulse of {pulse} us, outside its calibrated limits "
                f"{servo.pulse_min_us}..{servo.pulse_max_us} us ({self.source}); the move was not sent"
            )


# -- loading and writing --------------------------------------------------------------------------


def load_calibration(cell: CellConfig, path: str | Path | None = None) -> Calibration:
    """Read and validate a calibration file (default: the nominal one) for `cell`'s channels."""
    path = Path(path) if path is not None else NOMINAL_CALIBRATION_PATH
    raw = read_toml(path, "servo calibration")
    parsed = parse_table(raw, CalibrationFile, path)
    _check_file(parsed, path, cell)
    return Calibration(
        arms=(parsed.left, parsed.right),
        channels=(cell.servos.channels.left, cell.servos.channels.right),
        gripper_opening=cell.arm.gripper_opening,
        source=str(path),
        cell_hash=parsed.cell_hash,
    )


def _check_file(c: CalibrationFile, path: Path, cell: CellConfig) -> None:
    """Relations between fields that no single range can express."""
    lo, hi = cell.servos.pulse_min_us, cell.servos.pulse_max_us
    for arm in ARMS:
        for name in SERVOS:
            s = getattr(getattr(c, arm), name)
            where = f"{path}: '{arm}.{name}"
            if not s.pulse_min_us < s.pulse_max_us:
                raise ConfigError(f"{where}.pulse_min_us' must be below '{arm}.{name}.pulse_max_us'")
            for key in ("pulse_min_us", "pulse_max_us"):
                if not lo <= getattr(s, key) <= hi:
                    raise ConfigError(
                        f"{where}.{key}' must lie within the servos' travel {lo}..{hi} us "
                        f"(cell.toml [servos]), got {getattr(s, key)}"
                    )
            if name == "gripper":
                if abs(s.open_us - s.closed_us) < 1.0:
                    raise ConfigError(f"{where}.open_us' must differ from '{arm}.{name}.closed_us'")
                pulses = {"closed_us": s.closed_us, "open_us": s.open_us}
            else:
                if abs(s.us_per_rad) < 50.0:
                    raise ConfigError(
                        f"{where}.us_per_rad' must be at least 50 us/rad in size (a hobby servo "
                        f"turns about 180 deg over 2000 us: 637 us/rad), got {s.us_per_rad}"
                    )
                pulses = {"offset_us": s.offset_us}
            for key, pulse in pulses.items():
                if not s.pulse_min_us <= pulse <= s.pulse_max_us:
                    raise ConfigError(
                        f"{where}.{key}' ({pulse:g} us) must lie within its pulse limits "
                        f"{s.pulse_min_us}..{s.pulse_max_us} us"
                    )


def format_calibration(c: CalibrationFile, header: str) -> str:
    """The TOML text of a calibration file (the loader reads it back to the same values)."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    if c.cell_hash:
        lines += ["", f'cell_hash = "{c.cell_hash}"']
    for arm in ARMS:
        for name in SERVOS:
            s = getattr(getattr(c, arm), name)
            lines += ["", f"[{arm}.{name}]"]
            for f in dataclasses.fields(s):
                value = getattr(s, f.name)
                key = f.name
                if f.metadata.get("deg"):
                    key, value = f"{key}_deg", math.degrees(value)
                lines.append(f"{key} = {value!r}")
    return "\n".join(lines) + "\n"


# -- measuring a calibration ----------------------------------------------------------------------

# The poses the user jogs each servo to, in an order that keeps the arm clear of the table: the
# shoulder upright while the elbow is set, the arm straight while the shoulder goes level, the gripper
# pointing down only once the arm is level and high. Angles in the joint conventions of cell.toml.
REFERENCE_POSES: tuple[tuple[str, float, str], ...] = (
    ("base", 0.0, "the arm pointing straight at the other arm's base"),
    ("base", 90.0, "a quarter turn counter-clockwise from there, seen from above"),
    ("shoulder", 90.0, "the humerus (upper arm) vertical"),
    ("elbow", -90.0, "the forearm square to the humerus, pointing out level"),
    ("elbow", 0.0, "the forearm in line with the humerus, pointing straight up"),
    ("shoulder", 0.0, "the humerus level, the straight arm pointing out"),
    ("wrist_pitch", 0.0, "the gripper in line with the forearm"),
    ("wrist_pitch", -90.0, "the gripper pointing straight down"),
    ("wrist_roll", 0.0, "the fingers closing horizontally"),
    ("wrist_roll", 90.0, "a quarter turn clockwise from there, seen from behind the gripper"),
    ("gripper", 0.0, "the fingers just touching (closed)"),
    ("gripper", 1.0, "the fingers fully open"),
)

JOG_HELP = "  +/-: 10 us   ++/--: 50 us   +N/-N: N us   N: go to N us   Enter: accept   q: abort"
JOG_STEPS = {"+": 10, "-": -10, "++": 50, "--": -50}


class CalibrationAborted(ConfigError):
    """The user stopped the calibration; nothing was written."""


def calibrate(
    driver: SSC32,
    cell: CellConfig,
    out: str | Path,
    *,
    start: Calibration | None = None,
    ask: Callable[[str], str] = input,
    say: Callable[[str], None] = print,
) -> Calibration:
    """Walk the user through jogging each servo of both arms to REFERENCE_POSES; write and return the map.

    `driver` is a connected `hardware.ssc32.SSC32` whose limits are the servos' travel
    (`SSC32Config.for_calibration`). Each step starts at the pulse `start` (default: the nominal
    calibration) gives for the pose. The pulse limits written are those of the joint limits of
    cell.toml through the measured map, within the servos' travel.
    """
    start = start if start is not None else load_calibration(cell)
    say("Calibrating the servos. Jog each servo until the arm shows the pose asked for.")
    say(JOG_HELP)
    measured: dict[tuple[int, str], list[tuple[float, int]]] = {}
    for arm in range(len(ARMS)):
        for name, angle, pose in REFERENCE_POSES:
            index = SERVOS.index(name)
            channel = cell.servos.channels.left[index] if arm == 0 else cell.servos.channels.right[index]
            if name == "gripper":
                guess = int(start.arms[arm].gripper.pulse_of(angle))
                target = f"{ARMS[arm]} gripper: {pose}"
                value = angle * cell.arm.gripper_opening
            else:
                value = math.radians(angle)
                guess = int(start.arms[arm].joints[index].pulse_of(value))
                target = f"{ARMS[arm]} {name} at {angle:+.0f} deg: {pose}"
            pulse = _jog(driver, channel, guess, target, cell, ask, say)
            measured.setdefault((arm, name), []).append((value, pulse))
    arms = tuple(_fit_arm(measured, arm, cell) for arm in range(len(ARMS)))
    result = CalibrationFile(left=arms[0], right=arms[1], cell_hash=cell.hash)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        format_calibration(
            result, f"Servo calibration of the dualarm cell, measured by `dualarm calibrate` (cell: {cell.source})."
        )
    )
    say(f"Wrote {out}")
    return load_calibration(cell, out)


def calibrate_on_port(
    port: str,
    cell: CellConfig,
    out: str | Path,
    *,
    start: Calibration | None = None,
    ask: Callable[[str], str] = input,
    say: Callable[[str], None] = print,
    **options: Any,
) -> Calibration:
    """`dualarm calibrate --port P`: calibrate the servos on the SSC-32 at `port` and write `out`.

    The servos keep their last pulses afterwards (the arms would fall if they went limp).
    `options` go to SSC32Config (baudrate, reply_timeout, ...).
    """
    with SSC32(SSC32Config.for_calibration(port, cell, **options)) as driver:
        return calibrate(driver, cell, out, start=start, ask=ask, say=say)


def _jog(
    driver: SSC32,
    channel: int,
    pulse: int,
    target: str,
    cell: CellConfig,
    ask: Callable[[str], str],
    say: Callable[[str], None],
) -> int:
    """Jog one channel from `pulse` until the user accepts; returns the accepted pulse."""
    lo, hi = cell.servos.pulse_min_us, cell.servos.pulse_max_us
    pulse = min(max(pulse, lo), hi)
    _go(driver, channel, pulse)
    while True:
        answer = ask(f"{target} [channel {channel}, {pulse} us] > ").strip().lower()
        if answer in ("", "ok", "y"):
            return pulse
        if answer in ("q", "quit"):
            raise CalibrationAborted("calibration aborted by the user; no calibration file was written")
        if answer in JOG_STEPS:
            new = pulse + JOG_STEPS[answer]
        else:
            try:
                number = int(answer)
            except ValueError:
                say(f"  '{answer}' is not a jog command.\n{JOG_HELP}")
                continue
            new = pulse + number if answer[0] in "+-" else number
        if not lo <= new <= hi:
            say(f"  {new} us is outside the servos' travel {lo}..{hi} us")
            continue
        pulse = new
        _go(driver, channel, pulse)


def _go(driver: SSC32, channel: int, pulse: int) -> None:
    if driver.position(channel) is None:
        driver.home({channel: pulse})  # the servo is off: its first pulse moves it at its own speed
    else:
        driver.move({channel: pulse})
    driver.wait()


def _fit_arm(measured: dict, arm: int, cell: CellConfig) -> ArmCalibration:
    lo, hi = cell.servos.pulse_min_us, cell.servos.pulse_max_us
    servos: dict[str, JointCalibration | GripperCalibration] = {}
    for joint in JOINTS:
        (a0, p0), (a1, p1) = measured[(arm, joint)]
        if p0 == p1:
            raise ConfigError(
                f"{ARMS[arm]} {joint}: both reference poses were accepted at {p0} us; the servo must turn between them"
            )
        us_per_rad = (p1 - p0) / (a1 - a0)
        ends = [p0 + (limit - a0) * us_per_rad for limit in getattr(cell.arm.joint_limits, joint)]
        servos[joint] = JointCalibration(
            reference=a0,
            offset_us=float(p0),
            us_per_rad=us_per_rad,
            pulse_min_us=max(lo, math.floor(min(ends))),
            pulse_max_us=min(hi, math.ceil(max(ends))),
        )
    (_, closed), (_, opened) = measured[(arm, "gripper")]
    if closed == opened:
        raise ConfigError(f"{ARMS[arm]} gripper: closed and open were accepted at the same pulse {closed} us")
    servos["gripper"] = GripperCalibration(
        closed_us=float(closed),
        open_us=float(opened),
        pulse_min_us=min(closed, opened),
        pulse_max_us=max(closed, opened),
    )
    return ArmCalibration(**servos)  # type: ignore[arg-type]  # a JointCalibration per joint, the gripper's
