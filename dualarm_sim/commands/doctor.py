"""`dualarm doctor`: the bring-up checklist of the real cell (or the virtual one), with the fix for each failure."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from dualarm_sim import arguments
from dualarm_sim.commands import deploy_flags, flags, progress, tables
from dualarm_sim.config import load_config

if TYPE_CHECKING:
    from rich.table import Table

    from hardware.doctor import Report

STATUS = {"pass": "[green]pass[/]", "fail": "[bold red]FAIL[/]", "skip": "[yellow]skip[/]"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "doctor",
        help="check the cell before a run: serial port, SSC-32, every channel, camera, cards, calibration files",
        description="List the serial ports and cameras, then check each part of the cell as deploy uses it. "
        "The arms move: each servo a little and back, each gripper held up to the camera. Exit 0 only when "
        "every check passes (1: a check failed).",
    )
    flags.common(p)
    deploy_flags.where(p, required=False)
    deploy_flags.true_cell(p)
    deploy_flags.devices(p)
    deploy_flags.clock(p)
    p.add_argument("--seed", type=arguments.seed, default=0, help="virtual cell: the seed of its draw and noise")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hardware.doctor import CHECKS, DoctorSettings, diagnose

    cell = load_config(args.cell)
    settings = DoctorSettings(
        port=args.port,
        virtual=args.virtual,
        camera_spec=args.camera,
        baudrate=args.baud or DoctorSettings.baudrate,
        calibration=args.calibration,
        camera_calibration=args.camera_calibration,
        seed=args.seed,
        time_scale=args.time_scale,
        preset=args.preset,
        virtual_cell=load_config(args.virtual_cell) if args.virtual_cell else None,
    )
    if not args.virtual:
        print(
            "dualarm doctor: the arms will move (each servo a little, each gripper up to the camera): stand clear",
            file=sys.stderr,
        )
    with progress.for_args(args)(len(CHECKS), "checking the cell") as tick:
        report = diagnose(cell, settings, on_check=lambda check: tick(live=check.name))
    if args.json:
        tables.emit_json(report.as_dict())
    else:
        tables.show(*_render(report))
    return 0 if report.ok else 1


def _render(report: Report) -> list[Table | str]:
    """The ports and cameras found, the checklist (one row a check), and the verdict."""
    from rich.markup import escape
    from rich.table import Table

    ports = ", ".join(f"{p['device']} ({p['description']})" for p in report.ports) or "none"
    cameras = ", ".join(f"{c['spec']} ({c['name']})" for c in report.cameras) or "none"
    table = Table(title=f"dualarm doctor: the {'virtual' if report.virtual else 'real'} cell")
    for name in ("", "check", "found", "fix"):
        table.add_column(name)
    for check in report.checks:
        table.add_row(STATUS[check.status], check.name, escape(check.found), escape(check.fix))
    failed, skipped = (sum(c.status == status for c in report.checks) for status in ("fail", "skip"))
    verdict = "[green]every check passed[/]" if report.ok else f"[bold red]{failed} failed[/]"
    if skipped:
        verdict += f", {skipped} not checked (each needs a part that failed)"
    return [escape(f"serial ports: {ports}"), escape(f"cameras: {cameras}"), table, verdict]
