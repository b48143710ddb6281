"""Camera calibration on rendered frames: a camera mounted off is found, and vision measures right again."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm_sim.errors import ConfigError
from dualarm_sim.perception.block import BlockDetector
from dualarm_sim.perception.camera_fit import CameraCalibrationError, calibrate, fit_camera, marks
from hardware.camera_calibration import calibration_toml, load_camera_calibration, mounted_off

pytestmark = [pytest.mark.physics, pytest.mark.render]

OFFSET = np.array([0.012, -0.008, 0.015])  # m: the camera's mount, off cell.toml's position
HELD_OUT = [((0.03, -0.02), 0.4), ((-0.12, 0.1), -1.2), ((0.15, 0.12), 2.5), ((-0.05, -0.15), 0.9)]


@pytest.fixture(scope="module")
def mounted(cell):
    physics, camera = mounted_off(cell, OFFSET)  # renders the true mount; believes cell.toml's
    yield physics, camera, physics.truth
    camera.close()


def _median_error_mm(detector, camera, physics) -> float:
    errors = []
    for xy, yaw in HELD_OUT:
        physics.reset(xy, yaw)
        errors.append(1e3 * np.linalg.norm(detector.detect(camera.read()).xy - physics.block_pose().xy))
    return float(np.median(errors))


def test_calibration_finds_the_camera_and_vision_measures_right_again(cell, mounted, tmp_path):
    physics, camera, truth = mounted
    nominal = BlockDetector(camera.model, cell)
    before = _median_error_mm(nominal, camera, physics)
    assert before > 8.0  # a camera 12 mm off moves every measurement by about that much
    points = marks(cell, 9)
    fitted, rms = calibrate(camera, cell, lambda k, xy: physics.reset(xy, 0.7 * k), points)
    assert rms < 0.5
    assert np.allclose(fitted.position, truth.camera.position, atol=[1e-3, 1e-3, 3e-3])
    path = tmp_path / "camera.toml"
    path.write_text(calibration_toml(fitted, rms, len(points), "test"))
    loaded = load_camera_calibration(path, cell)
    assert np.allclose(loaded.position, fitted.position, atol=1e-6) and loaded.fovy == pytest.approx(fitted.fovy)
    after = _median_error_mm(BlockDetector(loaded, cell), camera, physics)
    assert after < 1.0, (before, after)


def test_marks_that_no_level_camera_explains_are_refused(cell):
    from dualarm_sim.perception.camera_model import CameraModel

    nominal = CameraModel.from_config(cell)
    points = marks(cell, 6, lambda xy: True)
    pixels = nominal.project(np.column_stack([points, np.full(len(points), cell.block.size[2])]))
    pixels[2] += [25.0, -10.0]  # the block was not on its mark
    with pytest.raises(CameraCalibrationError, match="do not fit a level camera"):
        fit_camera(nominal, points, pixels, cell.block.size[2])
    with pytest.raises(CameraCalibrationError, match="at least 4"):
        fit_camera(nominal, points[:3], pixels[:3], cell.block.size[2])


@pytest.mark.parametrize(
    "text, message",
    [
        ("[camera]\nfovy_deg = 42.0\n", "missing field 'camera.position_mm'"),
        ("[camera]\nposition_mm = [0, 0, 600]\nfovy_deg = 400\n", "'camera.fovy_deg' must be <= 120"),
        ("[camera]\nposition_mm = [0, nan, 600]\nfovy_deg = 42\n", r"'camera.position_mm\[1\]' must be finite"),
        ("[camera]\nposition_mm = [0, 0]\nfovy_deg = 42\n", "'camera.position_mm' must have 3 entries"),
        ("fovy_deg = 42\n", "unknown key 'fovy_deg'"),
    ],
)
def test_a_bad_camera_calibration_file_names_what_is_wrong(cell, tmp_path, text, message):
    path = tmp_path / "camera.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_camera_calibration(path, cell)


def test_calibrate_camera_on_the_virtual_cell_reports_the_mount_offset(tmp_path):
    import json
    import subprocess
    import sys

    run = [sys.executable, "-m", "dualarm_sim.cli", "calibrate-camera", "--virtual"]
    proc = subprocess.run(
        [*run, "--camera-offset", "12,-8,15", "--marks", "6", "--out", "cam.toml", "--json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert np.allclose(out["shift_from_cell_mm"], [12, -8, 15], atol=[1, 1, 3]) and len(out["marks"]) == 6
    from dualarm_sim.config import load_config
    from hardware.camera_calibration import read_camera_calibration

    assert read_camera_calibration(tmp_path / "cam.toml").cell_hash == load_config().hash  # doctor checks it
    bad = subprocess.run([*run, "--camera-offset", "12,-8"], capture_output=True, text=True, cwd=tmp_path)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert "argument --camera-offset: must be X,Y,Z" in bad.stderr
