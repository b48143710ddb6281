"""The virtual SSC-32: the unmodified driver on a pty moves the MuJoCo cell's servos, and each fault the
virtual cell injects reaches the caller as the project's clear error."""

from __future__ import annotations

import dataclasses
import math
import os
import stat
import time

import numpy as np
import pytest

from dualarm_sim.config import JOINTS
from dualarm_sim.physics.servo import ArmServos
from hardware.calibration import load_calibration
from hardware.errors import GarbledReplyError, NoReplyError, PortBusyError, PortLostError
from hardware.servo_arms import ServoArms
from hardware.ssc32 import SSC32
from hardware.virtual_cell import VirtualSSC32

pytestmark = pytest.mark.physics

DEADBAND_US = 8.0


@pytest.fixture(scope="module")
def deadband_cell(cell):
    """The nominal cell with a real servo's deadband (an HS-422's 8 us)."""
    servo = dataclasses.replace(cell.physics.servo, deadband_us=DEADBAND_US)
    return dataclasses.replace(cell, physics=dataclasses.replace(cell.physics, servo=servo))


@pytest.fixture(scope="module")
def rig(deadband_cell):
    """The virtual SSC-32 and a driver connected to it, both arms' servos homed to their park pulses."""
    calibration = load_calibration(deadband_cell)
    with VirtualSSC32(deadband_cell, calibration) as virtual:
        driver = SSC32(calibration.driver_config(virtual.port, deadband_cell.physics.servo.speed, reply_timeout=0.05))
        driver.connect()
        assert all(driver.position(ch) is None for ch in driver.config.limits)  # powered up: no pulses
        for arm in (0, 1):
            driver.home(calibration.pulses(arm, virtual.physics.servos[arm].output, gap=0.03))
        driver.wait()
        yield virtual, driver, calibration
        driver.disconnect()
    assert virtual.error is None


def _move_arm(driver, calibration, arm: int, q, gap: float, time_ms: int | None = None) -> dict[int, int]:
    targets = calibration.pulses(arm, q, gap)
    driver.move(targets, time_ms)
    driver.wait()
    return targets


def _settle(virtual, seconds: float = 0.6) -> None:
    """Let the simulated joints catch up with their servos' setpoints (the SSC-32 reports done before)."""
    until = virtual.physics.time + seconds
    while virtual.physics.time < until:
        assert virtual.running
        time.sleep(0.02)


def test_the_driver_opens_the_virtual_port_as_a_serial_device(rig):
    virtual, driver, _ = rig
    assert virtual.port.startswith("/dev/") and stat.S_ISCHR(os.stat(virtual.port).st_mode)
    assert driver.firmware == "SSC32-V2.50USB"
    assert virtual.lines[:2] == [b"VER", b"QP0 QP1 QP2 QP3 QP4 QP5 QP16 QP17 QP18 QP19 QP20 QP21"]
    assert virtual.ignored == []


