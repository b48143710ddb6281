"""`dualarm workspace`: M'_L, M'_R, M'_m and M' of the cell, their sizes and their picture."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dualarm_sim import arguments
from dualarm_sim.commands import flags, tables
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("workspace", help="compute M'_L, M'_R, M'_m; print their sizes; write the picture")
    flags.common(p)
    p.add_argument(
        "--out",
        type=arguments.OutputFile(arguments.PICTURE_SUFFIXES),
        default=Path("workspace.png"),
        help="picture path, .png, .pdf or .svg (default: workspace.png)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.experiments.survey import survey

    config = load_config(args.cell)
    found = survey(config, args.out)
    for warning in found.warnings:
        print(f"dualarm: warning: {config.source}: {warning}", file=sys.stderr)
    sizes, seen = found.ws.sizes(), found.camera_sees
    if args.json:
        tables.emit_json(
            {
                **sizes,
                "paper_mutual": tables.PAPER_MUTUAL,
                "grid_feasible_3d": {"left": int(found.ws.grid_counts[0]), "right": int(found.ws.grid_counts[1])},
                "config_hash": config.hash,
                "usable": found.problem is None,
                "camera_sees": seen,
                "picture": str(found.picture),
            }
        )
        return 0
    paper = tables.PAPER_MUTUAL
    table = tables.columns(
        f"Manipulation spaces (cell {config.hash}, grid {found.ws.spacing * 1e3:g} mm)",
        ("space", "points", "note"),
        justify="left",
    )
    table.add_row("M'_L", str(sizes["left"]), "left arm, at the grasp plane")
    table.add_row("M'_R", str(sizes["right"]), "right arm, at the grasp plane")
    table.add_row(
        "M'_m", str(sizes["mutual"]), f"mutual: the hand-over points; paper: {paper} ({sizes['mutual'] - paper:+d})"
    )
    table.add_row("M'", str(sizes["union"]), "union: where tasks start and end")
    table.add_row("in view", f"{100 * seen:.1f} %", "of M', where the camera sees a block whole at any yaw")
    tables.show(table)
    print(f"wrote {found.picture}")
    return 0
