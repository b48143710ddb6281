"""`dualarm deploy`: a policy closed loop on the real cell (--port) or the virtual one (--virtual)."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from dualarm_sim.commands import deploy_flags, flags, progress, tables
from dualarm_sim.config import CellConfig, load_config

if TYPE_CHECKING:
    from rich.table import Table

    from dualarm_sim.experiments.policies import Choice
    from hardware.deploy.settings import DeploySettings


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("deploy", help="run a policy closed loop on the real cell (--port) or the virtual one")
    flags.common(p)
    flags.policy_flags(p, episodes=1)
    deploy_flags.where(p)
    deploy_flags.task(p)
    deploy_flags.true_cell(p)
    deploy_flags.true_base(p)
    deploy_flags.perturb(p)
    deploy_flags.run_log(p)
    deploy_flags.connection(p)
    p.add_argument(
        "--record",
        type=flags.RECORDING,
        default=None,
        metavar="PATH",
        help="also write a Rerun recording (.rrd): every look's frame with what perception found drawn on it, "
        "the belief beside the truth (virtual), the moves, pulses, decisions and outcomes, on the log's clock",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hardware.calibration import load_calibration
    from hardware.camera_calibration import load_camera_calibration
    from hardware.deploy.session import deploy
    from hardware.deploy.settings import DeployInterrupted

    cell = load_config(args.cell)
    policy = flags.policy(args, cell)
    settings = _settings(args, cell)
    calibration = load_calibration(cell, args.calibration) if args.calibration else None
    camera_model = load_camera_calibration(args.camera_calibration, cell) if args.camera_calibration else None
    echo = (lambda line: print(line, file=sys.stderr)) if args.json else print
    options = {"baudrate": args.baud} if args.baud else {}
    try:
        with progress.for_args(args)(args.episodes, f"deploying {policy.name}") as tick:
            summary = deploy(
                cell,
                policy.make,
                policy.arch,
                policy.terms,
                settings,
                calibration=calibration,
                camera_model=camera_model,
                echo=echo,
                on_episode=tick,
                notes={"policy": args.policy},
                **options,
            )
    except DeployInterrupted as exc:
        print(f"dualarm: {exc}", file=sys.stderr)
        return 130
    summary["policy"] = args.policy
    if args.json:
        tables.emit_json(summary)
        return 0
    tables.show(_report(args, policy, settings, summary))
    return 0


def _report(args: argparse.Namespace, policy: Choice, settings: DeploySettings, summary: dict) -> Table:
    """The run's figures: what ran (the true cell, how it moved, whose goal) and what the camera judged."""
    moves = ("guided" if args.closed_loop else "open loop") + (
        f", hand-eye calibrated at {args.self_calibrate} points" if args.self_calibrate else ""
    )
    rows = [
        ("true cell", _true_cell(args) if args.virtual else "the real one"),
        ("moves", moves),
        ("goal", "the goal card's" if settings.goal is None else "--goal"),
        ("episodes", str(summary["episodes"])),
        ("success", f"{100 * summary['success_rate']:.1f} %"),
        ("mean moves", f"{summary['mean_moves']:.2f}"),
        ("outcomes (camera)", tables.counts(summary["outcomes"])),
    ]
    if summary["vision_faults"]:
        rows.append(("vision faults (--keep-going: nf, the run went on)", str(summary["vision_faults"])))
    vision = summary["vision_error"]
    if vision["position_mm_median"] is not None:
        rows.append(
            (
                "vision error, median (against the simulation)",
                f"{vision['position_mm_median']:.2f} mm / {vision['yaw_deg_median']:.2f} deg",
            )
        )
    rows += [("wall time", f"{summary['wall_time_s']:.1f} s"), ("log", summary["log"])]
    if "recording" in summary:
        rows.append(("recording", f"{summary['recording']['out']} ({summary['recording']['looks']} looks)"))
    return tables.figures(
        f"deploy {policy.name} ({summary['mode']}), architecture {policy.arch}, seed {args.seed}", rows
    )


def _true_cell(args: argparse.Namespace) -> str:
    """What the virtual cell is, in words: a preset's draw (around --true-cell's file), a cell file, cell.toml."""
    if args.preset:
        return args.preset + (f", drawn around {args.true_cell}" if args.true_cell else "")
    return args.virtual_cell or args.true_cell or "cell.toml's"


def _settings(args: argparse.Namespace, cell: CellConfig) -> DeploySettings:
    from dualarm_sim.task.workspace import grid_point, workspace_for
    from hardware.deploy.settings import DeploySettings

    goal = None
    if args.goal:
        xy, theta = flags.pose(args.goal)
        goal = (grid_point(workspace_for(cell), xy, "--goal"), theta)
    return DeploySettings(
        port=args.port,
        virtual=args.virtual,
        goal=goal,
        episodes=args.episodes,
        seed=args.seed,
        dry=args.dry_run,
        log_path=args.log,
        camera_spec=args.camera,
        camera_record=args.camera_record,
        time_scale=args.time_scale,
        closed_loop=args.closed_loop,
        self_calibrate=args.self_calibrate,
        perturb=args.perturb,
        keep_going=args.keep_going,
        preset=args.preset,
        virtual_cell=load_config(args.virtual_cell) if args.virtual_cell else None,
        record=args.record,
        true_cell=load_config(args.true_cell) if args.true_cell else None,
    )
