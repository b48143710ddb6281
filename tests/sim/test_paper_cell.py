"""paper_cell: its draws sit at the hardware's published figures; the effects it added leave every other preset
as it was."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from dualarm_sim.config import load_config
from dualarm_sim.physics.randomization import Distribution, Preset, load_preset
from dualarm_sim.physics.rendering import _normals, camera_noise
from dualarm_sim.sensing.sensing_model import SensingModel

US_PER_DEG = 2000.0 / 180.0  # the SSC-32's 500..2500 us over 180 deg (cell.toml)
BASELINE = 0.050  # m, the D435's stereo baseline
TABLE_Z = 0.75  # m, cell.toml's camera above the table

# name -> the published figure's bounds (in the parameter's unit) a draw must sit in, and where it comes from.
PUBLISHED = {
    "servo.deadband_us": (6.0, 10.0, "HS-422 datasheet: 8 us"),
    "servo.move_noise_deg": (0.8, 1.4, "Pololu forum: about 1.1 deg SD over repeated 10 deg steps"),
    "servo.backlash_deg": (1.5, 3.0, "about 3 deg of reverse command, less the 0.72 deg dead band"),
    "servo.speed_scale": (0.76, 1.0, "HS-422 datasheet: 0.21 s at 4.8 V .. 0.16 s at 6 V per 60 deg"),
    "servo.torque_scale": (0.8, 1.0, "HS-422 datasheet: 3.3 .. 4.1 kg cm"),
    "servo.calibration_offset_deg": (-15 / US_PER_DEG, 15 / US_PER_DEG, "a few us of centre pulse"),
    "geometry.link_error_mm": (-5.0, 5.0, "as built, a few mm off Lynxmotion's drawings"),
    "camera.depth_unit_mm": (1.0, 1.0, "the D435's depth unit"),
}


@pytest.fixture(scope="module")
def draws():
    preset = load_preset("paper_cell")
    rng = np.random.default_rng(0)
    return [preset.draw(rng) for _ in range(200)]


def test_paper_cell_draws_sit_at_the_published_figures(draws):
    cell = load_config()
    for name, (lo, hi, source) in PUBLISHED.items():
        values = np.concatenate([v[name] for v in draws])
        assert values.min() >= lo - 1e-9 and values.max() <= hi + 1e-9, f"{name} left {source}"
        assert values.max() > values.min() or lo == hi, f"{name} is not randomized ({source})"
    # Intel's D400 RMS = Z^2 s / (f B): about 2.0 .. 2.3 mm at 0.75 m.
    at_table = np.array([v.first("camera.depth_rms_at_1m_mm") for v in draws]) * TABLE_Z**2
    assert 2.0 <= at_table.min() and at_table.max() <= 2.3
    assert all(v.first("camera.depth_noise_mm") == 0.0 for v in draws)  # the Z^2 law replaces white noise
    # The invalid band: f B / Z px, f of cell.toml's camera, Z from the table to a block's top.
    f = 0.5 * cell.camera.height / math.tan(0.5 * cell.camera.fovy)
    band = np.array([v.first("camera.invalid_band_px") for v in draws])
    assert f * BASELINE / TABLE_Z - 0.5 <= band.min() and band.max() <= f * BASELINE / (TABLE_Z - 0.05) + 0.5
    # Lynxmotion's AL5A code: humerus 95.25 mm, forearm 107.95 mm; the true arm within a few mm of it.
    for i, published in ((0, 0.09525), (1, 0.10795)):
        nominal = (cell.arm.humerus, cell.arm.forearm)[i]
        true = nominal + 1e-3 * np.array([v["geometry.link_error_mm"][i] for v in draws])
        assert np.abs(true - published).max() <= 0.005


# Digests of nominal's and wide's first three draws from seed 7 (the parameters each names) and of the
# depth frame camera_noise made of the first draw, measured before the D435's published effects were added.
BEFORE = {"nominal": "30c79a070fa58790", "wide": "8f11b35d5012d74b"}


@pytest.mark.parametrize("name", BEFORE)
def test_nominal_and_wide_draw_render_and_sense_as_before(name):
    preset = load_preset(name)
    rng = np.random.default_rng(7)
    variations = [preset.draw(rng) for _ in range(3)]
    digest = hashlib.sha256()
    for v in variations:
        for key in sorted(preset.distributions):
            digest.update(np.asarray(v[key], float).tobytes())
    assert digest.hexdigest()[:16] == BEFORE[name]
    v = variations[0]
    for key in ("camera.depth_rms_at_1m_mm", "camera.depth_unit_mm", "camera.invalid_band_px"):
        assert v.first(key) == 0.0
    frame = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    depth = (0.7 + 0.05 * np.random.default_rng(2).random((48, 64))).astype(np.float32)
    rng, replay = np.random.default_rng(3), np.random.default_rng(3)
    for _ in range(2):  # two frames in turn: the first drew nothing more than it did before
        _, noisy = camera_noise(frame, depth, v, rng)
        _normals(frame.shape, replay)  # the colour frame's draw comes first
        before = depth + _normals(depth.shape, replay) * np.float32(1e-3 * v.first("camera.depth_noise_mm"))
        assert noisy is not None and np.array_equal(noisy, before)
    model = SensingModel.unfitted(v)
    assert model.block.between_std == model.goal.between_std == model.gripper.between_std == (0.0, 0.0, 0.0)


def fixed(**values: float):
    return Preset("test", {k.replace("__", "."): Distribution("fixed", value=x) for k, x in values.items()}).draw(
        np.random.default_rng(0)
    )


def test_the_d435_depth_error_grows_as_z_squared_in_whole_units_with_no_depth_in_the_left_band():
    depth = np.full((480, 640), 0.75, np.float32)
    depth[240:] = 1.5
    v = fixed(camera__depth_rms_at_1m_mm=3.6, camera__depth_unit_mm=1.0, camera__invalid_band_px=42)
    _, noisy = camera_noise(np.zeros((480, 640, 3), np.uint8), depth, v, np.random.default_rng(0))
    assert noisy is not None
    assert (noisy[:, :42] == 0).all() and (noisy[:, 42:] > 0).all()
    near, far = noisy[:240, 42:], noisy[240:, 42:]
    assert np.std(near) == pytest.approx(3.6e-3 * 0.75**2, rel=0.1)  # 1 mm steps on a 2 mm sigma
    assert np.std(far) == pytest.approx(3.6e-3 * 1.5**2, rel=0.05)  # four times as far off at twice Z
    assert np.allclose(np.rint(noisy * 1e3), noisy * 1e3, atol=1e-3)  # whole millimetres


def test_the_unfitted_sensing_keeps_a_cells_lasting_error_that_averaging_frames_does_not_shrink():
    model = SensingModel.unfitted(fixed(sensing__position_bias_mm=2.0, sensing__yaw_bias_deg=1.5))
    assert model.block.between_std == model.goal.between_std == (2.0, 2.0, 1.5)
    rng = np.random.default_rng(0)
    biases = np.array([model.block.bias("block", rng) for _ in range(4000)])
    assert np.degrees(biases[:, 2].std()) == pytest.approx(1.5, rel=0.05)
