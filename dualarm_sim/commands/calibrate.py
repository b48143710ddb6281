"""`dualarm calibrate`: jog every servo to its reference poses and write the servo calibration file."""

from __future__ import annotations

import argparse
from pathlib import Path

from dualarm_sim import arguments
from dualarm_sim.commands import flags
from dualarm_sim.config import load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="jog each servo to reference poses and write a servo calibration file")
    flags.common(p, json_flag=False)
    p.add_argument("--port", required=True, metavar="DEV", help="the SSC-32's serial port")
    p.add_argument(
        "--out",
        type=flags.TOML_FILE,
        default=Path("calibration.toml"),
        metavar="FILE",
        help="the calibration file to write (default: calibration.toml)",
    )
    p.add_argument("--baud", type=arguments.baud, default=None, help="the SSC-32's baud rate (default 9600)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hardware.calibration import calibrate_on_port

    options = {"baudrate": args.baud} if args.baud else {}
    calibration = calibrate_on_port(args.port, load_config(args.cell), args.out, **options)
    print(f"calibration written to {calibration.source}; use it with: dualarm deploy --calibration {args.out}")
    return 0
