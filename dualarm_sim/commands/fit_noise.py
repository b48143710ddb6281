"""`dualarm fit-noise`: the kinematic env's stochastic mode fitted to randomized physics (fitting.fit_noise)."""

from __future__ import annotations

import argparse

from dualarm_sim import arguments
from dualarm_sim.commands import flags, progress, tables
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fit-noise", help="fit the kinematic env's stochastic mode to randomized physics")
    flags.common(p)
    p.add_argument("--preset", type=flags.PRESET, default="wide", help="randomization preset (name or file)")
    p.add_argument(
        "--moves",
        type=arguments.Count(20, flags.MAX_EPISODES),
        default=200,
        help="physics moves to collect, 70 %% fitted and 30 %% held out (at least 20; default 200)",
    )
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument(
        "--out", type=flags.TOML_FILE, required=True, metavar="PROFILE", help="the noise profile (.toml) to write"
    )
    flags.physics_flags(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.physics.randomization import load_preset
    from dualarm_sim.sensing.fitting import fit_noise

    config, preset = load_config(args.cell), load_preset(args.preset)
    fitted = fit_noise(
        config, preset, args.moves, args.seed, args.out, args.closed_loop, args.sensing, progress.for_args(args)
    )
    result = fitted.figures
    if args.json:
        tables.emit_json(result)
        return 0
    table = tables.columns(
        f"Noise profile fitted to physics '{preset.name}' ({args.moves} moves, seed {args.seed})", ("", "left", "right")
    )
    left, right = fitted.profile.placement.left, fitted.profile.placement.right
    check, misses = result["held_out"], result["held_out"]["miss_rate"]
    table.add_row("position sigma (mm)", f"{left.position_std_mm:.2f}", f"{right.position_std_mm:.2f}")
    table.add_row(
        "yaw sigma (deg) + per turn",
        f"{left.yaw_std_deg:.2f} + {left.yaw_std_per_turn:.3f}",
        f"{right.yaw_std_deg:.2f} + {right.yaw_std_per_turn:.3f}",
    )
    table.add_row(
        "yaw tail: share, sigma (deg)",
        *(f"{100 * p.yaw_tail_probability:.1f} %, {p.yaw_tail_std_deg:.1f}" for p in (left, right)),
    )
    table.add_row("miss probability", f"{100 * left.miss_probability:.1f} %", f"{100 * right.miss_probability:.1f} %")
    for key in ("position_error_mm", "yaw_error_deg"):
        ks = check[key]
        table.add_row(f"held-out KS, {key}", f"D = {ks['ks_statistic']:.3f}", f"p = {ks['p_value']:.2f}")
    table.add_row(
        "held-out misses, physics / model", f"{100 * misses['physics']:.1f} %", f"{100 * misses['model']:.1f} %"
    )
    table.add_row("moves placed", f"{100 * result['placed_rate']:.1f} %", "")
    tables.show(table)
    for f in result["files"]:
        print(f"wrote {f}")
    return 0
