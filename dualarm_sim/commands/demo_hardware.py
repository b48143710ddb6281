"""The demo's parts that run the hardware package on the virtual cell: camera calibration and a deploy."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.physics import headless_rendering

DEPLOY_PRESET = "wide"
DEPLOY_TIME_SCALE = 20.0  # simulated seconds per wall-clock second: the virtual cell runs ahead of the clock


def calibrate_camera(config: CellConfig, offset: np.ndarray, path: Path, header: str) -> tuple[np.ndarray, float, int]:
    """The virtual cell's camera calibration (hardware.camera_calibration), its file written to `path`."""
    headless_rendering()
    from dualarm_sim.demo import CAMERA_MARKS
    from hardware.camera_calibration import calibrate_virtual, calibration_toml

    fitted, rms, points = calibrate_virtual(config, offset, CAMERA_MARKS)
    path.write_text(calibration_toml(fitted, rms, len(points), header, config.hash))
    return np.asarray(fitted.position), rms, len(points)


def deploy_virtual(config: CellConfig, policy: Any, episodes: int, seed: int, log: Path) -> dict:
    """`dualarm deploy --virtual --preset wide --seed SEED --closed-loop` of `policy`, quietly."""
    headless_rendering()
    from hardware.deploy import DeploySettings, deploy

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
        policy.encoding,
        settings,
        echo=lambda _: None,
        notes={"policy": "arch_b_randomized (demo)"},
    )
