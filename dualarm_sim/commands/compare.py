"""`dualarm compare`: one policy on the same tasks in the kinematic and the physics envs, side by side."""

from __future__ import annotations

import argparse
from pathlib import Path

from dualarm_sim import arguments
from dualarm_sim.commands import evaluation_tables, flags, progress, tables
from dualarm_sim.config import load_config

KEPT = (
    "episodes",
    "success_rate",
    "mean_moves",
    "orientation_error_deg",
    "outcomes",
    "unstable_episodes",
    "vision_faults",
    "wall_s_per_move",
    "sensing",
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="the same tasks in the kinematic and the physics envs, nominal and randomized")
    flags.common(p)
    flags.policy_flags(p, episodes=100)
    p.add_argument(
        "--noise",
        type=flags.NOISE,
        default=None,
        metavar="PROFILE",
        help="the kinematic env's noise profile (default: the shipped default profile, or its "
        "closed-loop twin with --closed-loop)",
    )
    p.add_argument("--preset", type=flags.PRESET, default="wide", help="randomization preset of the randomized physics")
    flags.scale_flags(p)
    p.add_argument(
        "--perturb",
        type=arguments.fraction,
        default=0.0,
        metavar="P",
        help="also run the nominal physics cell with the block moved or the goal changed by hand, "
        "with probability P after each step",
    )
    p.add_argument(
        "--self-calibrate",
        type=flags.SIGHTINGS,
        default=0,
        metavar="N",
        help="also run the randomized physics with each cell calibrating itself first: each arm shows "
        "its gripper to the camera at N points",
    )
    flags.physics_flags(p)
    p.add_argument("--out", type=arguments.output_folder, default=Path("compare_out"), help="folder for the plot")
    p.add_argument(
        "--record",
        type=flags.RECORDING,
        default=None,
        metavar="PATH",
        help="also write a Rerun recording (.rrd) of the randomized physics episodes",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.experiments.compare import CompareSettings, compare
    from dualarm_sim.experiments.evaluation import EvalSettings
    from dualarm_sim.physics.randomization import load_preset
    from dualarm_sim.task.noise import CLOSED_LOOP_PROFILE, load_noise_profile

    workers = flags.workers(args)
    cell = load_config(args.cell)
    policy = flags.policy(args, cell)
    noise = load_noise_profile(args.noise if args.noise or not args.closed_loop else CLOSED_LOOP_PROFILE)
    wide = load_preset(args.preset)
    settings = CompareSettings(
        noise,
        wide,
        args.perturb,
        args.self_calibrate,
        EvalSettings("physics", closed_loop=args.closed_loop, sensing=args.sensing, workers=workers, ray=args.ray),
    )
    loop = (", closed loop" if args.closed_loop else "") + (", rendered sensing" if args.sensing == "rendered" else "")
    results, files = compare(
        policy,
        cell,
        args.seed,
        args.episodes,
        settings,
        args.record,
        progress.for_args(args),
        plot=(Path(args.out) / "compare.png", f"{policy.name}: kinematic vs physics{loop}, {args.episodes} tasks"),
    )
    if args.json:
        tables.emit_json(
            {
                **{k: {key: v[key] for key in KEPT if key in v} for k, v in results.items()},
                "policy": args.policy,
                "arch": policy.arch,
                "seed": args.seed,
                "noise": noise.name,
                "preset": wide.name,
                "workers": workers,
                "ray": args.ray,
                "perturb": args.perturb,
                "closed_loop": args.closed_loop,
                "sensing": args.sensing,
                "files": files,
            }
        )
        return 0
    tables.show(
        evaluation_tables.comparison(
            f"{policy.name} on {args.episodes} tasks (seed {args.seed}): kinematic vs physics{loop}",
            {policy.name: results},
            policy.arch,
            noise.name,
            wide.name,
            args.perturb,
        )
    )
    for line in evaluation_tables.unstable_lines(results):
        print(line)
    print(f"wrote {files[0]}")
    return 0
