"""The presets against the hardware's published figures: nominal and paper_cell draw at them, wide around them, and
each says where its figures come from; the D435's depth error as Intel's Z^2 law."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from dualarm_sim.config import load_config
from dualarm_sim.physics.randomization import PRESET_DIR, Distribution, Preset, load_preset
from dualarm_sim.physics.rendering import camera_noise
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


def draws(name: str) -> list:
    preset = load_preset(name)
    rng = np.random.default_rng(0)
    return [preset.draw(rng) for _ in range(200)]


@pytest.mark.parametrize("name", ["nominal", "paper_cell"])
def test_the_nominal_and_paper_cells_draw_at_the_published_figures(name):
    cell, variations = load_config(), draws(name)
    for key, (lo, hi, source) in PUBLISHED.items():
        values = np.concatenate([v[key] for v in variations])
        assert values.min() >= lo - 1e-9 and values.max() <= hi + 1e-9, f"{name}: {key} left {source}"
        assert values.max() > values.min() or lo == hi, f"{name}: {key} is not randomized ({source})"
    # Intel's D400 RMS = Z^2 s / (f B): about 2.0 .. 2.3 mm at 0.75 m.
    at_table = np.array([v.first("camera.depth_rms_at_1m_mm") for v in variations]) * TABLE_Z**2
    assert 2.0 <= at_table.min() and at_table.max() <= 2.3
    assert all(v.first("camera.depth_noise_mm") == 0.0 for v in variations)  # the Z^2 law replaces white noise
    # The invalid band: f B / Z px, f of cell.toml's camera, Z from the table to a block's top.
    f = 0.5 * cell.camera.height / math.tan(0.5 * cell.camera.fovy)
    band = np.array([v.first("camera.invalid_band_px") for v in variations])
    assert f * BASELINE / TABLE_Z - 0.5 <= band.min() and band.max() <= f * BASELINE / (TABLE_Z - 0.05) + 0.5
    # Lynxmotion's AL5A code: humerus 95.25 mm, forearm 107.95 mm; the true arm within a few mm of it.
    for i, published in ((0, 0.09525), (1, 0.10795)):
        nominal = (cell.arm.humerus, cell.arm.forearm)[i]
        true = nominal + 1e-3 * np.array([v["geometry.link_error_mm"][i] for v in variations])
        assert np.abs(true - published).max() <= 0.005


# name -> the published figure (in the parameter's unit) the wide preset's range must hold, wider around it.
FIGURES = {
    "servo.deadband_us": 8.0,
    "servo.move_noise_deg": 1.1,
    "servo.backlash_deg": 2.3,
    "servo.speed_scale": 0.88,  # 4.8 .. 6 V
    "servo.torque_scale": 0.9,
    "camera.depth_rms_at_1m_mm": 2.15 / TABLE_Z**2,
    "camera.invalid_band_px": 0.5 * 480 / math.tan(math.radians(21)) * BASELINE / (TABLE_Z - 0.025),  # mid-block
}


def test_the_wide_cell_spreads_around_the_published_figures_not_below_them():
    variations, nominal = draws("wide"), draws("nominal")
    wide_ranges, nominal_ranges = load_preset("wide").distributions, load_preset("nominal").distributions
    for key, figure in FIGURES.items():
        values = np.concatenate([v[key] for v in variations])
        assert values.min() < figure < values.max(), f"wide: {key} does not hold its published {figure:.3g}"
        (lo, hi), (nominal_lo, nominal_hi) = wide_ranges[key].support, nominal_ranges[key].support
        assert lo <= nominal_lo and hi >= nominal_hi, f"wide: {key} is narrower than nominal's"
    assert all(v.first("camera.depth_unit_mm") == 1.0 and v.first("camera.depth_noise_mm") == 0.0 for v in variations)
    for key in ("servo.calibration_offset_deg", "geometry.link_error_mm"):  # a cell nobody trimmed or measured
        assert np.std(np.concatenate([v[key] for v in variations])) > 1.5 * np.std(
            np.concatenate([v[key] for v in nominal])
        )


ANCHORED = (  # the ranges issue 26 asks each preset to give a source for
    "servo.deadband_us",
    "servo.move_noise_deg",
    "servo.backlash_deg",
    "servo.speed_scale",
    "servo.torque_scale",
    "servo.calibration_offset_deg",
    "geometry.link_error_mm",
    "geometry.camera_fovy_deg",
    "camera.depth_rms_at_1m_mm",
    "camera.depth_unit_mm",
    "camera.invalid_band_px",
)


@pytest.mark.parametrize("name", ["nominal", "wide", "paper_cell"])
def test_every_anchored_range_says_where_its_figure_comes_from(name):
    lines = (PRESET_DIR / f"{name}.toml").read_text().splitlines()
    if name != "paper_cell":  # paper_cell leaves the colour field exact (its figures were measured so)
        assert set(ANCHORED) <= set(load_preset(name).distributions)
    for key in (k for k in ANCHORED if f"[{k}]" in lines):
        header = lines.index(f"[{key}]")
        comment = []  # the comment lines right above the range, or right below its header
        for step in (-1, 1):
            i = header + step
            while 0 <= i < len(lines) and lines[i].startswith("#"):
                comment.append(lines[i])
                i += step
        text = " ".join(comment)
        sourced = re.search(r"datasheet|forum|Lynxmotion|Intel|D435|published", text)
        assert sourced, f"{name}.toml [{key}] states no source"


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