def test_virtual_ssc32_moves_each_simulated_servo_to_the_commanded_pulse_within_the_deadband(rig, cell):
    virtual, driver, calibration = rig
    arm = 0
    start = virtual.servo_pulses(arm)
    q = virtual.physics.servos[arm].output + np.radians([25.0, -12.0, 18.0, -9.0, 30.0])
    targets = _move_arm(driver, calibration, arm, q, gap=0.012)
    _settle(virtual)
    # The servos' motors stop where the deadband lets them: short, on the side they came from.
    commanded = np.array([targets[ch] for ch in cell.servos.channels.left[: len(JOINTS)]], dtype=float)
    reached = virtual.servo_pulses(arm)
    error = reached - commanded
    assert np.all(np.abs(error) <= DEADBAND_US / 2 + 1e-9), error
    assert np.all(np.sign(error) == -np.sign(commanded - start)), (error, commanded - start)
    # The base turns about the vertical, so gravity does not bend it: the joint itself is there too.
    us_per_deg = calibration.arms[arm].base.us_per_rad * math.pi / 180
    base_error_us = (math.degrees(virtual.joint_angles(arm)[0]) - math.degrees(q[0])) * us_per_deg
    assert abs(base_error_us) <= DEADBAND_US / 2 + 1.5
    # QP reads the firmware's pulses at 10 us resolution; the gripper's gap follows its calibration.
    assert driver.query_pulses(sorted(targets)) == {ch: 10 * (p // 10) for ch, p in targets.items()}
    gripper = virtual.physics.scene.gripper_actuator[arm]
    assert virtual.physics.data.ctrl[gripper] == pytest.approx(0.012, abs=5e-5)


def test_a_move_smaller_than_half_the_deadband_leaves_the_servo_where_it_is(rig, cell):
    virtual, driver, _ = rig
    channel, elbow = cell.servos.channels.right[2], 2
    before = virtual.servo_pulses(1)
    pulse = round(before[elbow])
    driver.move({channel: pulse + 3})
    driver.wait()
    assert virtual.servo_pulses(1)[elbow] == before[elbow]
    driver.move({channel: pulse + 40})
    driver.wait()
    assert virtual.servo_pulses(1)[elbow] == pytest.approx(pulse + 40 - DEADBAND_US / 2)


def test_q_reports_the_move_in_progress_and_qp_the_pulses_on_their_way(rig, cell):
    _, driver, _ = rig
    channel = cell.servos.channels.right[4]  # the right wrist roll: nothing in its way
    start = driver.query_pulses([channel])[channel]
    move = driver.move({channel: start + 300}, time_ms=600)
    assert move.time_ms == 600
    assert driver.is_moving()
    seen = []
    while driver.is_moving():
        seen.append(driver.query_pulses([channel])[channel])
    assert seen == sorted(seen) and start < seen[len(seen) // 2] < start + 300
    assert driver.query_pulses([channel])[channel] == start + 300


def test_the_same_move_through_the_hardware_path_and_the_servo_model_ends_alike(cell):
    """The hook the virtual cell drives: command_pulses(pulse_of(q)) is command(q), and min_duration holds."""
    q0 = np.radians([0.0, 90.0, -90.0, 0.0, 0.0])
    a, b = ArmServos(cell, 0, q0), ArmServos(cell, 0, q0)
    q = q0 + np.radians([20.0, -5.0, 5.0, 10.0, -30.0])
    move_a, move_b = a.command(q), b.command_pulses(a.pulse_of(q))
    assert np.array_equal(move_a.end, move_b.end) and move_a.duration == move_b.duration > 0
    slow = ArmServos(cell, 0, q0).command_pulses(a.pulse_of(q), min_duration=2.0)
    assert slow.duration == 2.0 and np.array_equal(slow.end, move_a.end)


def test_hardware_cell_writes_joint_targets_and_reads_back_what_the_controller_holds(cell):
    with VirtualSSC32(cell) as virtual, ServoArms(cell, virtual.port, reply_timeout=0.05) as hardware:
        for arm in (0, 1):
            hardware.home(arm, virtual.physics.servos[arm].output, gap=0.03)
        q = virtual.physics.servos[1].output + np.radians([-30.0, -20.0, 15.0, 5.0, 45.0])
        move = hardware.write(1, q, gap=0.01)
        assert move.time_ms > 0
        hardware.wait()
        got, gap = hardware.read(1)
        resolution = 10.5 / hardware.calibration.arms[1].base.us_per_rad  # QP's 10 us, and rounding to 1 us
        assert np.all(np.abs(got - q) <= resolution) and gap == pytest.approx(0.01, abs=5e-4)
        _settle(virtual)
        assert abs(virtual.joint_angles(1)[0] - q[0]) < math.radians(0.2)  # the simulated base got there
    assert virtual.error is None


# -- faults --------------------------------------------------------------------------------------


def test_a_port_held_by_the_driver_is_busy_for_a_second_one(rig):
    _, driver, _ = rig
    with pytest.raises(PortBusyError):
        SSC32(driver.config).connect()


@pytest.mark.parametrize("fault, error", [("garble", GarbledReplyError), ("no_reply", NoReplyError)])
def test_an_injected_reply_fault_is_a_clear_error_from_every_query(rig, fault, error):
    virtual, driver, _ = rig
    virtual.inject(fault)
    try:
        for query in (driver.is_moving, lambda: driver.query_pulses([0, 1]), driver.version):
            with pytest.raises(error, match=rf"{virtual.port}: .*3 tries"):
                query()
    finally:
        virtual.clear_faults()
    assert driver.is_moving() is False  # the link is fine again


def test_a_single_bad_reply_is_retried_away(rig):
    virtual, driver, _ = rig
    virtual.inject("garble", count=1)
    assert driver.version() == "SSC32-V2.50USB"
    virtual.inject("no_reply", count=2)
    assert driver.is_moving() is False


def test_the_port_closing_mid_move_is_a_port_lost_error(cell):
    calibration = load_calibration(cell)
    with VirtualSSC32(cell, calibration) as virtual:
        driver = SSC32(calibration.driver_config(virtual.port, cell.physics.servo.speed, reply_timeout=0.05))
        driver.connect()
        parked = calibration.pulses(0, virtual.physics.servos[0].output)
        driver.home(parked)
        virtual.inject("close_mid_move")
        channel = cell.servos.channels.left[0]
        targets = dict(parked)
        targets[channel] += 200
        driver.move(targets, time_ms=400)
        with pytest.raises(PortLostError, match=rf"{virtual.port}: lost the SSC-32"):
            driver.wait()
        # The driver sees the port gone before the firmware thread has returned: wait for it to end.
        assert not driver.is_connected and virtual.wait_stopped(5.0)
        assert parked[channel] + 50 < virtual.pulse(channel) < targets[channel] - 50  # halfway through the move
