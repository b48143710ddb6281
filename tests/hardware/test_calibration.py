"""Servo calibration as data: the nominal map is the simulated servos' map, files are validated, and
`calibrate` measures a cell's map from the poses the user jogs its servos to."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from dualarm_sim.config import ARMS, JOINTS
from dualarm_sim.errors import ConfigError
from dualarm_sim.physics.servo import ArmServos
from hardware.calibration import (
    NOMINAL_CALIBRATION_PATH,
    REFERENCE_POSES,
    SERVOS,
    CalibrationAborted,
    CalibrationFile,
    calibrate,
    calibrate_on_port,
    format_calibration,
    load_calibration,
)
from hardware.errors import PulseLimitError
from hardware.ssc32 import SSC32, SSC32Config


def test_nominal_calibration_gives_the_simulated_servos_pulses_for_every_joint_angle(cell):
    calibration = load_calibration(cell)
    rng = np.random.default_rng(7)
    limits = np.array(cell.arm.joint_limits.as_rows())
    for arm in range(len(ARMS)):
        servos = ArmServos(cell, arm, limits.mean(axis=1))
        channels = cell.servos.channels.left if arm == 0 else cell.servos.channels.right
        qs = rng.uniform(limits[:, 0], limits[:, 1], size=(2000, len(JOINTS)))
        qs[:4] = limits.T.tolist() + [limits.mean(axis=1).tolist()] * 2  # the ends and the middle too
        for q in qs:
            pulses = calibration.pulses(arm, q)
            assert [pulses[ch] for ch in channels[: len(JOINTS)]] == servos.pulse_of(q).tolist()


def test_nominal_calibration_refuses_what_the_simulated_servos_would_clip(cell):
    calibration = load_calibration(cell)
    servos = ArmServos(cell, 0, np.zeros(len(JOINTS)))
    beyond = np.radians([0.0, 185.0, -90.0, 0.0, 0.0])  # the shoulder 5 deg past its limit
    assert servos.pulse_of(beyond)[1] == 2500  # the simulation clips ...
    with pytest.raises(PulseLimitError, match="left shoulder: 185.00 deg"):
        calibration.pulses(0, beyond)  # ... the hardware path refuses


def test_gripper_gap_maps_between_closed_and_open(cell):
    calibration = load_calibration(cell)
    g = calibration.arms[0].gripper
    channel = cell.servos.channels.left[len(JOINTS)]
    assert calibration.pulses(0, gap=0.0) == {channel: int(g.closed_us)}
    assert calibration.pulses(0, gap=cell.arm.gripper_opening) == {channel: int(g.open_us)}
    q, gap = calibration.angles(0, calibration.pulses(0, np.radians([10, 80, -70, 5, 0]), 0.016))
    assert np.allclose(np.degrees(q), [10, 80, -70, 5, 0], atol=0.1) and gap == pytest.approx(0.016, abs=1e-4)


def test_a_calibration_file_round_trips_through_its_writer(cell, tmp_path):
    nominal = load_calibration(cell)
    path = tmp_path / "cal.toml"
    path.write_text(format_calibration(CalibrationFile(*nominal.arms), "a copy"))
    assert load_calibration(cell, path) == nominal


def _edited(tmp_path, table: str, key: str, line: str | None):
    """nominal.toml with `key = ...` in [table] replaced by `line` (None: removed)."""
    text = NOMINAL_CALIBRATION_PATH.read_text()
    head, sep, rest = text.partition(f"[{table}]\n")
    body, nxt, tail = rest.partition("\n[")
    body, n = re.subn(rf"(?m)^{key} = .*$\n?", "" if line is None else line + "\n", body, count=1)
    assert n == 1
    path = tmp_path / "cal.toml"
    path.write_text(head + sep + body + nxt + tail)
    return path


@pytest.mark.parametrize(
    "table, key, line, message",
    [
        ("left.elbow", "offset_us", None, r"missing field 'left.elbow.offset_us'"),
        ("right.base", "us_per_rad", 'us_per_rad = "fast"', r"'right.base.us_per_rad' must be a number"),
        ("right.shoulder", "pulse_min_us", "pulse_min_us = 500.5", r"'right.shoulder.pulse_min_us' must be an integer"),
        ("left.wrist_roll", "pulse_max_us", "pulse_max_us = 400", r"'left.wrist_roll.pulse_min_us' must be below"),
        (
            "left.base",
            "pulse_max_us",
            "pulse_max_us = 2600",
            r"'left.base.pulse_max_us' must lie within the servos' travel",
        ),
        ("right.elbow", "offset_us", "offset_us = 2700.0", r"'right.elbow.offset_us' \(2700 us\) must lie within"),
        ("left.shoulder", "us_per_rad", "us_per_rad = 3.0", r"'left.shoulder.us_per_rad' must be at least 50"),
        ("right.gripper", "open_us", "open_us = 2000.0", r"'right.gripper.open_us' must differ"),
        ("left.base", "reference_deg", "reference_deg = 200.0", r"'left.base.reference_deg' must be <= 180 deg"),
        ("left.base", "offset_us", "offset_us = 1500.0\nchannel = 3", r"\[left.base\] unknown key 'channel'"),
    ],
)
def test_a_bad_calibration_file_is_an_error_naming_the_file_and_the_field(cell, tmp_path, table, key, line, message):
    path = _edited(tmp_path, table, key, line)
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(path))}: .*{message}"):
        load_calibration(cell, path)


def test_a_missing_calibration_file_is_an_error_naming_it(cell, tmp_path):
    with pytest.raises(ConfigError, match="cal.toml: servo calibration file not found"):
        load_calibration(cell, tmp_path / "cal.toml")


# -- calibrate ------------------------------------------------------------------------------------


def _real_cell(cell):
    """A cell unlike the nominal one: every zero off by a few degrees, the right elbow mounted reversed."""
    nominal = load_calibration(cell)
    arms = []
    for arm, cal in enumerate(nominal.arms):
        servos = {}
        for k, joint in enumerate(JOINTS):
            s = getattr(cal, joint)
            sign = -1.0 if (arm, joint) == (1, "elbow") else 1.0
            servos[joint] = dataclasses.replace(
                s,
                offset_us=s.offset_us + (-1) ** k * 7.0 * (k + 1) + 5.0 * arm,
                us_per_rad=sign * s.us_per_rad * (1.0 - 0.02 * (k + 1)),
            )
        servos["gripper"] = dataclasses.replace(cal.gripper, closed_us=1930.0 + arm, open_us=1080.0)
        arms.append(type(cal)(**servos))
    return dataclasses.replace(nominal, arms=tuple(arms))


class User:
    """Answers the jog prompts as a user watching the real cell would: jogs about, then settles on the pose."""

    JOGS = ("+", "--", "what?", "9000", None, "-25")  # None: 25 us past the pose

    def __init__(self, truth):
        self.truth, self.pose, self.jog, self.calls = truth, 0, 0, 0

    def __call__(self, prompt: str) -> str:
        self.calls += 1
        assert self.calls < 40 * len(REFERENCE_POSES), "the calibration keeps asking"
        arm, step = divmod(self.pose, len(REFERENCE_POSES))
        name, angle, _ = REFERENCE_POSES[step]
        servo = self.truth.arms[arm].gripper if name == "gripper" else self.truth.arms[arm].joints[JOINTS.index(name)]
        want = int(servo.pulse_of(angle if name == "gripper" else math.radians(angle)))
        if self.jog < len(self.JOGS):
            answer = self.JOGS[self.jog] or str(want + 25)
            self.jog += 1
            return answer
        now = int(re.search(r"(\d+) us\] > $", prompt).group(1))
        if now != want:
            return str(want)
        self.pose, self.jog = self.pose + 1, 0
        return ""


def test_calibrate_measures_the_map_of_the_servos_it_jogs_and_writes_a_loadable_file(cell, scripted, tmp_path):
    truth = _real_cell(cell)
    out = tmp_path / "measured.toml"
    said = []
    config = SSC32Config.for_calibration(scripted.port, cell, reply_timeout=0.05)
    with SSC32(config) as driver:
        result = calibrate(driver, cell, out, ask=User(truth), say=said.append)
    assert load_calibration(cell, out) == result
    assert result.cell_hash == cell.hash  # the file names the cell it measured (what `dualarm doctor` checks)
    rng = np.random.default_rng(3)
    limits = np.array(cell.arm.joint_limits.as_rows())
    for arm in range(len(ARMS)):
        for q in rng.uniform(limits[:, 0], limits[:, 1], size=(200, len(JOINTS))):
            try:
                expected = truth.pulses(arm, q)
            except PulseLimitError:
                continue
            got = result.pulses(arm, q)
            assert all(abs(got[ch] - p) <= 1 for ch, p in expected.items())
        assert result.arms[arm].gripper.closed_us == truth.arms[arm].gripper.closed_us
    assert result.arms[1].elbow.us_per_rad < 0 < result.arms[0].elbow.us_per_rad
    assert any("9000 us is outside the servos' travel" in s for s in said)
    # Every pulse sent while jogging was within the servos' travel, and the first to each servo was a home.
    sent = [line for line in scripted.lines() if line.startswith(b"#")]
    assert all(500 <= int(p) <= 2500 for line in sent for p in re.findall(rb"P(\d+)", line))
    first = {}
    for line in sent:
        first.setdefault(int(re.match(rb"#(\d+)", line).group(1)), line)
    assert len(first) == 2 * len(SERVOS) and all(b"T" not in line for line in first.values())


def test_calibrate_on_a_port_stops_without_writing_when_the_user_quits(cell, scripted, tmp_path):
    out = tmp_path / "measured.toml"
    with pytest.raises(CalibrationAborted):
        calibrate_on_port(scripted.port, cell, out, ask=lambda prompt: "q", say=lambda text: None, reply_timeout=0.05)
    assert not out.exists()
    assert scripted.lines()[:2] == [b"VER", b"QP0 QP1 QP2 QP3 QP4 QP5 QP16 QP17 QP18 QP19 QP20 QP21"]
    assert scripted.lines()[2] == b"#0P1500"  # the left base homed to the nominal guess of its first pose
