"""A pyserial driver for the Lynxmotion SSC-32 / SSC-32U servo controller.

The protocol (Lynxmotion SSC-32U USB Servo Controller user guide, "Commands"):
ASCII commands, case-insensitive, spaces ignored, each line ending in a
carriage return (ASCII 13).

- group move: `#<ch>P<pw>S<spd>...T<ms><cr>`: every servo of the line starts
  and ends together; no servo moves faster than its S (us/s); the move takes
  at least T ms (at most 65535). No reply.
- `Q<cr>`: `.` when the last move is complete, `+` while it is in progress.
- `QP<ch><cr>`: one binary byte, the channel's pulse width / 10 (1500 us -> 150);
  several `QP<ch>` in one line give one byte each, in order. A channel the
  controller sends no pulses to reads 0.
- `VER<cr>`: the firmware version as ASCII, ending in a carriage return
  (`SSC32-V2.50USB` on an SSC-32U).
- `#<ch>P0<cr>`: stops the channel's pulses: the servo goes limp (the
  RobotShop support's documented way to release a servo).

Safety, in this driver and not the caller: a pulse outside a channel's
calibrated limits raises `PulseLimitError` and nothing is sent (it never
clamps). No servo is commanded faster than its speed limit: the driver
LENGTHENS the move time T to what the fastest-moving servo needs at its
limit (raising `SpeedLimitError` only when that exceeds the protocol's 65535
ms), and sends each servo's limit as its S modifier too, so the controller
enforces it even from a position the driver did not know exactly. A channel
whose position is unknown (its servo is off) cannot be rate-limited at all,
since a hobby servo jumps to its first pulse at its own speed: `move` refuses
it and `home` must be used, knowingly.

Queries are retried (`retries`) after a missing or garbled reply; moves are
not (a write that fails means the port is gone).
"""

from __future__ import annotations

import errno
import math
import termios
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

import serial

from hardware.errors import (
    GarbledReplyError,
    HardwareError,
    LimitError,
    MoveTimeoutError,
    NoReplyError,
    PortBusyError,
    PortError,
    PortLostError,
    PortNotFoundError,
    PulseLimitError,
    ReplyError,
    SpeedLimitError,
)

if TYPE_CHECKING:
    from dualarm_sim.config import CellConfig

T = TypeVar("T")

CR = b"\r"
MAX_TIME_MS = 65535  # the T modifier's largest value
QP_RESOLUTION_US = 10  # a QP reply byte is the pulse width in 10 us steps
QP_MIN_BYTE, QP_MAX_BYTE = 50, 250  # 500 .. 2500 us; 0: no pulses on the channel
MAX_VERSION_LENGTH = 64
# What pyserial lets through when the device goes away: its own exception, the OS's, or termios's
# (tcflush on a hung-up tty).
_LINK_ERRORS = (serial.SerialException, OSError, termios.error)


@dataclass(frozen=True)
class ChannelLimits:
    """What one channel may be commanded: its calibrated pulse range and its speed limit."""

    pulse_min_us: int
    pulse_max_us: int
    max_speed_us_s: float  # no move takes this servo faster


@dataclass(frozen=True)
class SSC32Config:
    port: str  # e.g. /dev/ttyUSB0
    limits: Mapping[int, ChannelLimits]  # channel -> limits; only these channels can be commanded
    # As set on the board: an SSC-32U ships at 9600 and its button selects 9600, 38400 or 115200 (user guide,
    # "Baud"); at 9600 one arm's group move (about 75 bytes) takes 80 ms on the wire, at 115200 7 ms.
    baudrate: int = 9600
    reply_timeout: float = 0.1  # s to wait for a reply (the controller starts it within 5 ms)
    write_timeout: float = 0.5  # s
    retries: int = 2  # extra tries of a query after a missing or garbled reply
    poll_interval: float = 0.01  # s between Q polls while waiting for a move
    move_margin: float = 1.0  # s past a move's time before `wait` gives up

    @classmethod
    def for_calibration(cls, port: str, cell: CellConfig, **options: Any) -> SSC32Config:
        """Every servo of the cell over its whole travel (cell.toml [servos]), before it is calibrated."""
        s = cell.servos
        speed = (s.pulse_max_us - s.pulse_min_us) / s.travel * cell.physics.servo.speed
        limits = {
            ch: ChannelLimits(s.pulse_min_us, s.pulse_max_us, speed) for ch in (*s.channels.left, *s.channels.right)
        }
        return cls(port=port, limits=limits, **options)


