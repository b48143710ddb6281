"""What the subcommands share: the kinds of their values, the flag groups several take, and reading them.

Every kind is a `dualarm_sim.arguments` type, checked at parse time, before any work.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dualarm_sim import arguments
from dualarm_sim.config import ASSETS_DIR, CellConfig
from dualarm_sim.experiments.policies import checkpoint_path
from dualarm_sim.sensing.sensing_model import SENSING

if TYPE_CHECKING:
    from dualarm_sim.experiments.policies import Choice
    from dualarm_sim.task.noise import NoiseProfile

MAX_EPISODES = 1_000_000  # a million tasks is hours of physics; more is a typo, not a plan
MAX_WORKERS = 256
EPISODES = arguments.Count(1, MAX_EPISODES)
# The planner's meet-in-the-middle tables grow as |M'_m|^(cap // 2): 7 moves is ~5 M entries, 8 ~1 G.
MAX_MOVES = arguments.Count(1, 7)
SIGHTINGS = arguments.Count(0, 100)  # hand-eye self-calibration: gripper sightings per arm
POSE = arguments.Numbers(3, "X,Y,DEG (millimetres, degrees)")
RECORDING = arguments.OutputFile((".rrd",))
TOML_FILE = arguments.OutputFile((".toml",))
CELL_FILE = arguments.InputFile("cell")
PRESET = arguments.InputFile("randomization preset", arguments.stems(ASSETS_DIR / "randomization"))
NOISE = arguments.InputFile("noise profile", arguments.stems(ASSETS_DIR / "noise"))


class CheckpointFile(arguments.InputFile):
    """--policy: a checkpoint's path, or a built-in name; `checkpoints/NAME` finds a shipped policy from any
    folder once the package is installed (`policies.checkpoint_path`)."""

    def __call__(self, text: str) -> str | Path:
        return super().__call__(text if text in self.names else str(checkpoint_path(text)))


POLICY = CheckpointFile("checkpoint", ("planner", "random"))


def common(
    parser: argparse.ArgumentParser, json_flag: bool = True, cell_flags: tuple[str, ...] = ("--config", "--cell")
) -> None:
    """--config/--cell PATH (another cell), and --json for a command that reports figures."""
    parser.add_argument(
        *cell_flags,
        dest="cell",
        type=CELL_FILE,
        default=None,
        metavar="PATH",
        help="cell file (default: assets/cell.toml)",
    )
    if json_flag:
        parser.add_argument("--json", action="store_true", help="print one JSON object on stdout, nothing else")


def policy_flags(p: argparse.ArgumentParser, episodes: int) -> None:
    """What every command that runs a policy on a task set takes."""
    p.add_argument(
        "--policy",
        type=POLICY,
        required=True,
        help="checkpoint folder or its policy.pt, 'planner' or 'random'",
    )
    p.add_argument(
        "--margin",
        type=arguments.Number(0.0, 180.0, unit="deg"),
        default=0.0,
        metavar="DEG",
        help="with --policy planner: plan for a final yaw this far inside the orientation tolerance, "
        "so that a noisy last placement still lands within it (default 0: the shortest plan)",
    )
    p.add_argument("--arch", choices=("a", "b"), default=None)
    p.add_argument("--episodes", type=EPISODES, default=episodes)
    p.add_argument("--seed", type=arguments.seed, default=0)


def episode_flags(p: argparse.ArgumentParser) -> None:
    """What happens to the physics env's cell around its moves: a hand's perturbations, hand-eye calibration."""
    p.add_argument(
        "--perturb",
        type=arguments.fraction,
        default=0.0,
        metavar="P",
        help="physics: after each step, with probability P, move the block or change the goal by hand",
    )
    p.add_argument(
        "--self-calibrate",
        type=SIGHTINGS,
        default=0,
        metavar="N",
        help="physics: before each episode each arm shows its gripper to the camera at N points, and "
        "the moves are aimed through the fitted correction",
    )


def physics_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--closed-loop",
        action="store_true",
        help="physics: the camera guides every move (hover over the pick and the place point, see the "
        "error, correct, descend); default open loop, as the real cell runs today",
    )
    p.add_argument(
        "--sensing",
        choices=SENSING,
        default="model",
        help="physics: how the controller senses the cell: 'rendered' runs perception on rendered "
        "frames of the true cell (the camera calibrated first), 'model' (default, fast) adds "
        "errors fitted to rendered sensing to the truth (assets/sensing/<preset>.toml)",
    )


def noise_flags(p: argparse.ArgumentParser, default: str = "wide_fitted") -> None:
    p.add_argument(
        "--randomize",
        action="store_true",
        help="the kinematic env's stochastic mode: noisy placements and measurements",
    )
    p.add_argument(
        "--noise",
        type=NOISE,
        metavar="PROFILE",
        default=None,
        help=f"noise profile file or name in assets/noise/ (default: {default}; implies --randomize)",
    )


def scale_flags(p: argparse.ArgumentParser) -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--workers",
        type=arguments.Count(1, MAX_WORKERS),
        default=None,
        help="processes for the physics runs (default: all cores)",
    )
    group.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the physics episodes as Ray tasks: 'auto' (this machine's cluster), 'local' "
        "(start one here) or a cluster address; needs pip install '.[cluster]'",
    )


def workers(args: argparse.Namespace) -> int:
    return args.workers if args.workers is not None else (os.cpu_count() or 1)


def noise(args: argparse.Namespace) -> NoiseProfile | None:
    """The stochastic mode's profile when --randomize or --noise asks for it, else None."""
    from dualarm_sim.task.noise import load_noise_profile

    return load_noise_profile(args.noise) if args.randomize or args.noise else None


def pose(value: tuple[float, float, float]) -> tuple[np.ndarray, float]:
    """An 'X,Y,DEG' option's numbers (millimetres, degrees) -> (xy metres, yaw radians)."""
    x, y, deg = value
    return np.array([x, y]) / 1e3, math.radians(deg)


def policy(args: argparse.Namespace, cell: CellConfig) -> Choice:
    """--policy, --arch, --margin (and --seed for 'random') as a playable policy; a checkpoint is loaded
    through the training package, imported only then."""
    from dualarm_sim.experiments.policies import BUILT_IN, resolve

    loader = None
    if args.policy not in BUILT_IN:
        from training.policy import DQNPolicy

        loader = DQNPolicy
    return resolve(args.policy, cell, args.arch, args.margin, args.seed, loader)
