"""`dualarm sweep`: a policy in physics across the values of one randomization parameter."""

from __future__ import annotations

import argparse
from pathlib import Path

from dualarm_sim import arguments
from dualarm_sim.commands import evaluation_tables, flags, progress, tables
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="a policy in physics across the values of one randomization parameter")
    flags.common(p)
    flags.policy_flags(p, episodes=50)
    p.add_argument(
        "--param",
        required=True,
        metavar="NAME",
        help="parameter, e.g. servo.calibration_offset_deg (every servo, arm or axis it covers held at the value)",
    )
    p.add_argument(
        "--values", type=arguments.Number(), nargs="+", required=True, metavar="V", help="the values to evaluate at"
    )
    p.add_argument(
        "--preset",
        type=flags.PRESET,
        default="none",
        help="the other parameters' randomization (default none: all nominal, the swept one alone)",
    )
    flags.physics_flags(p)
    flags.scale_flags(p)
    p.add_argument("--out", type=arguments.output_folder, default=Path("sweep_out"), help="folder for the plot")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.experiments.compare import sweep
    from dualarm_sim.experiments.evaluation import EvalSettings
    from dualarm_sim.experiments.plots import sweep_figure
    from dualarm_sim.physics.randomization import PARAMETERS, load_preset

    workers = flags.workers(args)
    cell = load_config(args.cell)
    policy = flags.policy(args, cell)
    base = load_preset(args.preset)
    settings = EvalSettings(
        "physics", closed_loop=args.closed_loop, sensing=args.sensing, workers=workers, ray=args.ray
    )
    points = sweep(
        policy, cell, args.seed, args.episodes, base, args.param, args.values, settings, progress.for_args(args)
    )
    unit = PARAMETERS[args.param].unit
    plot = sweep_figure(
        points,
        args.param,
        unit,
        Path(args.out) / "sweep.png",
        f"{policy.name} in physics, {args.episodes} tasks per value (preset '{base.name}' otherwise)",
    )
    if args.json:
        tables.emit_json(
            {
                "policy": args.policy,
                "arch": policy.arch,
                "param": args.param,
                "unit": unit,
                "preset": base.name,
                "closed_loop": args.closed_loop,
                "sensing": args.sensing,
                "episodes": args.episodes,
                "seed": args.seed,
                "points": points,
                "files": [str(plot)],
            }
        )
        return 0
    tables.show(
        evaluation_tables.sweep(
            f"{policy.name} across {args.param} ({args.episodes} tasks each, seed {args.seed}, "
            f"preset '{base.name}' otherwise)",
            unit,
            points,
        )
    )
    for line in evaluation_tables.unstable_lines({f"{args.param} = {p['value']:g}": p for p in points}):
        print(line)
    print(f"wrote {plot}")
    return 0
