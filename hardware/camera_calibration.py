"""Camera calibration files and the virtual cell's calibration run.

The fit itself, and the procedure of putting the block at marks and detecting it, are the
perception library's (`dualarm_sim.perception.camera_fit`), shared with the simulator. Here: the
small TOML file it writes (`[camera] position_mm, fovy_deg`) that `dualarm deploy
--camera-calibration FILE` measures with (the arms, the IK and cell.toml untouched), and the
virtual cell with its camera mounted off, calibrating itself as a real one is calibrated.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dualarm_sim.config import CellConfig, bounded, parse_table, read_toml
from dualarm_sim.errors import ConfigError
from dualarm_sim.perception.camera_fit import calibrate, marks
from dualarm_sim.perception.camera_model import CameraModel

if TYPE_CHECKING:
    from dualarm_sim.physics.simulation import PhysicsCell
    from hardware.virtual_cell import VirtualCamera


def calibration_toml(camera: CameraModel, rms: float, n: int, header: str, cell_hash: str = "") -> str:
    """The file's text; `cell_hash`: the cell it was made for (`CellConfig.hash`, which `dualarm doctor` checks)."""
    p = 1e3 * camera.position
    return "\n".join(
        [
            *(f"# {line}" for line in header.splitlines()),
            "",
            *([f'cell_hash = "{cell_hash}"', ""] if cell_hash else []),
            "[camera]",
            f"position_mm = [{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}]",
            f"fovy_deg = {math.degrees(camera.fovy):.4f}",
            f"rms_px = {rms:.4f}",
            f"marks = {n}",
            "",
        ]
    )


@dataclasses.dataclass(frozen=True)
class CameraFit:
    """[camera] of a calibration file, in the file's units."""

    position_mm: tuple[float, float, float] = dataclasses.field(metadata={"lo": -5000.0, "hi": 5000.0})
    fovy_deg: float = dataclasses.field(metadata={"lo": 10.0, "hi": 120.0})  # a lens a table camera could have
    rms_px: float = bounded(0.0, 0.0)
    marks: int = bounded(0, 0)


@dataclasses.dataclass(frozen=True)
class CameraCalibrationFile:
    camera: CameraFit = dataclasses.field(metadata={"table": True})
    cell_hash: str = ""  # CellConfig.hash of the cell it was made for ("": not recorded)


def read_camera_calibration(path: str | Path) -> CameraCalibrationFile:
    """A `calibrate-camera` file as written, every field checked; ConfigError naming what is wrong."""
    path = Path(path)
    return parse_table(read_toml(path, "camera calibration"), CameraCalibrationFile, path)


def load_camera_calibration(path: str | Path, config: CellConfig) -> CameraModel:
    """The camera of a `calibrate-camera` file (image size from cell.toml); ConfigError naming what is wrong."""
    path = Path(path)
    fit = read_camera_calibration(path).camera
    if fit.position_mm[2] <= 1e3 * config.block.size[2]:
        raise ConfigError(
            f"{path}: 'camera.position_mm' puts the camera {fit.position_mm[2]} mm up, below a block's top"
        )
    nominal = CameraModel.from_config(config)
    return dataclasses.replace(
        nominal, position=np.asarray(fit.position_mm, float) * 1e-3, fovy=math.radians(fit.fovy_deg)
    )


def mounted_off(config: CellConfig, offset: np.ndarray | tuple[float, ...]) -> tuple[PhysicsCell, VirtualCamera]:
    """(physics, camera) of a virtual cell whose camera sits `offset` (m, xyz) off cell.toml's: the camera
    renders the true mount and believes cell.toml's, as a real one does before calibration."""
    from dualarm_sim.physics.simulation import PhysicsCell
    from hardware.virtual_cell import VirtualCamera

    camera = dataclasses.replace(config.camera, position=tuple(np.add(config.camera.position, offset)))
    physics = PhysicsCell(config, truth=dataclasses.replace(config, camera=camera))
    return physics, VirtualCamera(physics, config)


def calibrate_virtual(
    config: CellConfig,
    offset: np.ndarray | tuple[float, ...],
    n_marks: int,
    on_mark: Callable[[int, dict], None] | None = None,
) -> tuple[CameraModel, float, np.ndarray]:
    """`calibrate` on the virtual cell with its camera `offset` off, the block put at each mark by hand:
    (fitted camera, RMS px, the marks)."""
    physics, camera = mounted_off(config, offset)
    with camera:
        points = marks(config, n_marks)
        fitted, rms = calibrate(camera, config, lambda k, xy: physics.reset(xy, 0.7 * k), points, on_mark)
    return fitted, rms, points
