"""`dualarm vision-check`: perception against the simulation's truth on rendered frames of randomized cells."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from dualarm_sim import arguments
from dualarm_sim.commands import flags, progress, tables
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "vision-check",
        help="perception against the simulation's truth on rendered frames of "
        "randomized cells, after camera calibration",
    )
    flags.common(p)
    p.add_argument("--preset", type=flags.PRESET, default="wide", help="randomization preset (name or file)")
    p.add_argument(
        "--poses", type=flags.EPISODES, default=200, help="scenes: block, goal card and grippers (default 200)"
    )
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument(
        "--out",
        type=arguments.OutputFile(arguments.PICTURE_SUFFIXES),
        default=Path("vision_check.png"),
        help="the plot of the errors over the table (default: vision_check.png)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.experiments.plots import vision_check_figure
    from dualarm_sim.experiments.vision_check import vision_check
    from dualarm_sim.physics.randomization import load_preset

    config, preset = load_config(args.cell), load_preset(args.preset)
    with progress.for_args(args)(args.poses, f"scenes of cells drawn from '{preset.name}'") as tick:
        errors = vision_check(config, preset, args.poses, args.seed, on_pose=tick)
    plot = vision_check_figure(
        errors,
        args.out,
        f"Perception against the truth: {args.poses} scenes, preset "
        f"'{preset.name}', seed {args.seed}, after camera calibration",
    )
    result: dict[str, Any] = {name: e.summary() for name, e in errors.items()}
    result.update(poses=args.poses, preset=preset.name, seed=args.seed, files=[str(plot)])
    if args.json:
        tables.emit_json(result)
        return 0
    table = tables.columns(
        f"Perception on rendered frames of '{preset.name}' cells ({args.poses} scenes, seed "
        f"{args.seed}), after camera calibration",
        ("object", "position median / p95 (mm)", "yaw median / p95 (deg)", "refused", "seen whole"),
    )
    for name in ("block", "gripper", "goal"):
        r = result[name]
        table.add_row(
            name,
            tables.median_p95(r["position_mm"]),
            tables.median_p95(r["yaw_deg"]),
            tables.percent(r["refused_rate"]),
            str(r["seen"]),
        )
    tables.show(table)
    print(f"wrote {plot}")
    return 0
