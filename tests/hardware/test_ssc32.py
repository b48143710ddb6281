"""The SSC-32 driver: the exact bytes it sends through a real pty, its reply parsers, and its safety limits."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scripted_ssc32 import ScriptedSSC32, config, limits

from dualarm_sim.config import JOINTS
from hardware.calibration import SERVOS, load_calibration
from hardware.errors import (
    GarbledReplyError,
    HardwareError,
    LimitError,
    NoReplyError,
    PortBusyError,
    PortError,
    PortNotFoundError,
    PulseLimitError,
    ReplyError,
    SpeedLimitError,
)
from hardware.ssc32 import SSC32, SSC32Config, parse_movement_status, parse_pulses, parse_version


def connected(peer: ScriptedSSC32, **options) -> SSC32:
    driver = SSC32(config(peer.port, **options))
    driver.connect()
    return driver


def sent_after_connect(peer: ScriptedSSC32, driver: SSC32) -> list[bytes]:
    driver.is_moving()  # a round trip: the peer has read everything sent before it
    return peer.lines()[2:-1]


# -- the bytes on the wire -----------------------------------------------------------------------


def test_connect_asks_the_version_then_every_channels_pulse_in_one_line(scripted):
    scripted.pulses = {0: 1500, 1: 1200, 2: 2500}
    with SSC32(config(scripted.port)) as driver:
        assert driver.firmware == "SSC32-V2.50USB"
        assert [driver.position(ch) for ch in (0, 1, 2)] == [1500, 1200, 2500]
        driver.is_moving()
    assert bytes(scripted.raw) == b"VER\rQP0 QP1 QP2\rQ\r"


def test_group_move_is_one_line_with_each_servos_speed_limit_and_the_move_time(scripted):
    scripted.pulses = {0: 1500, 1: 1500, 2: 1500}
    driver = connected(scripted)
    move = driver.move({2: 1400, 0: 1600}, time_ms=500)
    assert move.command == b"#0P1600S2000#2P1400S2000T500\r"
    assert sent_after_connect(scripted, driver) == [b"#0P1600S2000#2P1400S2000T500"]


def test_move_time_is_lengthened_so_no_servo_exceeds_its_speed_limit(scripted):
    scripted.pulses = {0: 1500, 1: 1500, 2: 1500}
    driver = connected(scripted)
    # 1000 us at 2000 us/s: 500 ms, plus QP's 10 us resolution of where the servo started
    assert driver.move({0: 2500}, time_ms=100).time_ms == 505
    assert driver.move({0: 1500, 1: 1600}, time_ms=100).time_ms == 500  # now it starts where we sent it
    assert driver.move({0: 1600}, time_ms=900).time_ms == 900  # a slower move is left as asked
    assert driver.move({0: 1600}).time_ms == 0
    assert sent_after_connect(scripted, driver) == [
        b"#0P2500S2000T505",
        b"#0P1500S2000#1P1600S2000T500",
        b"#0P1600S2000T900",
        b"#0P1600S2000T0",
    ]


def test_home_sends_bare_pulses_and_servos_off_sends_pulse_zero(scripted):
    driver = connected(scripted)
    assert [driver.position(ch) for ch in (0, 1, 2)] == [None, None, None]  # QP 0: the servos are off
    driver.home({1: 1500, 0: 700})
    driver.servos_off()
    assert sent_after_connect(scripted, driver) == [b"#0P700#1P1500", b"#0P0#1P0#2P0"]
    assert driver.position(0) is None


def test_queries_read_their_replies(scripted):
    scripted.pulses = {0: 1500, 2: 2500}
    driver = connected(scripted)
    assert driver.query_pulses([2, 1, 0]) == {2: 2500, 1: 0, 0: 1500}
    assert driver.version() == "SSC32-V2.50USB"
    assert driver.is_moving() is False
    scripted.moving = True
    assert driver.is_moving() is True
    assert scripted.lines()[-4:] == [b"QP2 QP1 QP0", b"VER", b"Q", b"Q"]


def test_wait_polls_until_the_move_is_over(scripted):
    scripted.pulses = {0: 1500}
    driver = connected(scripted, poll_interval=0.005)
    scripted.replies = [b"+"] * 4  # the controller says the move is in progress to four Qs, then that it is over
    move = driver.move({0: 1520})
    driver.wait()
    assert scripted.replies == [] and scripted.lines()[-6:] == [move.command.rstrip(b"\r")] + [b"Q"] * 5


# -- the safety limits ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "pulses, error",
    [
        ({0: 2501}, PulseLimitError),
        ({0: 499}, PulseLimitError),
        ({0: 0}, PulseLimitError),  # P0 turns a servo off: only servos_off sends it
        ({0: 1500, 1: 3000}, PulseLimitError),  # one bad target stops the whole move
        ({0: 1500.0}, PulseLimitError),
        ({0: True}, PulseLimitError),
        ({7: 1500}, LimitError),
        ({}, LimitError),
    ],
)
def test_a_move_the_limits_refuse_raises_and_sends_nothing(scripted, pulses, error):
    scripted.pulses = {0: 1500, 1: 1500, 2: 1500}
    driver = connected(scripted)
    with pytest.raises(error):
        driver.move(pulses)
    with pytest.raises(error):
        driver.home(pulses)
    assert sent_after_connect(scripted, driver) == []


def test_a_servo_that_is_off_cannot_be_moved_at_a_speed_limit_until_homed(scripted):
    scripted.pulses = {0: 1500}  # channels 1 and 2 are off
    driver = connected(scripted)
    with pytest.raises(SpeedLimitError, match="channel 1: its servo is off"):
        driver.move({0: 1600, 1: 1500})
    driver.home({1: 1500})
    assert driver.move({0: 1600, 1: 1500}).time_ms == 55
    assert sent_after_connect(scripted, driver) == [b"#1P1500", b"#0P1600S2000#1P1500S2000T55"]


def test_a_move_too_slow_for_the_protocols_longest_time_raises(scripted):
    scripted.pulses = {0: 500}
    driver = connected(scripted, limits=limits(speed=10.0))
    with pytest.raises(SpeedLimitError, match="65535 ms"):
        driver.move({0: 2500})  # 2000 us at 10 us/s: 200 s
    with pytest.raises(LimitError):
        driver.move({0: 510}, time_ms=70_000)
    assert sent_after_connect(scripted, driver) == []


def test_limits_that_are_no_range_are_refused():
    with pytest.raises(LimitError):
        SSC32(SSC32Config(port="/dev/null", limits=limits(lo=2000, hi=1000)))
    with pytest.raises(LimitError):
        SSC32(SSC32Config(port="/dev/null", limits=limits(channels=(32,))))


@pytest.fixture(scope="module")
def cell_on_a_pty(cell):
    """The nominal calibration's driver, connected to a scripted SSC-32 with every servo at 1500 us."""
    calibration = load_calibration(cell)
    peer = ScriptedSSC32()
    peer.pulses = dict.fromkeys((*cell.servos.channels.left, *cell.servos.channels.right), 1500)
    driver = SSC32(calibration.driver_config(peer.port, cell.physics.servo.speed, reply_timeout=0.05))
    driver.connect()
    yield peer, driver, calibration
    driver.disconnect()
    peer.close()


