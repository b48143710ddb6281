"""The demo's parts that run the hardware package on the virtual cell: camera calibration, a deploy, bring-up."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dualarm_sim.config import ARMS, CellConfig

DEPLOY_PRESET = "wide"
DEPLOY_TIME_SCALE = 20.0  # simulated seconds per wall-clock second: the virtual cell runs ahead of the clock


def calibrate_camera(config: CellConfig, offset: np.ndarray, path: Path, header: str) -> tuple[np.ndarray, float, int]:
    """The virtual cell's camera calibration (hardware.camera_calibration), its file written to `path`."""
    from dualarm_sim.experiments.demo import CAMERA_MARKS
    from hardware.camera_calibration import calibrate_virtual, calibration_toml

    fitted, rms, points = calibrate_virtual(config, offset, CAMERA_MARKS)
    path.write_text(calibration_toml(fitted, rms, len(points), header, config.hash))
    return np.asarray(fitted.position), rms, len(points)


def deploy_virtual(config: CellConfig, policy: Any, episodes: int, seed: int, log: Path) -> dict:
    """`dualarm deploy --virtual --preset wide --seed SEED --closed-loop` of `policy`, quietly."""
    from hardware.deploy.session import deploy
    from hardware.deploy.settings import DeploySettings

    settings = DeploySettings(
        virtual=True,
        episodes=episodes,
        seed=seed,
        log_path=log,
        time_scale=DEPLOY_TIME_SCALE,
        closed_loop=True,
        preset=DEPLOY_PRESET,
    )
    return deploy(
        config,
        policy.for_env,
        policy.arch,
        policy.terms,
        settings,
        echo=lambda _: None,
        notes={"policy": "arch_b_randomized (demo)"},
    )


def bring_up(config: CellConfig, poses: int, seed: int, out: Path) -> dict:
    """`dualarm doctor --virtual`, then `dualarm identify --virtual --preset wide --seed SEED --poses POSES`
    into `out`, quietly: the checks passed, and the fit's errors against the drawn cell (scoring only)."""
    from hardware.deploy.settings import DeploySettings
    from hardware.doctor import DoctorSettings, diagnose
    from hardware.identify import identify_cell

    report = diagnose(config, DoctorSettings(virtual=True))
    settings = DeploySettings(virtual=True, seed=seed, time_scale=DEPLOY_TIME_SCALE, preset=DEPLOY_PRESET)
    found = identify_cell(config, settings, out, poses, echo=lambda _: None)
    fitted, truth = found["fitted"], found["truth"]
    zeros = [f"{side}.servo_zero_deg.{joint}" for side in ARMS for joint in ("base", "shoulder", "elbow")]
    lengths = ["humerus_mm", "forearm_mm", *(f"{side}.base_{axis}_mm" for side in ARMS for axis in "xy")]
    return {
        "doctor": {"passed": sum(c.passed for c in report.checks), "checks": len(report.checks), "ok": report.ok},
        "identify": {
            "preset": DEPLOY_PRESET,
            "seed": seed,
            "poses": poses,
            "servo_zero_error_deg_max": round(max(abs(fitted[k] - truth[k]) for k in zeros), 3),
            "length_error_mm_max": round(max(abs(fitted[k] - truth[k]) for k in lengths), 3),
            "cell_time_s": found["cell_time_s"],
            "wall_time_s": found["wall_time_s"],
        },
    }
