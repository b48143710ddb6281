"""`dualarm markers`: the goal card and gripper fiducials to print, at true size."""

from __future__ import annotations

import argparse

from dualarm_sim import arguments
from dualarm_sim.commands import flags, tables
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("markers", help="the goal card and gripper fiducials to print, at true size on an A4 sheet")
    flags.common(p)
    p.add_argument(
        "--out",
        type=arguments.OutputFile((".pdf", ".png", ".svg")),
        default="markers.pdf",
        help="the sheet (.pdf, .png or .svg; default markers.pdf)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.perception.marker_sheet import cards, write_sheet

    config = load_config(args.cell)
    path = write_sheet(config, args.out)
    if args.json:
        tables.emit_json(
            {
                "cards": [
                    {"id": i, "black_square_mm": round(1e3 * size, 2), "use": label} for label, i, size in cards(config)
                ],
                "files": [str(path)],
            }
        )
        return 0
    for label, i, size in cards(config):
        print(f"id {i}: {1e3 * size:.1f} mm square, {label}")
    print(f"wrote {path}: print it at 100 % (actual size) and measure the squares")
    return 0
