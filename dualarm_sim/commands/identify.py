"""`dualarm identify`: the cell's servo zeros, links, bases, hysteresis and repeatability, from its camera."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from dualarm_sim import arguments
from dualarm_sim.commands import deploy_flags, flags, progress, tables
from dualarm_sim.config import load_config

if TYPE_CHECKING:
    from rich.table import Table

MAX_POSES = 200  # per arm: about 37 min of cell time; more is a typo


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify",
        help="identify the cell from its camera: servo zeros, links, bases, hysteresis, repeatability "
        "(writes cell.toml, preset.toml, identify.jsonl, report.json)",
    )
    flags.common(p)
    where = deploy_flags.where(p)
    where.add_argument(
        "--from-log",
        type=arguments.InputFile("identification log"),
        default=None,
        metavar="LOG",
        help="refit from a saved identify.jsonl instead of running the routine (nothing is sent)",
    )
    deploy_flags.true_cell(p)
    deploy_flags.true_base(p)
    p.add_argument("--seed", type=arguments.seed, default=0, help="the virtual cell's draw and the poses' (default 0)")
    p.add_argument("--out", type=arguments.output_folder, required=True, metavar="DIR", help="where the files go")
    p.add_argument(
        "--poses",
        type=arguments.Count(3, MAX_POSES),
        default=None,
        metavar="N",
        help="poses per arm, each seen seven times (default 40: about 7.5 min of cell time)",
    )
    deploy_flags.connection(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.cell import identification
    from hardware.deploy.settings import DeploySettings
    from hardware.identify import identify_cell, refit

    cell = load_config(args.cell)
    if args.from_log:
        report = refit(cell, args.from_log, args.out)
    else:
        from hardware.calibration import load_calibration
        from hardware.camera_calibration import load_camera_calibration

        settings = DeploySettings(
            port=args.port,
            virtual=args.virtual,
            seed=args.seed,
            camera_spec=args.camera,
            camera_record=args.camera_record,
            time_scale=args.time_scale,
            preset=args.preset,
            virtual_cell=load_config(args.virtual_cell) if args.virtual_cell else None,
            true_cell=load_config(args.true_cell) if args.true_cell else None,
        )
        calibration = load_calibration(cell, args.calibration) if args.calibration else None
        camera_model = load_camera_calibration(args.camera_calibration, cell) if args.camera_calibration else None
        poses = args.poses or identification.POSES
        echo = (lambda line: print(line, file=sys.stderr)) if args.json else print
        options = {"baudrate": args.baud} if args.baud else {}
        with progress.for_args(args)(identification.sightings(poses), "identifying the cell") as tick:
            report = identify_cell(
                cell,
                settings,
                args.out,
                poses,
                calibration=calibration,
                camera_model=camera_model,
                echo=echo,
                tick=tick,
                **options,
            )
    if args.json:
        tables.emit_json(report)
        return 0
    tables.show(_table(report))
    return 0


def _table(report: dict) -> Table:
    truth = report.get("truth")
    rows = [
        (
            name,
            f"{value:+.3f} ± {report['stderr'].get(name, 0.0):.3f}",
            *(() if truth is None else ("" if name not in truth else f"{truth[name]:+.3f}",)),
        )
        for name, value in report["fitted"].items()
    ]
    blank = () if truth is None else ("",)
    rows.append(("residual (mm)", f"{report['residual_rms_mm']:.2f}", *blank))
    rows += [(key, f"{report[key]:.0f}", *blank) for key in ("cell_time_s", "wall_time_s") if key in report]
    rows += [(f"file: {k}", v, *blank) for k, v in report["files"].items()]
    title = "identified cell (deg, mm)"
    return tables.figures(title, rows, target=None if truth is None else "truth (the virtual cell's, for scoring)")