@settings(max_examples=150, deadline=None)
@given(
    targets=st.lists(
        st.tuples(
            st.sampled_from((0, 1)),
            st.lists(st.one_of(st.floats(-1.3 * math.pi, 1.3 * math.pi), st.just(math.nan)), min_size=5, max_size=5),
            st.one_of(st.none(), st.floats(-0.01, 0.045)),
        ),
        min_size=1,
        max_size=8,
    )
)
def test_no_byte_sent_for_any_joint_targets_carries_a_pulse_outside_the_calibrated_limits(cell_on_a_pty, targets):
    peer, driver, calibration = cell_on_a_pty
    driver.is_moving()
    peer.raw.clear()  # the peer has answered that Q: nothing of it is still on its way
    sent = 0
    for arm, q, gap in targets:
        try:
            driver.move(calibration.pulses(arm, np.array(q), gap))
            sent += 1
        except PulseLimitError:
            pass
    driver.is_moving()
    moves = peer.lines()[:-1]
    assert len(moves) == sent
    bounds = {
        channel: (getattr(arm, name).pulse_min_us, getattr(arm, name).pulse_max_us)
        for arm, channels in zip(calibration.arms, calibration.channels, strict=True)
        for name, channel in zip(SERVOS, channels, strict=True)
    }  # straight from the file
    for line in moves:
        pulses = re.findall(rb"#(\d+)P(\d+)", line)
        assert pulses
        for channel, pulse in pulses:
            lo, hi = bounds[int(channel)]
            assert lo <= int(pulse) <= hi, line


