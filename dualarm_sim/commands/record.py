"""`dualarm record`: a policy's episodes, headless, into a Rerun .rrd file a person can watch."""

from __future__ import annotations

import argparse
from pathlib import Path

from dualarm_sim import arguments
from dualarm_sim.commands import flags, progress, tables
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="a headless Rerun recording (.rrd) of a policy's episodes")
    flags.common(p)
    flags.policy_flags(p, episodes=1)
    p.add_argument("--env", choices=("physics", "kinematic"), default="physics")
    p.add_argument("--out", type=flags.RECORDING, default=Path("run.rrd"), help="the .rrd file (default: run.rrd)")
    p.add_argument(
        "--fps",
        type=arguments.positive(1000.0, "Hz"),
        default=30.0,
        help="physics frames per simulated second (default 30)",
    )
    p.add_argument(
        "--camera-fps",
        type=arguments.Number(0.0, 100.0, unit="Hz"),
        default=15.0,
        help="top-camera images per simulated second, 0 for none (default 15)",
    )
    p.add_argument(
        "--randomize",
        type=flags.PRESET,
        default=None,
        metavar="PRESET",
        help="domain-randomization preset of the physics env (none, nominal, wide or a file)",
    )
    flags.episode_flags(p)
    flags.physics_flags(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.experiments.evaluation import EvalSettings
    from dualarm_sim.experiments.report import record
    from dualarm_sim.physics.randomization import load_preset

    cell = load_config(args.cell)
    policy = flags.policy(args, cell)
    settings = EvalSettings(
        args.env,
        randomize=None if args.randomize is None else load_preset(args.randomize),
        perturb=args.perturb,
        self_calibrate=args.self_calibrate,
        closed_loop=args.closed_loop,
        sensing=args.sensing,
    )
    summary, recorded = record(
        policy, cell, args.seed, args.episodes, args.out, settings, args.fps, args.camera_fps, progress.for_args(args)
    )
    physics = args.env == "physics"
    if args.json:
        tables.emit_json(
            {
                **recorded.as_dict(),
                "policy": args.policy,
                "arch": policy.arch,
                "env": args.env,
                "seed": args.seed,
                "fps": args.fps if physics else None,
                "camera_fps": args.camera_fps if physics else None,
                "closed_loop": args.closed_loop,
                "sensing": args.sensing if physics else None,
                "self_calibrate": args.self_calibrate,
                "perturb": args.perturb,
                "success_rate": summary["success_rate"],
                "mean_moves": summary["mean_moves"],
                "outcomes": summary["outcomes"],
            }
        )
        return 0
    rows = [("success", f"{100 * summary['success_rate']:.1f} %"), ("decisions", str(recorded.steps))]
    if physics:
        rows += [
            ("simulated time", f"{recorded.sim_time_s:.1f} s"),
            (
                f"physics frames ({args.fps:g} Hz) / camera images ({args.camera_fps:g} Hz)",
                f"{recorded.frames} / {recorded.images}",
            ),
            ("looks drawn with what perception found", str(recorded.looks)),
        ]
    rows += [("wall time", f"{recorded.wall_time_s:.1f} s"), ("file", f"{recorded.path} ({recorded.size_mb:.1f} MB)")]
    tables.show(
        tables.figures(
            f"Recorded {policy.name}, arch {policy.arch}: {args.episodes} task(s){settings.describe()}", rows
        )
    )
    print(f"wrote {recorded.path}; watch it with: rerun {recorded.path}")
    return 0
