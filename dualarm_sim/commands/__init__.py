"""`dualarm`: the one command-line entry point.

One module per subcommand. Every subcommand takes `--config PATH` (another cell); those that report
figures take `--json` and then print exactly one JSON object on stdout.
A user mistake is one line on stderr and exit code 2.

Each module adds its parser (`add_parser`) and runs it (`run`): parse, call one library function,
render (`tables`). Only these modules reach into the training and hardware packages, and only inside
the `run` that needs them, so that `import dualarm_sim` pulls in neither torch nor pyserial.
"""

from __future__ import annotations

import argparse
import re
import sys

from dualarm_sim import arguments
from dualarm_sim.commands import (
    bench,
    calibrate,
    calibrate_camera,
    compare,
    demo,
    deploy,
    doctor,
    fit_noise,
    fit_sensing,
    identify,
    look,
    markers,
    physics_check,
    plan,
    record,
    sweep,
    train,
    vision_check,
    workspace,
)
from dualarm_sim.commands import eval as evaluate
from dualarm_sim.errors import DualarmError
from dualarm_sim.physics import headless_rendering

# In the order `dualarm --help` lists them.
COMMANDS = (
    workspace,
    plan,
    train,
    evaluate,
    record,
    compare,
    sweep,
    fit_noise,
    markers,
    fit_sensing,
    vision_check,
    physics_check,
    bench,
    demo,
    deploy,
    identify,
    calibrate_camera,
    calibrate,
    doctor,
    look,
)
_POSE_OPTIONS = ("--start", "--goal")


def build_parser() -> argparse.ArgumentParser:
    parser = arguments.Parser(prog="dualarm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def _attach_negative_poses(argv: list[str]) -> list[str]:
    """Let `--goal -150,-150,90` through: argparse would take the value for an option."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] in _POSE_OPTIONS and i + 1 < len(argv) and re.match(r"-[\d.]", argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # Every command that renders (a camera, a recording, a check) does so headless: before any import of
    # mujoco, which reads MUJOCO_GL once (a machine without a display has no GLFW window to render in).
    headless_rendering()
    try:
        args = build_parser().parse_args(_attach_negative_poses(list(argv)))
    except SystemExit as exc:  # --help (0), or a value the parser refused (2, its one line already said)
        return int(exc.code or 0)
    try:
        return int(args.func(args))
    except DualarmError as exc:
        print(f"dualarm: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file the work reads or writes (a full disk, a folder removed meanwhile)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"dualarm: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dualarm: interrupted", file=sys.stderr)
        return 130