def test_joint_targets_beyond_a_servos_limits_raise_naming_the_servo(cell):
    calibration = load_calibration(cell)
    q = np.radians([0.0, 90.0, -90.0, 0.0, 95.0])  # wrist_roll past +90 deg: 2556 us
    with pytest.raises(PulseLimitError, match="right wrist_roll: 95.00 deg needs a pulse of 2556 us"):
        calibration.pulses(1, q)
    with pytest.raises(PulseLimitError, match="left gripper"):
        calibration.pulses(0, None, gap=0.05)
    assert len(calibration.pulses(0, q[:4].tolist() + [0.0], gap=0.0)) == len(JOINTS) + 1


# -- the reply parsers ---------------------------------------------------------------------------


@given(st.binary(max_size=8))
def test_movement_status_parser_accepts_one_dot_or_plus_and_names_anything_else(reply):
    try:
        moving = parse_movement_status(reply)
    except ReplyError as exc:
        assert reply not in (b".", b"+")
        assert "Q" in str(exc)
        assert isinstance(exc, NoReplyError) == (reply == b"")
    else:
        assert reply == (b"+" if moving else b".")


@given(st.binary(max_size=16), st.lists(st.integers(0, 31), max_size=12))
def test_pulse_parser_gives_pulses_the_ssc32_can_send_or_a_reply_error(reply, channels):
    try:
        pulses = parse_pulses(reply, channels)
    except ReplyError as exc:
        assert "QP" in str(exc)
        if len(reply) < len(channels):
            assert isinstance(exc, NoReplyError)
        else:
            assert isinstance(exc, GarbledReplyError)
    else:
        assert len(reply) == len(channels)
        assert all(p == 0 or 500 <= p <= 2500 for p in pulses.values())
        assert [pulses[ch] for ch in channels] == [10 * b for b in reply] or len(set(channels)) < len(channels)


@given(st.binary(max_size=80))
def test_version_parser_gives_printable_text_or_a_reply_error(reply):
    try:
        text = parse_version(reply)
    except ReplyError as exc:
        assert "VER" in str(exc)
    else:
        assert reply.endswith(b"\r") and text and text.isprintable() and text.isascii()


def test_pulse_parser_reads_tenths_of_the_pulse_width():
    assert parse_pulses(bytes([150, 0, 50, 250]), [3, 4, 5, 6]) == {3: 1500, 4: 0, 5: 500, 6: 2500}
    with pytest.raises(GarbledReplyError, match="channel 4"):
        parse_pulses(bytes([150, 251]), [3, 4])


# -- the port and its faults ---------------------------------------------------------------------


def test_a_missing_port_is_a_clear_error(tmp_path):
    with pytest.raises(PortNotFoundError, match="no such serial port"):
        SSC32(config(str(tmp_path / "ttyUSB9"))).connect()


def test_a_port_held_by_another_driver_is_busy(scripted):
    first = connected(scripted)
    with pytest.raises(PortBusyError, match="busy"):
        SSC32(config(scripted.port)).connect()
    first.disconnect()
    connected(scripted).disconnect()  # free again


def test_a_silent_device_is_no_reply_and_names_the_port_and_baud_rate(scripted):
    scripted.silent = True
    driver = SSC32(config(scripted.port, retries=1))
    with pytest.raises(NoReplyError, match=rf"{scripted.port}.*2 tries.*9600 baud"):
        driver.connect()
    assert not driver.is_connected
    assert scripted.lines() == [b"VER", b"VER"]


def test_a_device_that_is_not_an_ssc32_is_refused(scripted):
    scripted.version = b"Arduino 1.0\r"
    with pytest.raises(HardwareError, match="not an SSC-32"):
        SSC32(config(scripted.port)).connect()


def test_a_query_is_retried_after_a_garbled_or_missing_reply(scripted):
    scripted.pulses = {0: 1500}
    driver = connected(scripted, retries=2)
    scripted.replies = [b"?", None]  # a garbled reply, then none, then the real one
    assert driver.is_moving() is False
    assert scripted.lines()[-3:] == [b"Q", b"Q", b"Q"]
    scripted.replies = [b"?", b"?", b"?"]
    with pytest.raises(GarbledReplyError, match="3 tries"):
        driver.is_moving()


def test_commands_need_a_connected_port(scripted):
    driver = SSC32(config(scripted.port))
    with pytest.raises(PortError, match="not connected"):
        driver.version()
