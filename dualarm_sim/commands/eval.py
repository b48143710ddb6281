"""`dualarm eval`: a policy on a fixed task set, beside the planner's optimum on the same tasks, with plots."""

from __future__ import annotations

import argparse
from pathlib import Path

from dualarm_sim import arguments
from dualarm_sim.commands import evaluation_tables, flags, progress, tables
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="success rate, moves, yaw error and outcomes of a policy on a fixed task set")
    flags.common(p)
    flags.policy_flags(p, episodes=1000)
    p.add_argument("--env", choices=("kinematic", "physics"), default="kinematic")
    p.add_argument("--out", type=arguments.output_folder, default=Path("eval_out"), help="folder for the plots")
    p.add_argument(
        "--record",
        type=flags.RECORDING,
        default=None,
        metavar="PATH",
        help="also write a Rerun recording (.rrd) of the policy's episodes",
    )
    flags.episode_flags(p)
    flags.physics_flags(p)
    flags.scale_flags(p)
    flags.noise_flags(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.experiments.evaluation import EvalSettings
    from dualarm_sim.experiments.report import evaluate_policy

    cell = load_config(args.cell)
    policy = flags.policy(args, cell)
    physics = args.env == "physics"
    settings = EvalSettings(
        args.env,
        flags.noise(args),
        perturb=args.perturb,
        self_calibrate=args.self_calibrate,
        closed_loop=args.closed_loop,
        sensing=args.sensing,
        workers=flags.workers(args) if physics else 1,
        ray=args.ray if physics else None,
    )
    report = evaluate_policy(
        policy,
        cell,
        args.seed,
        args.episodes,
        Path(args.out),
        settings,
        with_optimum=args.policy != "planner" or bool(args.margin),
        record=args.record,
        progress=progress.for_args(args),
    )
    if args.json:
        tables.emit_json(report.summary)
        return 0
    tables.show(evaluation_tables.evaluation(policy.name, report.summary, report.optimum, policy.arch))
    for f in report.plots:
        print(f"wrote {f}")
    return 0
