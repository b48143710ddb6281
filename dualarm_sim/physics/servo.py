"""Hobby servos as the SSC-32 drives them: from a joint target to the setpoint the joint really gets.

The chain, per servo, for one commanded move:

1. the joint target becomes an SSC-32 pulse, quantised to 1 us and clipped to
   the servo's travel (`pulse_of`); the pulse's centre is the middle of the
   joint's range, and `travel_deg` spans pulse_min_us .. pulse_max_us;
2. the servo turns to the angle that pulse means *to it*: its own calibration
   error shifts it by `calibration_offset_deg` (`angle_of`);
3. deadband: the servo's controller stops driving once the error is within
   half the deadband, so a move ends short of its aim by that much, on the
   side it came from, and a move smaller than that does not start;
4. per-move noise (`move_noise_deg`, 1 sigma) is added where the servo moved; the controller does not
   see it, so a pulse sent again (a held joint, each segment) moves nothing;
5. backlash: the gears' play lets the output shaft lag the motor by up to half the lash either way;
   the motor pushes it only from the side it turns to, so on a reversal the shaft stays put until
   the motor has crossed the play (the load's side is not modelled);
6. the motor turns at no more than `speed_deg_s`; the joints of one move are
   synchronised to the slowest, so the setpoints move linearly in joint space
   (a level gripper stays level on the way).

MuJoCo's position actuators then track the setpoint with the servo's stiffness
and torque limit (`torque_limit`, set on the actuators at composition), so
gravity sag and contact loads come from the physics, not from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from dualarm_sim.config import CellConfig


@dataclass(frozen=True)
class ServoMove:
    """The setpoint ramp of one move: linear from `start` to `end` (joint angles, rad) in `duration` s; the
    motors' own ramp, from `motor_start` to `motor_end`, takes the same time."""

    start: np.ndarray
    end: np.ndarray
    duration: float
    pulses: np.ndarray  # the SSC-32 pulses sent (us)
    motor_start: np.ndarray
    motor_end: np.ndarray

    def at(self, t: float) -> np.ndarray:
        return self.start + self._done(t) * (self.end - self.start)

    def motor_at(self, t: float) -> np.ndarray:
        return self.motor_start + self._done(t) * (self.motor_end - self.motor_start)

    def _done(self, t: float) -> float:
        return 1.0 if self.duration <= 0.0 else min(max(t / self.duration, 0.0), 1.0)


class ArmServos:
    """The five joint servos of one arm, with the state a move leaves behind (motor and shaft angles)."""

    def __init__(self, config: CellConfig, arm: int, q0: np.ndarray):
        s, model = config.servos, config.physics.servo
        limits = np.array(config.arm.joint_limits.as_rows())
        self.mid = limits.mean(axis=1)
        self.lo, self.hi = limits[:, 0], limits[:, 1]
        self.us_per_rad = (s.pulse_max_us - s.pulse_min_us) / s.travel
        self.pulse_mid = 0.5 * (s.pulse_min_us + s.pulse_max_us)
        self.pulse_range = (s.pulse_min_us, s.pulse_max_us)
        self.offset = np.array(model.calibration_offset[arm], dtype=float)
        self.deadband = model.deadband_us / self.us_per_rad  # rad
        self.backlash, self.noise, self.speed = model.backlash, model.move_noise, model.speed
        self.motor = np.array(q0, dtype=float)
        self.settled = self.motor.copy()  # where the controller reads the motor stopped (its noise unseen)
        self.shaft = self.motor.copy()  # the output, within half the lash of the motor

    def pulse_of(self, q: ArrayLike) -> np.ndarray:
        """The SSC-32 pulse (us, integer) the driver sends for joint angles q."""
        p = np.rint(self.pulse_mid + (np.asarray(q, dtype=float) - self.mid) * self.us_per_rad)
        return np.clip(p, *self.pulse_range).astype(np.int64)

    def angle_of(self, pulses: ArrayLike) -> np.ndarray:
        """Where each servo turns for a pulse: the nominal angle plus its calibration error."""
        return self.mid + (np.asarray(pulses, dtype=float) - self.pulse_mid) / self.us_per_rad + self.offset

    @property
    def output(self) -> np.ndarray:
        """The joint setpoint now: the output shaft, where the motor last pushed it through the play."""
        return self.shaft

    def interrupt(self, ramp: ServoMove, t: float) -> None:
        """Stop where `ramp` (this servo's last move) is at t s into it, as a new move takes over mid-way: the
        motor and shaft where the ramp has them, and the controller reading the motor there."""
        self.motor, self.shaft = ramp.motor_at(t), ramp.at(t)
        self.settled = self.motor.copy()

    def command(self, q: ArrayLike, rng: np.random.Generator | None = None) -> ServoMove:
        """Send joint targets q; returns the setpoint ramp the joints will follow."""
        return self.command_pulses(self.pulse_of(q), 0.0, rng)

    def command_pulses(
        self, pulses: ArrayLike, min_duration: float = 0.0, rng: np.random.Generator | None = None
    ) -> ServoMove:
        """Send SSC-32 pulses (us) as a timed group move: the ramp takes at least `min_duration` s.

        The path a pulse takes from the controller, for the virtual SSC-32 (hardware.virtual_cell),
        where the pulses and the move time come off the serial line instead of from joint targets.
        """
        start, motor_start = self.output, self.motor
        pulses = np.asarray(pulses, dtype=np.int64)
        aim = self.angle_of(pulses)
        # The controller compares the pulse with where it stopped as it reads it (half the band short, its
        # move noise unseen): a pulse sent again, as each segment of a move re-sends a held joint's, is no
        # error to it (the 1e-9 rad: that difference's rounding) and the servo stays, drawing no new noise.
        delta = aim - self.settled
        moving = np.abs(delta) > 0.5 * self.deadband + 1e-9
        sign = np.sign(delta)
        self.settled = np.where(moving, aim - 0.5 * self.deadband * sign, self.settled)
        motor = self.settled
        if self.noise > 0 and rng is not None:
            motor = motor + np.where(moving, rng.normal(0.0, self.noise, motor.shape), 0.0)
        motor = np.where(moving, motor, self.motor)
        travel = np.abs(motor - self.motor).max() if len(motor) else 0.0
        self.motor = motor
        self.shaft = np.clip(self.shaft, motor - 0.5 * self.backlash, motor + 0.5 * self.backlash)
        duration = max(float(travel / self.speed), float(min_duration))
        return ServoMove(start, self.output, duration, pulses, motor_start, motor)