@dataclass(frozen=True)
class GroupMove:
    """One group move as sent: the targets, the move time and the exact bytes."""

    pulses: dict[int, int]
    time_ms: int | None  # None: a home move, sent without S and T
    command: bytes = field(repr=False)


# -- reply parsers: pure functions of the bytes read -----------------------------------------------


def parse_movement_status(reply: bytes) -> bool:
    """Q's reply: True while a move is in progress; ReplyError for anything but one '+' or '.'."""
    if len(reply) == 0:
        raise NoReplyError("no reply to Q (movement status)")
    if reply == b"+":
        return True
    if reply == b".":
        return False
    raise GarbledReplyError(f"garbled reply to Q (movement status): {reply!r}, expected b'.' or b'+'")


def parse_pulses(reply: bytes, channels: Iterable[int]) -> dict[int, int]:
    """QP's reply for `channels`, one byte each: channel -> pulse (us; 0 where the channel is off)."""
    channels = list(channels)
    if len(reply) < len(channels):
        raise NoReplyError(f"incomplete reply to QP (pulse widths): {len(reply)} of {len(channels)} bytes")
    if len(reply) > len(channels):
        raise GarbledReplyError(
            f"garbled reply to QP (pulse widths): {len(reply)} bytes for {len(channels)} channels: {reply!r}"
        )
    pulses = {}
    for channel, byte in zip(channels, reply, strict=True):
        if byte != 0 and not QP_MIN_BYTE <= byte <= QP_MAX_BYTE:
            raise GarbledReplyError(
                f"garbled reply to QP: byte {byte} for channel {channel} is no pulse width "
                f"({QP_RESOLUTION_US * byte} us; the SSC-32 sends 0 or 500..2500 us)"
            )
        pulses[channel] = QP_RESOLUTION_US * byte
    return pulses


def parse_version(reply: bytes) -> str:
    """VER's reply: printable ASCII ending in a carriage return."""
    if len(reply) == 0:
        raise NoReplyError("no reply to VER (firmware version)")
    if not reply.endswith(CR):
        if len(reply) >= MAX_VERSION_LENGTH:
            raise GarbledReplyError(f"garbled reply to VER: {reply[:MAX_VERSION_LENGTH]!r}... with no end")
        raise NoReplyError(f"incomplete reply to VER (no carriage return): {reply!r}")
    text = reply[:-1].strip(b"\n ")
    if not text or any(not 0x20 <= b < 0x7F for b in text):
        raise GarbledReplyError(f"garbled reply to VER (firmware version): {reply!r}")
    return text.decode("ascii")


# -- the driver ----------------------------------------------------------------------------------


