"""`dualarm doctor`: on the virtual cell every check passes, and each check fails, with its fix, when its part is
broken: no port, a wrong baud rate, a channel that reports another pulse, no camera, colour without depth, a
card not in view, a calibration made for another cell. One virtual cell (the real driver on a pty, the rendered
camera) serves every test that needs one; each test puts back what it broke."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image
from test_real_path_imports import ROOT, WITHOUT_SIMULATOR

from dualarm_sim.cli import main
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.eye import OBSERVATION_FRAMES, Eye
from hardware.calibration import CalibrationFile, format_calibration, load_calibration
from hardware.camera import STALE_FRAMES, Camera, open_camera
from hardware.camera_calibration import calibration_toml
from hardware.deploy.rig import VIRTUAL_REPLY_TIMEOUT_S
from hardware.doctor import CHECKS, VIRTUAL_GOAL, DoctorSettings, virtual_rig
from hardware.doctor_checks import (
    FAIL,
    PASS,
    SKIP,
    check_camera,
    check_camera_calibration,
    check_channels,
    check_goal_card,
    check_gripper_card,
    check_intrinsics,
    check_port,
    check_servo_calibration,
    check_ssc32,
)
from hardware.servo_arms import ServoArms

pytestmark = [pytest.mark.physics, pytest.mark.render]

OPTIONS = {"reply_timeout": VIRTUAL_REPLY_TIMEOUT_S}  # the virtual board is a thread of this loaded process
OTHER_CELL = "0123456789abcdef"


@pytest.fixture(scope="module")
def rig(cell):
    """The virtual cell doctor checks: its SSC-32 set to 9600 baud, the goal card laid in view."""
    with virtual_rig(cell, DoctorSettings(virtual=True, time_scale=8.0)) as rig:
        yield rig
    assert rig.ssc32.error is None


@pytest.fixture(scope="module")
def webcam(rig, tmp_path_factory):
    """`--camera opencv:PATH` of an image sequence of the virtual cell as it lies (the goal card laid, the arms
    parked): a colour camera without depth, through the real OpenCV driver. Its spec."""
    folder = tmp_path_factory.mktemp("webcam")
    Image.fromarray(rig.camera.read()).save(folder / "frame00.png")
    # the camera check's read and the goal card's look, each read skipping STALE_FRAMES
    for i in range(1, (STALE_FRAMES + 1) * (1 + OBSERVATION_FRAMES)):
        os.link(folder / "frame00.png", folder / f"frame{i:02d}.png")
    return f"opencv:{folder / 'frame%02d.png'}"


@pytest.fixture
def arms(rig, cell):
    """The arms on the virtual board, connected; the board's faults cleared afterwards."""
    arms = ServoArms(cell, rig.port, **OPTIONS)
    arms.connect()
    yield arms
    rig.ssc32.clear_faults()
    arms.disconnect()


class Covered(Camera):
    """The virtual camera with its lens covered: black colour frames, and depth of the cover 2 cm away."""

    has_depth = True

    def __init__(self, camera: Camera) -> None:
        self.model, self._camera = camera.model, camera

    def read_with_depth(self) -> tuple[np.ndarray, np.ndarray]:
        rgb, depth = self._camera.read_with_depth()
        assert depth is not None
        return np.zeros_like(rgb), np.full_like(depth, 0.02)

    def read(self) -> np.ndarray:
        return self.read_with_depth()[0]


# -- the serial line -------------------------------------------------------------------------------


def test_no_serial_port_fails_and_says_to_plug_it_in_or_name_it(tmp_path):
    missing = str(tmp_path / "ttyUSB0")
    check, port = check_port(missing, [{"device": "/dev/ttyS0", "description": "n/a", "usb": False}])
    assert (check.status, port) == (FAIL, None)
    assert missing in check.found and "/dev/ttyS0" in check.found and "--port" in check.fix
    check, port = check_port(None, [{"device": "/dev/ttyS0", "description": "n/a", "usb": False}])
    assert check.status == FAIL and "no USB serial port" in check.found and "plug in" in check.fix
    two = [{"device": f"/dev/ttyUSB{i}", "description": "FT232R", "usb": True} for i in (0, 1)]
    check, port = check_port(None, two)
    assert check.status == FAIL and "/dev/ttyUSB0, /dev/ttyUSB1" in check.found and "--port" in check.fix
    check, port = check_port(None, two[:1])
    assert (check.status, port) == (PASS, "/dev/ttyUSB0")
    ssc32 = check_ssc32(missing, 9600)
    assert ssc32.status == FAIL and "no such serial port" in ssc32.found and "--port" in ssc32.fix


