"""`dualarm deploy`'s own flags, in groups, each added in the order `dualarm deploy --help` lists them."""

from __future__ import annotations

import argparse

from dualarm_sim import arguments
from dualarm_sim.commands import flags


def where(p: argparse.ArgumentParser, required: bool = True) -> argparse._MutuallyExclusiveGroup:
    """Where the run goes: the real cell's serial port or the virtual cell, one of them (`required`: exactly one;
    the group, for a command that takes another source too)."""
    group = p.add_mutually_exclusive_group(required=required)
    group.add_argument("--port", default=None, metavar="DEV", help="the SSC-32's serial port, e.g. /dev/ttyUSB0")
    group.add_argument(
        "--virtual",
        action="store_true",
        help="the virtual cell: a virtual SSC-32 on a pty and a rendered camera on the MuJoCo cell",
    )
    return group


def task(p: argparse.ArgumentParser) -> None:
    """What every episode aims at, and how the loop moves and aims."""
    p.add_argument(
        "--goal",
        type=flags.POSE,
        metavar="X,Y,DEG",
        default=None,
        help="goal position (mm) and yaw (deg) of every episode (default: the goal card's, followed "
        "when it is moved; on the virtual cell laid at random goals from --seed)",
    )
    p.add_argument(
        "--closed-loop",
        action="store_true",
        help="the camera guides every move (hover over the pick and the place point, see the gripper's "
        "error, correct, descend), as `dualarm eval --env physics --closed-loop` does",
    )
    p.add_argument(
        "--self-calibrate",
        type=flags.SIGHTINGS,
        default=0,
        metavar="N",
        help="at the start, each arm shows its gripper to the camera at N points and every move is "
        "aimed through the fitted hand-eye correction (default 0: off)",
    )


def true_cell(p: argparse.ArgumentParser) -> None:
    """The virtual cell as it really is: a preset's draw or a cell file."""
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--preset",
        type=flags.PRESET,
        default=None,
        metavar="PRESET",
        help="virtual cell: the true cell drawn from this randomization preset with --seed (servo "
        "calibration, geometry, camera, friction, light); the controller believes cell.toml",
    )
    group.add_argument(
        "--virtual-cell",
        type=flags.CELL_FILE,
        default=None,
        metavar="FILE",
        help="virtual cell: the true cell as a cell file (the controller believes --cell's)",
    )


def true_base(p: argparse.ArgumentParser) -> None:
    """What a preset draws the virtual cell's truth around, kept apart from the file the controller believes."""
    p.add_argument(
        "--true-cell",
        type=flags.CELL_FILE,
        default=None,
        metavar="FILE",
        help="virtual cell: the cell file --preset draws the truth around, or alone the truth itself "
        "(default: --config's; give it to keep the same cell when the controller's file changes)",
    )


def perturb(p: argparse.ArgumentParser) -> None:
    """The hand at the virtual cell: its perturbations, and whether it lays out the next task after a vision fault."""
    p.add_argument(
        "--perturb",
        type=arguments.fraction,
        default=0.0,
        metavar="P",
        help="virtual cell: after each step, with probability P, a hand moves the block or the goal card",
    )
    p.add_argument(
        "--keep-going",
        action="store_true",
        help="virtual cell: a block or goal card the camera cannot read (a block knocked over) ends that episode "
        "as a vision fault (nf, as compare scores it) and the run goes on; without it the run stops there, as "
        "on the real cell",
    )


def run_log(p: argparse.ArgumentParser) -> None:
    """Whether the commands are sent, and where the run is logged."""
    p.add_argument("--dry-run", action="store_true", help="print the SSC-32 commands instead of sending them")
    p.add_argument(
        "--log",
        type=arguments.OutputFile((".jsonl",)),
        default=None,
        metavar="FILE",
        help="JSON-lines log of every command and pose (default: deploy_logs/deploy-<time>.jsonl)",
    )


def connection(p: argparse.ArgumentParser) -> None:
    """How the controller talks to the cell (its camera, calibration files, serial line and clock), and the
    camera's recording."""
    devices(p)
    p.add_argument(
        "--camera-record",
        type=arguments.OutputFile((".db3",)),
        default=None,
        metavar="FILE",
        help="also write the RealSense camera's frames to FILE (rosbag2 .db3; replay: --camera bag:FILE)",
    )
    clock(p)


def devices(p: argparse.ArgumentParser) -> None:
    """The cell's camera, its calibration files and the SSC-32's baud rate."""
    p.add_argument(
        "--camera",
        default=None,
        metavar="SPEC",
        help="realsense[:SERIAL] (the default) or opencv:N|PATH (no depth: not with --closed-loop or "
        "--self-calibrate); with --virtual, realsense streams the rendered frames through librealsense's "
        "software D435",
    )
    camera_calibration(p)
    p.add_argument(
        "--calibration",
        type=arguments.InputFile("servo calibration"),
        default=None,
        metavar="FILE",
        help="servo calibration (default: hardware/calibration/nominal.toml)",
    )
    p.add_argument("--baud", type=arguments.baud, default=None, help="the SSC-32's baud rate (default 9600)")


def camera_calibration(p: argparse.ArgumentParser) -> None:
    """The camera calibration file vision measures through."""
    p.add_argument(
        "--camera-calibration",
        type=arguments.InputFile("camera calibration"),
        default=None,
        metavar="FILE",
        help="the camera as `dualarm calibrate-camera` measured it (default: cell.toml [camera])",
    )


def clock(p: argparse.ArgumentParser) -> None:
    """The virtual cell's clock."""
    p.add_argument(
        "--time-scale",
        type=arguments.positive(100.0),
        default=4.0,
        help="virtual cell: simulated seconds per wall-clock second (default 4, at most 100)",
    )
