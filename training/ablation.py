"""One config with some of its values changed, trained briefly: the reproduction's ablations (issue 19, item 1).

    python -m training.ablation paper_a --arm left scale_inputs=true refused_reward=-25

trains one network (architecture a: the final arm's, `--arm`) through the config's stages with the
values given (`field=value`, the value in TOML/JSON syntax) and prints one JSON object: the greedy
success and mean moves on the training log's fixed check tasks (`train.CHECK_TASKS` of them, drawn
from `train.CHECK_SEED`) at the end and at their best, and the wall time. A full run, both arms and
1000 evaluation tasks, is `dualarm train` with a config file holding the same values.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tomllib
from collections.abc import Sequence
from pathlib import Path

import torch

from dualarm_sim.config import load_config, parse_table
from dualarm_sim.errors import DualarmError
from training.hyperparams import HyperParams, load_hyperparams
from training.train import CHECK_TASKS, History, train_network


def changed(hp: HyperParams, assignments: Sequence[str]) -> HyperParams:
    """`hp` with `field=value` assignments applied (value as a TOML value); a DualarmError names a bad one."""
    table = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(hp).items()}
    for item in assignments:
        key, sep, text = item.partition("=")
        if not sep:
            raise DualarmError(f"{item!r}: give field=value")
        try:
            table[key] = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError as exc:
            raise DualarmError(f"{item!r}: the value is not TOML ({exc})") from None
    return parse_table(table, HyperParams, Path("command line"))  # checks every field as a config file


def run(config: str, assignments: Sequence[str], arm: str = "left", seed: int = 0) -> dict:
    hp = changed(load_hyperparams(config), assignments)
    history = History()
    train_network(hp, load_config(), seed, torch.device("cpu"), history, arm if hp.arch == "a" else None)
    last = history.rows[-1]
    best = max(history.rows, key=lambda r: r["greedy_success"])
    return {
        "config": hp.name,
        "changes": list(assignments),
        "network": arm if hp.arch == "a" else "policy",
        "seed": seed,
        "check_tasks": CHECK_TASKS,
        "success": last["greedy_success"],
        "mean_moves": last["greedy_moves"],
        "best_success": best["greedy_success"],
        "best_at_step": best["step"],
        "wall_s": round(history.wall_s(), 1),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.ablation", description=__doc__.split("\n")[0])
    parser.add_argument("config", help="hyperparameter file or name in training/configs/")
    parser.add_argument("changes", nargs="*", metavar="FIELD=VALUE")
    parser.add_argument("--arm", choices=("left", "right"), default="left", help="architecture a's final arm")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_intermixed_args(argv)  # changes before or after --arm
    try:
        print(json.dumps(run(args.config, args.changes, args.arm, args.seed)))
    except DualarmError as exc:  # a bad config name or assignment: said, not a traceback
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