def test_the_ssc32_answers_at_its_baud_rate_and_a_wrong_one_fails_naming_the_right_one(rig):
    assert rig.ssc32.baudrate == 9600
    right = check_ssc32(rig.port, 9600, **OPTIONS)
    assert right.status == PASS and "SSC32-V2.50USB at 9600 baud" in right.found
    misread = len(rig.ssc32.misread)
    wrong = check_ssc32(rig.port, 115200, **OPTIONS, retries=0)
    assert wrong.status == FAIL
    assert "no answer at 115200 baud" in wrong.found and "answers at 9600 baud" in wrong.found
    assert "--baud 9600" in wrong.fix
    assert len(rig.ssc32.misread) > misread  # the board got bytes at 115200 and could read none of them


def test_every_channel_of_both_arms_takes_a_pulse_and_reports_it_back(rig, arms, cell):
    for arm in (0, 1):
        check = check_channels(arms, arm, rig.pause)
        assert check.status == PASS, check
    # both arms are left parked: the pulses read back are the park pose's
    for arm in (0, 1):
        parked = arms.calibration.pulses(arm, _park(cell, arm), cell.arm.gripper_opening)
        assert arms.driver.query_pulses(sorted(parked)) == {ch: 10 * (p // 10) for ch, p in parked.items()}


def test_a_channel_that_reports_another_pulse_fails_naming_it(rig, arms, cell):
    stuck = cell.servos.channels.right[2]  # the right elbow
    rig.ssc32.inject("stuck_channel", channel=stuck)
    left, right = check_channels(arms, 0, rig.pause), check_channels(arms, 1, rig.pause)
    assert left.status == PASS
    assert right.status == FAIL and f"channel {stuck} (right elbow) was sent" in right.found
    assert "reports" in right.found and "cell.toml [servos.channels]" in right.fix
    assert right.found.count("channel ") == 1  # the five others took theirs


# -- the camera ------------------------------------------------------------------------------------


def test_the_virtual_camera_streams_colour_and_depth_at_the_cells_resolution(rig, cell):
    check = check_camera(rig.camera, cell)
    assert check.status == PASS and "colour and depth 640 x 480" in check.found


def test_a_camera_without_depth_fails_and_says_to_use_a_depth_camera(webcam, cell):
    with open_camera(webcam, cell) as camera:
        check = check_camera(camera, cell)
        assert check.status == FAIL and "no depth (OpenCVCamera)" in check.found and "--camera realsense" in check.fix
        assert check_goal_card(Eye(camera, cell)).status == PASS  # the goal card needs colour only


def test_doctor_on_a_serial_port_runs_without_mujoco_and_fails_what_the_cell_lacks(webcam, scripted):
    """The real path (`--port`, an OpenCV camera) in an interpreter without the simulator, against a board that
    answers VER but takes no pulse (QP reads 0), and a colour camera."""
    proc = subprocess.run(
        [sys.executable, "-c", WITHOUT_SIMULATOR, "doctor", "--port", scripted.port, "--camera", webcam, "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1, proc.stderr
    status = {c["name"]: c for c in json.loads(proc.stdout)["checks"]}
    assert status["serial port"]["status"] == PASS and status["SSC-32"]["status"] == PASS
    assert status["left arm channels"]["status"] == FAIL and "reports no pulse" in status["left arm channels"]["found"]
    assert status["camera"]["status"] == FAIL and "no depth" in status["camera"]["found"]
    assert status["goal card"]["status"] == PASS
    assert status["left gripper card"]["status"] == SKIP
    assert proc.stderr.startswith("dualarm doctor: the arms will move")


class Altered(Camera):
    """The virtual camera's frames changed by `alter(rgb, depth)`: another mode, a depth stream gone blank."""

    has_depth = True

    def __init__(self, camera: Camera, alter) -> None:
        self.model, self._camera, self._alter = camera.model, camera, alter

    def read_with_depth(self) -> tuple[np.ndarray, np.ndarray]:
        return self._alter(*self._camera.read_with_depth())


@pytest.mark.parametrize(
    "alter, found, fix",
    [
        (lambda rgb, depth: (rgb[::2, ::2], depth[::2, ::2]), "colour frames of 320 x 240", "width and height"),
        (lambda rgb, depth: (rgb, depth[::2, ::2]), "depth frames of 320 x 240", "rs.align"),
        (lambda rgb, depth: (rgb, np.full_like(depth, np.nan)), "depth at 0 %", "IR emitter"),
    ],
)
def test_a_camera_in_another_mode_or_without_depth_readings_fails_with_its_fix(rig, cell, alter, found, fix):
    check = check_camera(Altered(rig.camera, alter), cell)
    assert check.status == FAIL and found in check.found and fix in check.fix


def test_no_camera_fails_the_camera_and_skips_what_needs_it(tmp_path, capsys):
    code = main(["doctor", "--port", str(tmp_path / "ttyUSB0"), "--camera", f"opencv:{tmp_path / 'video0'}", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 1 and not report["ok"]
    status = {c["name"]: c for c in report["checks"]}
    assert status["serial port"]["status"] == FAIL and status["SSC-32"]["status"] == SKIP
    assert status["camera"]["status"] == FAIL and "no camera at OpenCV device" in status["camera"]["found"]
    assert all(status[name]["status"] == SKIP for name in ("camera intrinsics", "goal card", "left gripper card"))
    # on the real cell the nominal files are not a measurement of it
    assert status["servo calibration"]["status"] == FAIL and "dualarm calibrate" in status["servo calibration"]["fix"]
    assert status["camera calibration"]["status"] == FAIL


def test_intrinsics_off_cell_tomls_fail_with_the_field_to_write(cell):
    nominal = CameraModel.from_config(cell)
    assert check_intrinsics(nominal, cell, calibrated=False).status == PASS
    wider = dataclasses.replace(nominal, fovy=nominal.fovy * 1.03)
    check = check_intrinsics(wider, cell, calibrated=False)
    assert check.status == FAIL and "%" in check.found
    assert f"fovy_deg = {math.degrees(wider.fovy):.2f}" in check.fix
    # a lens off the image centre (as a D435's colour stream reports its own): a camera calibration takes it in
    off = SimpleNamespace(focal=nominal.focal, fovy=nominal.fovy, centre=nominal.centre + np.array([5.0, -1.0]))
    check = check_intrinsics(off, cell, calibrated=False)
    assert check.status == FAIL and "(+5.0, -1.0) px off the image centre" in check.found
    assert "dualarm calibrate-camera" in check.fix
    assert check_intrinsics(off, cell, calibrated=True).status == PASS


# -- the cards -------------------------------------------------------------------------------------


def test_a_goal_card_out_of_view_fails_and_says_to_lay_it_in_view(rig, cell):
    eye = Eye(rig.camera, cell)
    assert check_goal_card(eye).status == PASS
    try:
        rig.place_goal(np.array([0.0, 0.6]), 0.0)  # off the table's seen part
        check = check_goal_card(eye)
    finally:
        rig.place_goal(np.array(VIRTUAL_GOAL[0]), VIRTUAL_GOAL[1])
    assert check.status == FAIL and "not in view" in check.found and "lay the goal card" in check.fix


def test_a_gripper_card_the_camera_cannot_see_fails_and_the_arm_parks_again(rig, arms, cell):
    assert check_gripper_card(Eye(rig.camera, cell), arms, 0, rig.pause).status == PASS
    check = check_gripper_card(Eye(Covered(rig.camera), cell), arms, 1, rig.pause)
    assert check.status == FAIL and "not seen" in check.found and "right gripper's card" in check.fix
    parked = arms.calibration.pulses(1, _park(cell, 1), cell.arm.gripper_opening)
    assert arms.driver.query_pulses(sorted(parked)) == {ch: 10 * (p // 10) for ch, p in parked.items()}


def _park(cell, arm):
    from dualarm_sim.task.moves import park_pose

    return park_pose(cell, arm)


# -- the calibration files -------------------------------------------------------------------------


def test_a_servo_calibration_for_another_cell_fails_and_says_to_measure_this_one(cell, tmp_path):
    nominal = load_calibration(cell)
    check, calibration = check_servo_calibration(cell, None, nominal_is_true=True)
    assert check.status == PASS and calibration is not None
    check, _ = check_servo_calibration(cell, None, nominal_is_true=False)
    assert check.status == FAIL and "not measured on this cell" in check.found
    cases = {
        "other.toml": (OTHER_CELL, f"made for cell {OTHER_CELL}"),
        "unmarked.toml": ("", "records no cell hash"),
    }
    for name, (recorded, found) in cases.items():
        path = tmp_path / name
        path.write_text(format_calibration(CalibrationFile(*nominal.arms, cell_hash=recorded), "test"))
        check, calibration = check_servo_calibration(cell, path, nominal_is_true=False)
        assert check.status == FAIL and found in check.found and "dualarm calibrate" in check.fix
        assert calibration is None  # the arms are not moved through another cell's limits
    check, _ = check_servo_calibration(cell, tmp_path / "missing.toml", nominal_is_true=False)
    assert check.status == FAIL and "not found" in check.found
    mine = tmp_path / "mine.toml"
    mine.write_text(format_calibration(CalibrationFile(*nominal.arms, cell_hash=cell.hash), "test"))
    check, calibration = check_servo_calibration(cell, mine, nominal_is_true=False)
    assert check.status == PASS and calibration is not None and calibration.cell_hash == cell.hash


def test_a_camera_calibration_for_another_cell_fails_and_says_to_measure_this_one(cell, tmp_path):
    model = CameraModel.from_config(cell)
    assert check_camera_calibration(cell, None, nominal_is_true=True)[0].status == PASS
    assert check_camera_calibration(cell, None, nominal_is_true=False)[0].status == FAIL
    other, mine = tmp_path / "other.toml", tmp_path / "mine.toml"
    other.write_text(calibration_toml(model, 0.1, 9, "test", OTHER_CELL))
    mine.write_text(calibration_toml(model, 0.1, 9, "test", cell.hash))
    check, fitted = check_camera_calibration(cell, other, nominal_is_true=False)
    assert check.status == FAIL and f"made for cell {OTHER_CELL}" in check.found and fitted is None
    assert "dualarm calibrate-camera" in check.fix
    check, fitted = check_camera_calibration(cell, mine, nominal_is_true=False)
    assert check.status == PASS and fitted is not None


# -- the command -----------------------------------------------------------------------------------


def test_doctor_on_the_virtual_cell_passes_every_check_and_exits_0(capsys):
    code = main(["doctor", "--virtual", "--time-scale", "8", "--json"])
    out = capsys.readouterr().out
    report = json.loads(out)
    assert code == 0, out
    assert set(report) == {"ok", "virtual", "ports", "cameras", "checks", "failed"}
    assert report["ok"] and report["virtual"] and report["failed"] == []
    assert [c["name"] for c in report["checks"]] == list(CHECKS)
    assert all(c["status"] == PASS and c["found"] and not c["fix"] for c in report["checks"])
    assert any("virtual SSC-32" in p["description"] for p in report["ports"])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--virtual", "--camera", "realsense"], "--camera names the real cell's camera"),
        (["--preset", "wide"], "they need --virtual"),
        (["--virtual", "--port", "/dev/ttyUSB0"], "not allowed with argument"),
    ],
)
def test_doctor_refuses_flags_that_contradict_each_other_with_one_line_and_exit_2(argv, message, capsys):
    assert main(["doctor", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
