"""A virtual SSC-32 on a pseudo-terminal, driving the MuJoCo cell's servos: the hardware path without hardware.

`VirtualSSC32` opens a pty pair; its slave is a real terminal device path
(`/dev/pts/N`) that the unmodified driver (`hardware.ssc32.SSC32`) opens as
it would `/dev/ttyUSB0`. A thread reads the protocol bytes off the master
side, runs them as the SSC-32 firmware would, and answers `Q`, `QP<ch>` and
`VER` byte for byte as the hardware does (see hardware/ssc32.py for the
protocol and its source). Group moves drive the physics cell
(`dualarm_sim.physics.simulation.PhysicsCell`) through the servo model
(`ArmServos.command_pulses`: quantisation, calibration error, deadband,
noise, backlash, speed), and MuJoCo's position actuators follow.

Time: the simulation runs against the wall clock (`time_scale` simulated
seconds per second); the firmware's state (Q, QP) is taken at the simulated
time, so a slow machine makes moves last longer, never end early. The
setpoints change once per 20 ms servo frame, as the SSC-32's pulses do.

Baud rate: a board given `baudrate` reads the line only when the driver's side of the pty is set to
it (the pty carries the driver's termios speed); bytes sent at another rate are lost, as a real
SSC-32's UART reads framing errors and garbage then, and nothing is answered. Without `baudrate`
the line's rate is not looked at.

What the virtual cell does not model: a servo without pulses goes limp on the
real cell, here it holds its last setpoint (the arms start parked, their
servos off); line noise; commands other than the group move,
Q, QP and VER (they are ignored, as the firmware ignores what it cannot parse).

Faults for tests (`inject`): `"garble"` replaces replies by bytes no query can
return, `"no_reply"` swallows them, `"close_mid_move"` closes the port halfway
through the next timed move (the cable pulled), `"stuck_channel"` (with its
`channel`) leaves that channel's output as it was through the next moves, so
QP reports the pulse it had, not the one sent (a dead output).
"""

from __future__ import annotations

import math
import os
import re
import select
import termios
import threading
import time
import tty
from dataclasses import dataclass

import numpy as np

from dualarm_sim.config import JOINTS, CellConfig
from dualarm_sim.physics.rendering import CellCamera
from dualarm_sim.physics.servo import ServoMove
from dualarm_sim.physics.simulation import PhysicsCell
from hardware.calibration import GRIPPER_STROKE_TIME, Calibration, load_calibration
from hardware.camera import Camera

FRAME = 0.020  # s: the SSC-32 sends each servo a pulse every 20 ms
VERSION = b"SSC32-V2.50USB"  # what an SSC-32U answers to VER
FAULTS = ("garble", "no_reply", "close_mid_move", "stuck_channel")
PARK_BLOCK_XY = (0.0, 0.06)  # where the block stands by default: in the mutual space, clear of the parked arms

_TOKEN = re.compile(rb"VER|QP\d{1,3}|Q|#\d{1,3}|P\d{1,5}|S\d{1,5}|T\d{1,5}")


@dataclass
class _Channel:
    """One output of the firmware: a linear pulse ramp from `start` (t0) to `target` (t1); 0 is off."""

    start: int = 0
    target: int = 0
    t0: float = 0.0
    t1: float = 0.0

    def at(self, t: float) -> int:
        if self.target == 0 or self.start == 0 or t >= self.t1:
            return self.target
        s = max(0.0, (t - self.t0) / (self.t1 - self.t0))
        return round(self.start + s * (self.target - self.start))


@dataclass
class _ArmRamp:
    t0: float
    joints: ServoMove
    gap0: float
    gap1: float
    gap_time: float

    def gap(self, t: float) -> float:
        if self.gap_time <= 0.0:
            return self.gap1
        s = min(max((t - self.t0) / self.gap_time, 0.0), 1.0)
        return self.gap0 + s * (self.gap1 - self.gap0)


