"""`dualarm look`: what perception sees through a camera, frame by frame (a recording: offline, to its end)."""

from __future__ import annotations

import argparse
from typing import Any

from dualarm_sim import arguments
from dualarm_sim.commands import deploy_flags, flags, tables
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "look",
        help="the block, goal card and gripper cards as perception sees them through a camera or in a "
        "recording of one (--camera bag:FILE)",
    )
    flags.common(p)
    p.add_argument(
        "--camera",
        default="realsense",
        metavar="SPEC",
        help="realsense[:SERIAL] (the default), bag:FILE (a recording: `deploy --camera-record`) or opencv:N|PATH",
    )
    p.add_argument(
        "--frames",
        type=arguments.Count(1, 100_000),
        default=None,
        help="how many frames to look at (default: a recording's all, a live camera's one)",
    )
    deploy_flags.camera_calibration(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hardware.camera import open_camera
    from hardware.camera_calibration import load_camera_calibration
    from hardware.camera_looks import OBJECTS, looks

    cell = load_config(args.cell)
    frames = args.frames if args.frames is not None or args.camera.startswith("bag:") else 1
    with open_camera(args.camera, cell) as camera:
        if args.camera_calibration:
            camera.model = camera.model.mounted_as(load_camera_calibration(args.camera_calibration, cell))
        seen = list(looks(camera, cell, frames))
    result: dict[str, Any] = {
        "camera": args.camera,
        "frames": len(seen),
        "seen": {name: sum("error" not in look[name] for look in seen) for name in OBJECTS},
        "looks": seen,
    }
    if args.json:
        tables.emit_json(result)
        return 0
    last = {name: next((look[name] for look in reversed(seen) if "error" not in look[name]), None) for name in OBJECTS}
    tables.show(
        tables.figures(
            f"{args.camera}: {len(seen)} frames through perception",
            [(f"{name}: seen in / last seen at", f"{result['seen'][name]} / {_shown(last[name])}") for name in OBJECTS],
        )
    )
    return 0


def _shown(pose: dict | None) -> str:
    if pose is None:
        return "-"
    return ", ".join(f"{v:.1f}" for k, v in pose.items() if k.endswith("_mm")) + f" mm, {pose['yaw_deg']:.1f} deg"
