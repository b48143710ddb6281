"""`dualarm calibrate-camera`: the block put at marks over the table, detected, and the camera's pose fitted."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_sim import arguments
from dualarm_sim.commands import flags, tables
from dualarm_sim.config import CellConfig, load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate-camera", help="fit the camera's pose to the block put at marks on the table")
    flags.common(p)
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "--camera",
        default=None,
        metavar="SPEC",
        help="the real camera: 'realsense' or an OpenCV device (index or path); you place the block",
    )
    where.add_argument("--virtual", action="store_true", help="the MuJoCo cell's camera; the block placed for you")
    p.add_argument(
        "--camera-offset",
        type=arguments.Numbers(3, "X,Y,Z (millimetres)", 1e-3),
        default=(0.0, 0.0, 0.0),
        metavar="X,Y,Z",
        help="--virtual: mount the simulated camera this far (mm) off cell.toml's position",
    )
    p.add_argument(
        "--marks",
        type=arguments.Count(4, 100),
        default=9,
        help="how many table marks to put the block at (4 to 100; default 9)",
    )
    p.add_argument(
        "--out",
        type=flags.TOML_FILE,
        default=Path("camera.toml"),
        metavar="FILE",
        help="the camera calibration file to write (default: camera.toml)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hardware.camera_calibration import calibration_toml, load_camera_calibration

    cell = load_config(args.cell)
    marks_seen: list[Any] = []
    fitted, rms, n = _calibrate(args, cell, lambda k, mark: marks_seen.append(mark))
    header = (
        f"Camera calibration by `dualarm calibrate-camera` from {n} marks "
        f"({'virtual cell' if args.virtual else args.camera}).\nUse it with: dualarm deploy "
        f"--camera-calibration {args.out}"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(calibration_toml(fitted, rms, n, header, cell.hash))
    load_camera_calibration(args.out, cell)  # what was written reads back
    shift = 1e3 * (fitted.position - np.asarray(cell.camera.position))
    result: dict[str, Any] = {
        "position_mm": [round(1e3 * float(v), 2) for v in fitted.position],
        "shift_from_cell_mm": [round(float(v), 2) for v in shift],
        "rms_px": round(rms, 3),
        "marks": marks_seen,
        "files": [str(args.out)],
    }
    if args.json:
        tables.emit_json(result)
        return 0
    tables.show(
        tables.figures(
            f"Camera calibrated from {n} marks",
            [
                ("camera position (mm)", ", ".join(f"{v:.1f}" for v in result["position_mm"])),
                ("off cell.toml's by (mm)", ", ".join(f"{v:+.1f}" for v in result["shift_from_cell_mm"])),
                ("residual (px RMS)", f"{rms:.3f}"),
                ("file", str(args.out)),
            ],
        )
    )
    return 0


def _calibrate(args: argparse.Namespace, cell: CellConfig, seen: Any) -> tuple[Any, float, int]:
    """The virtual cell's camera, the block placed for you; or the real one, you placing it at each mark."""
    from dualarm_sim.perception.camera_fit import calibrate, marks
    from hardware.camera import open_camera
    from hardware.camera_calibration import calibrate_virtual

    if args.virtual:
        fitted, rms, points = calibrate_virtual(cell, np.array(args.camera_offset), args.marks, seen)
        return fitted, rms, len(points)
    camera = open_camera(args.camera, cell)
    points = marks(cell, args.marks)

    def place(k: int, xy: np.ndarray) -> None:
        input(
            f"mark {k + 1} of {len(points)}: put the block's centre at ({1e3 * xy[0]:.0f}, {1e3 * xy[1]:.0f}) "
            f"mm, arms out of view, then press Enter "
        )

    with camera:
        fitted, rms = calibrate(camera, cell, place, points, seen)
    return fitted, rms, len(points)