class VirtualSSC32:
    """An SSC-32 on a pty whose servos are the physics cell's. Use `port` as the driver's port."""

    def __init__(
        self,
        config: CellConfig,
        calibration: Calibration | None = None,
        *,
        physics: PhysicsCell | None = None,
        block_xy: np.ndarray | tuple[float, float] = PARK_BLOCK_XY,
        block_yaw: float = 0.0,
        time_scale: float = 1.0,
        seed: int = 0,
        baudrate: int | None = None,
    ) -> None:
        self.config = config
        # The termios speed the driver's side must be set to for the board to read it (None: any).
        self.baudrate = baudrate
        self._speed = None if baudrate is None else getattr(termios, f"B{baudrate}")
        self.calibration = calibration if calibration is not None else load_calibration(config)
        self.physics = physics if physics is not None else PhysicsCell(config)
        self.physics.reset(block_xy, block_yaw, seed=seed)
        self.time_scale = float(time_scale)
        self._rng = np.random.default_rng(seed)
        self._channels = [_Channel() for _ in range(32)]
        self._arm_of = {
            ch: (arm, i)
            for arm, chs in enumerate((config.servos.channels.left, config.servos.channels.right))
            for i, ch in enumerate(chs)
        }
        self._ramps: dict[int, _ArmRamp] = {}
        self._move_end = 0.0  # sim time the last group move ends
        self._faults: dict[str, float] = {}  # fault -> replies (or moves) it still affects
        self._stuck: int | None = None  # the channel "stuck_channel" holds
        self._close_at: float | None = None
        self.raw = bytearray()  # every byte the driver sent
        self.lines: list[bytes] = []  # ... as command lines
        self.ignored: list[bytes] = []  # lines the firmware could not parse (and ignored)
        self.misread = bytearray()  # bytes sent at another baud rate than the board's (lost)
        self.error: BaseException | None = None  # what stopped the thread, if not stop()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._master: int | None
        self._slave: int | None
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR -> LF: a serial line, not a terminal
        self.port = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._serve, name="virtual-ssc32", daemon=True)

    # -- life cycle ------------------------------------------------------------------------------

    def start(self) -> VirtualSSC32:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def __enter__(self) -> VirtualSSC32:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def wait_stopped(self, timeout: float) -> bool:
        """Whether the firmware thread has ended within `timeout` s (a fault closing the port ends it)."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def inject(self, fault: str, count: int | None = None, channel: int | None = None) -> None:
        """Arm a fault for the next `count` replies (None: until cleared); close_mid_move: the next timed move;
        stuck_channel: `channel` through the next `count` moves that send it a pulse."""
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r} (one of {', '.join(FAULTS)})")
        if fault == "stuck_channel" and not (channel is not None and 0 <= channel <= 31):
            raise ValueError(f"stuck_channel needs the channel (0..31) it holds, got {channel!r}")
        if fault != "stuck_channel" and channel is not None:
            raise ValueError(f"only stuck_channel takes a channel, not {fault!r}")
        with self._lock:
            self._faults[fault] = math.inf if count is None else count
            if channel is not None:
                self._stuck = channel

    def clear_faults(self) -> None:
        with self._lock:
            self._faults.clear()

    # -- what the simulated servos do ------------------------------------------------------------

    def pulse(self, channel: int) -> int:
        """The firmware's output on `channel` now (us, 0: off): what QP reads, at full resolution."""
        with self._lock:
            return self._channels[channel].at(self.physics.time)

    def servo_pulses(self, arm: int) -> np.ndarray:
        """The pulse (us, not rounded) each joint servo of `arm` has its motor at now: where it turned to.

        The inverse of the servo model's `angle_of`, so a servo that stopped inside its deadband
        reads within half the deadband of its commanded pulse.
        """
        with self._lock:
            servos = self.physics.servos[arm]
            ramp = self._ramps.get(arm)
            motor = servos.motor if ramp is None else ramp.joints.motor_at(self.physics.time - ramp.t0)
            return servos.pulse_mid + (motor - servos.offset - servos.mid) * servos.us_per_rad

    def joint_angles(self, arm: int) -> np.ndarray:
        """The simulated joints' angles now (rad), sag and all."""
        with self._lock:
            return self.physics.data.qpos[self.physics.scene.joint_qpos[arm]].copy()

    # -- the firmware thread ---------------------------------------------------------------------

    def _serve(self) -> None:
        buffer = b""
        wall0, sim0 = time.monotonic(), self.physics.time
        try:
            while not self._stop.is_set():
                target = sim0 + (time.monotonic() - wall0) * self.time_scale
                wait = 0.0
                if self.physics.time + FRAME <= target:
                    with self._lock:
                        self._frame()
                else:
                    wait = (self.physics.time + FRAME - target) / self.time_scale
                if self._close_at is not None and self.physics.time >= self._close_at:
                    self._hang_up()
                    return
                master = self._master
                assert master is not None  # closed only after this thread stops, or by _hang_up, which returns
                ready, _, _ = select.select([master], [], [], min(wait, 0.05))
                if not ready:
                    continue
                try:
                    data = os.read(master, 4096)
                except OSError:
                    return  # the slave side is gone for good
                self.raw += data
                if self._speed is not None and termios.tcgetattr(master)[5] != self._speed:
                    self.misread += data  # the UART at another rate than the line's: framing errors, no command
                    continue
                buffer += data
                while b"\r" in buffer:
                    line, buffer = buffer.split(b"\r", 1)
                    self._line(line)
        except BaseException as exc:  # a physics error or a bug: keep it for the test that drove us
            self.error = exc
            raise

    def _frame(self) -> None:
        p, c, t = self.physics, self.physics.scene, self.physics.time
        for arm, ramp in self._ramps.items():
            p.data.ctrl[c.joint_actuators[arm]] = ramp.joints.at(t - ramp.t0)
            p.data.ctrl[c.gripper_actuator[arm]] = ramp.gap(t)
        p.advance(FRAME, "virtual SSC-32")

    def _hang_up(self) -> None:
        assert self._master is not None
        os.close(self._master)
        self._master = None

    def _line(self, line: bytes) -> None:
        self.lines.append(line)
        text = re.sub(rb"[ \t\n]", b"", line.upper())  # the firmware ignores spaces, tabs and line feeds
        tokens = list(_TOKEN.finditer(text))
        if not text or sum(len(m.group()) for m in tokens) != len(text):
            self.ignored.append(line)
            return
        servos: list[list] = []  # [channel, pulse, speed]
        time_ms = None
        reply = b""
        for m in tokens:
            tok = m.group()
            if tok == b"VER":
                reply += VERSION + b"\r"
            elif tok == b"Q":
                reply += b"+" if self.physics.time < self._move_end else b"."
            elif tok.startswith(b"QP"):
                channel = int(tok[2:])
                reply += bytes([min(255, self.pulse(channel) // 10) if channel < 32 else 0])
            elif tok.startswith(b"#"):
                servos.append([int(tok[1:]), None, None])
            elif servos and tok[:1] == b"P":
                servos[-1][1] = int(tok[1:])
            elif servos and tok[:1] == b"S":
                servos[-1][2] = int(tok[1:])
            elif servos and tok[:1] == b"T":
                time_ms = int(tok[1:])
            else:
                self.ignored.append(line)
                return
        if servos:
            if any(ch > 31 or pw is None or (pw and not 500 <= pw <= 2500) for ch, pw, _ in servos):
                self.ignored.append(line)
                return
            with self._lock:
                self._move(servos, time_ms)
        if reply:
            self._reply(reply)

    def _reply(self, reply: bytes) -> None:
        with self._lock:
            if self._faults.get("no_reply", 0) > 0:
                self._faults["no_reply"] -= 1
                return
            if self._faults.get("garble", 0) > 0:
                self._faults["garble"] -= 1
                # 2550 us to QP, neither '.' nor '+' to Q, not ASCII to VER (whose end is kept)
                reply = bytes(b if b == 13 else 0xFF for b in reply)
        try:
            os.write(self._master, reply)  # type: ignore[arg-type]  # replies come from the serving thread
        except OSError:
            pass

    def _move(self, servos: list[list], time_ms: int | None) -> None:
        """Run a group move as the firmware does, then hand each arm's new pulses to its servo model."""
        if self._faults.get("stuck_channel", 0) > 0 and any(ch == self._stuck for ch, _, _ in servos):
            self._faults["stuck_channel"] -= 1
            servos = [s for s in servos if s[0] != self._stuck]  # its output keeps the pulse it had
        t = self.physics.time
        duration = (time_ms or 0) / 1000.0
        for channel, pulse, speed in servos:
            now = self._channels[channel].at(t)
            if pulse and now and speed:
                duration = max(duration, abs(pulse - now) / speed)
        for channel, pulse, _ in servos:
            now = self._channels[channel].at(t)
            self._channels[channel] = _Channel(start=now or pulse, target=pulse, t0=t, t1=t + duration)
        self._move_end = t + duration
        if self._faults.get("close_mid_move", 0) > 0 and duration > 0:
            self._faults["close_mid_move"] -= 1
            self._close_at = t + duration / 2
        moved_arms = {self._arm_of[ch][0] for ch, _, _ in servos if ch in self._arm_of}
        for arm in sorted(moved_arms):
            self._command_arm(arm, t, duration)

    def _command_arm(self, arm: int, t: float, duration: float) -> None:
        servos, cell = self.physics.servos[arm], self.physics.scene
        channels = self.config.servos.channels.left if arm == 0 else self.config.servos.channels.right
        ramp = self._ramps.get(arm)
        if ramp is not None and t < ramp.t0 + ramp.joints.duration:
            servos.interrupt(ramp.joints, t - ramp.t0)  # a new move takes over from where the last one is
        # A channel without pulses holds the setpoint it has (see the module docstring).
        held = np.rint(servos.pulse_mid + (servos.motor - servos.offset - servos.mid) * servos.us_per_rad)
        pulses = np.array(
            [self._channels[ch].target or held[i] for i, ch in enumerate(channels[: len(JOINTS)])], dtype=np.int64
        )
        joints = servos.command_pulses(pulses, duration, self._rng)
        gap0 = float(self.physics.data.ctrl[cell.gripper_actuator[arm]])
        grip = self._channels[channels[len(JOINTS)]].target
        opening = self.config.arm.gripper_opening
        gap1 = (
            gap0
            if grip == 0
            else float(np.clip(self.calibration.arms[arm].gripper.fraction_of(grip), 0.0, 1.0) * opening)
        )
        gap_time = max(duration, abs(gap1 - gap0) / opening * GRIPPER_STROKE_TIME)
        self._ramps[arm] = _ArmRamp(t0=t, joints=joints, gap0=gap0, gap1=gap1, gap_time=gap_time)


class VirtualCamera(CellCamera, Camera):
    """The physics cell's `top` camera as deploy's camera: rendered frames of the (virtual) table."""