class SSC32:
    """One SSC-32 on a serial port: connect, move, is_moving / wait, query_pulses, version, disconnect."""

    def __init__(self, config: SSC32Config, serial_factory: Callable[..., serial.Serial] = serial.Serial):
        for channel, lim in config.limits.items():
            if not 0 <= channel <= 31:
                raise LimitError(f"SSC-32 channel {channel} does not exist (0..31)")
            if not 0 < lim.pulse_min_us < lim.pulse_max_us:
                raise LimitError(
                    f"channel {channel}: pulse limits {lim.pulse_min_us}..{lim.pulse_max_us} us are not a range"
                )
            if not lim.max_speed_us_s >= 1.0:
                raise LimitError(f"channel {channel}: speed limit {lim.max_speed_us_s} us/s is below 1 us/s")
        self.config = config
        self._serial_factory = serial_factory
        self._port: serial.Serial | None = None
        self._firmware: str | None = None
        # channel -> (pulse, uncertainty us): exact after our own move, +-10 us when read back by QP
        self._positions: dict[int, tuple[int, int]] = {}
        self._move_end = 0.0  # monotonic time the last move should be over

    # -- connection ------------------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        return self._port is not None

    def connect(self) -> None:
        """Open the port (exclusively), check that an SSC-32 answers, and read where the servos are."""
        if self._port is not None:
            return
        port = self.config.port
        try:
            self._port = self._serial_factory(
                port=port,
                baudrate=self.config.baudrate,
                timeout=self.config.reply_timeout,
                write_timeout=self.config.write_timeout,
                exclusive=True,
            )
        except _LINK_ERRORS as exc:
            raise _open_error(port, exc) from None
        try:
            self._firmware = self.version()
            if "SSC" not in self._firmware.upper():
                raise HardwareError(f"{port}: the device answered VER with {self._firmware!r}: not an SSC-32")
            self._positions = {
                ch: (p, QP_RESOLUTION_US) for ch, p in self.query_pulses(sorted(self.config.limits)).items() if p
            }
        except NoReplyError as exc:
            self._close()
            raise NoReplyError(
                f"{exc}; is an SSC-32 on {port}, powered, and set to {self.config.baudrate} baud?"
            ) from None
        except HardwareError:
            self._close()
            raise

    def disconnect(self) -> None:
        """Close the port. The servos keep their last pulses (use servos_off first to let them go limp)."""
        self._close()

    def _close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except _LINK_ERRORS:
                pass  # the port is gone already

    def __enter__(self) -> SSC32:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    @property
    def firmware(self) -> str | None:
        """The version string read at connect."""
        return self._firmware

    # -- moves -----------------------------------------------------------------------------------

    def position(self, channel: int) -> int | None:
        """The channel's pulse as last commanded or read back (us), or None if its servo is off."""
        known = self._positions.get(channel)
        return None if known is None else known[0]

    def move(self, pulses: Mapping[int, int], time_ms: int | None = None) -> GroupMove:
        """One group move to `pulses` (channel -> us), taking time_ms or longer.

        The time is lengthened until no servo moves faster than its speed limit; None: as fast as
        that allows. Raises PulseLimitError / SpeedLimitError / LimitError before anything is sent.
        """
        targets = self._checked(pulses)
        if time_ms is not None and (
            isinstance(time_ms, bool) or not isinstance(time_ms, int) or not 0 <= time_ms <= MAX_TIME_MS
        ):
            raise LimitError(f"move time {time_ms!r} ms must be an integer in 0..{MAX_TIME_MS}")
        needed = 0.0
        for channel, pulse in targets.items():
            known = self._positions.get(channel)
            if known is None:
                raise SpeedLimitError(
                    f"channel {channel}: its servo is off, so its position is unknown and its "
                    f"first pulse cannot be rate-limited; send it with home() first"
                )
            start, slack = known
            needed = max(needed, (abs(pulse - start) + slack) / self.config.limits[channel].max_speed_us_s)
        needed_ms = math.ceil(1000.0 * needed - 1e-9)
        if needed_ms > MAX_TIME_MS:
            raise SpeedLimitError(
                f"the move needs {needed_ms} ms at the servos' speed limits, more than the "
                f"SSC-32's {MAX_TIME_MS} ms; split it"
            )
        duration = max(needed_ms, time_ms or 0)
        command = "".join(f"#{ch}P{p}S{math.floor(self.config.limits[ch].max_speed_us_s)}" for ch, p in targets.items())
        return self._send(targets, duration, (command + f"T{duration}").encode("ascii") + CR)

    def home(self, pulses: Mapping[int, int]) -> GroupMove:
        """Send pulses without S or T: each servo turns at its own full speed.

        For a servo that is off (its position unknown, so no speed limit can hold): the first pulse
        after power-up. The pulse limits still hold. Stand clear of the arms. The SSC-32 reports
        such a move done at once (Q); the servos take their own time to get there.
        """
        targets = self._checked(pulses)
        command = "".join(f"#{ch}P{p}" for ch, p in targets.items()).encode("ascii") + CR
        return self._send(targets, None, command)

    def servos_off(self, channels: Iterable[int] | None = None) -> None:
        """Stop the pulses (`#<ch>P0`): the servos go limp, and an arm falls under its own weight."""
        channels = sorted(self.config.limits if channels is None else channels)
        for channel in channels:
            if channel not in self.config.limits:
                raise LimitError(f"channel {channel} is not a servo of this cell")
        self._write("".join(f"#{ch}P0" for ch in channels).encode("ascii") + CR, "servos off")
        for channel in channels:
            self._positions.pop(channel, None)

    def _checked(self, pulses: Mapping[int, int]) -> dict[int, int]:
        if not pulses:
            raise LimitError("a move needs at least one channel")
        targets = {}
        for channel in sorted(pulses):
            pulse = pulses[channel]
            lim = self.config.limits.get(channel)
            if lim is None:
                raise LimitError(
                    f"channel {channel} is not a servo of this cell "
                    f"(channels: {', '.join(map(str, sorted(self.config.limits)))})"
                )
            if isinstance(pulse, bool) or not hasattr(pulse, "__index__"):
                raise PulseLimitError(f"channel {channel}: pulse {pulse!r} is not an integer number of us")
            pulse = int(pulse)
            if not lim.pulse_min_us <= pulse <= lim.pulse_max_us:
                raise PulseLimitError(
                    f"channel {channel}: pulse {pulse} us is outside its calibrated limits "
                    f"{lim.pulse_min_us}..{lim.pulse_max_us} us; the move was not sent"
                )
            targets[channel] = pulse
        return targets

    def _send(self, targets: dict[int, int], time_ms: int | None, command: bytes) -> GroupMove:
        self._write(command, "a move")
        for channel, pulse in targets.items():
            self._positions[channel] = (pulse, 0)
        self._move_end = time.monotonic() + (time_ms or 0) / 1000.0
        return GroupMove(pulses=targets, time_ms=time_ms, command=command)

    # -- queries ---------------------------------------------------------------------------------

    def is_moving(self) -> bool:
        """Whether the SSC-32 reports the last move still in progress (Q)."""
        return self._query(b"Q" + CR, lambda port: port.read(1), parse_movement_status, "Q")

    def wait(self, timeout: float | None = None) -> None:
        """Poll Q until the last move is over; MoveTimeoutError past its time plus `move_margin` (or `timeout`)."""
        now = time.monotonic()
        deadline = now + timeout if timeout is not None else max(self._move_end, now) + self.config.move_margin
        while self.is_moving():
            if time.monotonic() > deadline:
                raise MoveTimeoutError(
                    f"{self.config.port}: the SSC-32 still reports the move in progress "
                    f"{time.monotonic() - now:.1f} s after waiting began"
                )
            time.sleep(self.config.poll_interval)

    def query_pulses(self, channels: Iterable[int]) -> dict[int, int]:
        """The pulse each channel is sent now (us, 10 us resolution; 0: off), mid-move too (QP)."""
        channels = list(channels)
        for channel in channels:
            if not 0 <= channel <= 31:
                raise LimitError(f"SSC-32 channel {channel} does not exist (0..31)")
        if not channels:
            return {}
        command = " ".join(f"QP{ch}" for ch in channels).encode("ascii") + CR
        return self._query(
            command, lambda port: port.read(len(channels)), lambda reply: parse_pulses(reply, channels), "QP"
        )

    def version(self) -> str:
        """The firmware version string (VER)."""
        return self._query(b"VER" + CR, lambda port: port.read_until(CR, MAX_VERSION_LENGTH), parse_version, "VER")

    # -- the wire --------------------------------------------------------------------------------

    def _require_port(self) -> serial.Serial:
        if self._port is None:
            raise PortError(f"{self.config.port}: the SSC-32 is not connected (call connect() first)")
        return self._port

    def _write(self, data: bytes, what: str) -> None:
        port = self._require_port()
        try:
            port.write(data)
            port.flush()
        except _LINK_ERRORS as exc:
            self._close()
            raise PortLostError(
                f"{self.config.port}: lost the SSC-32 while sending {what} ({exc}); check the "
                f"USB cable and the controller's power"
            ) from None

    def _query(self, command: bytes, read: Callable[[Any], bytes], parse: Callable[[bytes], T], name: str) -> T:
        last: ReplyError | None = None
        tries = 1 + max(0, self.config.retries)
        for _ in range(tries):
            port = self._require_port()
            try:
                port.reset_input_buffer()  # a late reply to an earlier try must not pass for this one's
            except _LINK_ERRORS as exc:
                self._close()
                raise PortLostError(f"{self.config.port}: lost the SSC-32 ({exc})") from None
            self._write(command, f"the query {name}")
            try:
                reply = read(port)
            except _LINK_ERRORS as exc:
                self._close()
                raise PortLostError(
                    f"{self.config.port}: lost the SSC-32 while waiting for its reply to {name} "
                    f"({exc}); check the USB cable and the controller's power"
                ) from None
            try:
                return parse(reply)
            except ReplyError as exc:
                last = exc
        assert last is not None  # tries >= 1
        raise type(last)(f"{self.config.port}: {last} ({tries} tries, {self.config.reply_timeout:g} s each)")


def _open_error(port: str, exc: Exception) -> PortError:
    code = getattr(exc, "errno", None)
    if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO, errno.ENOTDIR):
        return PortNotFoundError(
            f"{port}: no such serial port (is the SSC-32 plugged in? ls /dev/ttyUSB* /dev/ttyACM* lists the candidates)"
        )
    if code in (errno.EBUSY, errno.EAGAIN, errno.EACCES, errno.EPERM):
        why = (
            "you may not open it (add yourself to the 'dialout' group)"
            if code in (errno.EACCES, errno.EPERM)
            else "another program holds it (close any serial terminal or other dualarm run)"
        )
        return PortBusyError(f"{port}: the serial port is busy: {why}")
    return PortError(f"{port}: cannot open the serial port: {exc}")
