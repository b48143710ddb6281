"""`dualarm physics-check`: random feasible moves in the kinematic model and in the MuJoCo cell."""

from __future__ import annotations

import argparse

from dualarm_sim import arguments
from dualarm_sim.commands import flags, progress, tables
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("physics-check", help="random feasible moves in the kinematic model and in physics")
    flags.common(p)
    p.add_argument("--moves", type=flags.EPISODES, default=500)
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.physics.check import physics_check

    config = load_config(args.cell)
    with progress.for_args(args)(args.moves, "moves in physics") as tick:
        f = physics_check(config, args.moves, args.seed, on_move=lambda _: tick())
    if args.json:
        tables.emit_json(f)
        return 0
    pos, yaw = f["position_error_mm"], f["yaw_error_deg"]
    tables.show(
        tables.figures(
            f"{args.moves} random feasible moves (seed {args.seed}): physics against the kinematic model",
            [
                ("grasp success", f"{100 * f['grasp_success_rate']:.1f} %", "≥ 99 %"),
                ("position error median / p95", f"{pos['median']:.2f} / {pos['p95']:.2f} mm", "median ≤ 3 mm"),
                ("yaw error median / p95", f"{yaw['median']:.2f} / {yaw['p95']:.2f} deg", "≤ 1 / ≤ 3 deg"),
                ("tilt of the placed block, p95", f"{f['tilt_deg']['p95']:.2f} deg", "≤ 2 deg"),
                ("toothpick slip in the fingers, median", f"{f['grasp_slip_mm']['median']:.2f} mm", ""),
                ("real-time factor", f"{f['realtime_factor']:.1f} x", "≥ 25 x"),
            ],
            target="target (nominal cell)",
        )
    )
    return 0
