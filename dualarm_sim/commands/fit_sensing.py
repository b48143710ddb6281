"""`dualarm fit-sensing`: the physics env's fast sensing model fitted to rendered sensing (fitting.fit_sensing)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dualarm_sim import arguments
from dualarm_sim.commands import flags, progress, tables
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fit-sensing", help="fit the physics env's fast sensing model to rendered sensing")
    flags.common(p)
    p.add_argument("--preset", type=flags.PRESET, default="wide", help="randomization preset (name or file)")
    p.add_argument(
        "--episodes",
        type=arguments.Count(10, flags.MAX_EPISODES),
        default=60,
        help="rendered physics episodes (closed loop, self-calibrated), 70 %% fitted and 30 %% held "
        "out (at least 10; default 60)",
    )
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument(
        "--out",
        type=flags.TOML_FILE,
        default=None,
        metavar="MODEL",
        help="the sensing model (.toml) to write (default: assets/sensing/<preset>.toml, which the "
        "physics env's model sensing reads)",
    )
    flags.scale_flags(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.physics.randomization import load_preset
    from dualarm_sim.sensing.fitting import fit_sensing
    from dualarm_sim.sensing.sensing_model import THIRD_AXIS

    config, preset = load_config(args.cell), load_preset(args.preset)
    fitted = fit_sensing(
        config,
        preset,
        args.episodes,
        args.seed,
        Path(args.out) if args.out else None,
        flags.workers(args),
        args.ray,
        progress.for_args(args),
    )
    if args.json:
        tables.emit_json(fitted.figures)
        return 0
    table = tables.columns(
        f"Sensing model fitted to rendered '{preset.name}' ({fitted.fit_episodes} episodes; "
        f"{fitted.held_episodes} held out)",
        (
            "sense",
            "looks",
            "refused in view",
            "mean (x, y, 3rd)",
            "cell bias sd",
            "look sd",
            "held-out KS D, looks about their cell (x, y, 3rd)",
            "refused held out: rendered / model",
        ),
    )
    for sense in ("block", "gripper", "goal"):
        m, c = fitted.model[sense], fitted.figures["held_out"][sense]
        ps = ", ".join(
            "-" if c[a] is None or c[a]["residuals"] is None else f"{c[a]['residuals']['ks_statistic']:.2f}"
            for a in ("x_mm", "y_mm", THIRD_AXIS[sense])
        )
        table.add_row(
            f"{sense} (mm, mm, {THIRD_AXIS[sense].split('_')[1]})",
            str(m.looks),
            f"{100 * m.refused:.1f} %",
            ", ".join(f"{v:.2f}" for v in m.mean),
            ", ".join(f"{v:.2f}" for v in m.between_std),
            ", ".join(f"{v:.2f}" for v in m.within_std),
            ps,
            " / ".join(tables.percent(v) for v in c["refused_rate"].values()),
        )
    tables.show(table)
    print(f"wrote {fitted.figures['files'][0]}")
    return 0
