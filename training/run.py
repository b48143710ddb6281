"""A training run as `dualarm train` makes it: train, save the checkpoint, evaluate it, save again, plot.

    from training.run import RunSettings, run
    result = run(RunSettings(arch="b", steps=20_000, out=Path("runs/mine")), load_config())

The weights are on disk (in the partial folder of `training.run_folder`) before the evaluation starts, so a
run that fails there keeps them; the folder becomes `out` only when everything is written.
"""

from __future__ import annotations

import csv
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dualarm_sim.config import CellConfig
from dualarm_sim.envs.handover import HandoverAEnv, HandoverBEnv, HandoverEnv
from dualarm_sim.errors import DualarmError
from dualarm_sim.experiments.evaluation import EvalSettings, run_tasks
from dualarm_sim.progress import Progress, quiet
from dualarm_sim.task.dynamics import check_margin
from dualarm_sim.task.noise import NoiseProfile
from training.arms import train_arms
from training.curves import training_curves
from training.hyperparams import HyperParams, load_hyperparams
from training.policy import DQNPolicy, save_checkpoint
from training.run_folder import run_folder
from training.train import History, metadata, pick_device, stages, total_env_steps, train_network
from training.train import Progress as TrainingProgress  # a step count and figures; dualarm_sim's is a bar

EVAL_SEED = 12_345  # the evaluation tasks written into policy.json; no training run draws from it
FILES = ("policy.pt", "policy.json", "log.csv", "curves.png")
# The robust recipe's second stage: the plain policy fine-tuned in the stochastic mode (docs/results.md §4).
# Trained on the noise from scratch, improved_b learnt a policy worse than the plain one on that very noise
# (52-53 % against 57 % on wide_fitted, and 76-80 % of noise-free tasks): it never sees the exact moves
# that the plain policy masters first, and with the default miss cost a margin is not worth a move.
ROBUST_FINETUNE = {"a": "finetune_robust_a", "b": "finetune_robust"}


@dataclass(frozen=True)
class RunSettings:
    """One run: the architecture, its hyperparameters (`hyperparams`: a file or a name in training/configs/,
    default improved_<arch>), the step budget (None: the config's), seed, device, output folder (default
    runs/<config>-seed<S>; `force` replaces a run there), evaluation tasks, a checkpoint to start from (`init`)
    and the kinematic env's stochastic mode (`noise`)."""

    arch: str
    hyperparams: str | Path | None = None
    steps: int | None = None
    refine_steps: int | None = None
    seed: int = 0
    device: str = "auto"
    out: Path | None = None
    force: bool = False
    eval_episodes: int = 1000
    init: Path | None = None
    noise: NoiseProfile | None = None


@dataclass(frozen=True)
class TrainingRun:
    """What a run made: its hyperparameters, folder, wall time, env steps (in all, and per stage of each
    network) and the evaluation written into policy.json."""

    hp: HyperParams
    out: Path
    wall_s: float
    steps: int
    stages: dict[str, int]
    evaluation: dict
    plain: TrainingRun | None = None  # the robust recipe's first stage, a run of its own

    @property
    def files(self) -> list[str]:
        return [str(self.out / f) for f in FILES] + ([] if self.plain is None else self.plain.files)

    def as_dict(self) -> dict[str, Any]:
        return {
            "out": str(self.out),
            "wall_time_s": round(self.wall_s, 1),
            "steps": self.steps,
            "stages": self.stages,
            "evaluation": self.evaluation,
            "files": self.files,
            **(
                {} if self.plain is None else {"plain": {k: v for k, v in self.plain.as_dict().items() if k != "files"}}
            ),
        }


def hyperparams(settings: RunSettings, cell: CellConfig) -> tuple[HyperParams, DQNPolicy | None]:
    """The run's hyperparameters (the config's, with the step budget) and the policy it starts from; no
    pretraining from a trained `init`."""
    hp = load_hyperparams(settings.hyperparams or f"improved_{settings.arch}")
    if hp.arch != settings.arch:
        raise DualarmError(f"--config {settings.hyperparams} is for architecture {hp.arch}, not --arch {settings.arch}")
    hp = hp.with_steps(settings.steps, settings.refine_steps)
    try:
        check_margin(hp.terms.final_margin, cell.task.orientation_tolerance, f"{hp.name}'s final_margin_deg")
    except ValueError as exc:
        raise DualarmError(str(exc)) from None
    if settings.init is None:
        return hp, None
    init = DQNPolicy(settings.init, cell)
    if (init.arch, init.hp.encoding) != (hp.arch, hp.encoding):
        raise DualarmError(
            f"--init {settings.init}: a policy for architecture {init.arch} with the "
            f"'{init.hp.encoding}' encoding; {hp.name} trains {hp.arch} with '{hp.encoding}'"
        )
    return dataclasses.replace(hp, pretrain_head_steps=0, pretrain_full_steps=0), init  # it is trained already


def robust(settings: RunSettings) -> bool:
    """Whether `settings` ask for the robust recipe: a stochastic mode, and neither a config nor a start given."""
    return settings.noise is not None and settings.hyperparams is None and settings.init is None


def run(settings: RunSettings, cell: CellConfig, progress: Progress = quiet) -> TrainingRun:
    """Train, save, evaluate on the EVAL_SEED tasks, save with the evaluation, plot the curves.

    The robust recipe (`robust`): first the plain policy (improved_<arch>, noise-free, into OUT-plain), then
    that policy fine-tuned on the noise (ROBUST_FINETUNE, into OUT); `steps` and `refine_steps` budget each stage."""
    if not robust(settings):
        return _run(settings, cell, progress)
    arch = settings.arch
    out = Path(settings.out or f"runs/robust_{arch}-seed{settings.seed}")
    plain = _run(dataclasses.replace(settings, noise=None, out=out.with_name(f"{out.name}-plain")), cell, progress)
    tuned = _run(
        dataclasses.replace(settings, hyperparams=ROBUST_FINETUNE[arch], init=plain.out, out=out), cell, progress
    )
    by_stage = {**{f"plain {name}": steps for name, steps in plain.stages.items()}, **tuned.stages}
    return dataclasses.replace(
        tuned, wall_s=plain.wall_s + tuned.wall_s, steps=plain.steps + tuned.steps, stages=by_stage, plain=plain
    )


def _run(settings: RunSettings, cell: CellConfig, progress: Progress) -> TrainingRun:
    hp, init = hyperparams(settings, cell)
    device = pick_device(settings.device)
    out = Path(settings.out or f"runs/{hp.name}-seed{settings.seed}")
    total, plan = total_env_steps(hp), {s.name: s.steps for s in stages(hp)}  # plan: each network's
    noise = settings.noise
    with run_folder(out, replace=settings.force) as work:
        with progress(total, "training") as tick:

            def report(steps: int, eps: float, mean_return: float, mean_moves: float) -> None:
                tick(steps, f"eps {eps:.3f}  return {mean_return:6.2f}  length {mean_moves:5.2f}")

            networks, history, wall = run_training(
                hp, cell, settings.seed, device, work, report, noise, None if init is None else init.networks
            )
        probe = _probe_env(hp, cell)
        n_obs, n_actions = int(probe.observation_space.shape[0]), int(probe.action_space.n)

        def save(evaluation: Any) -> None:  # None until the evaluation is done
            meta = metadata(hp, cell, settings.seed, networks, wall, n_obs, n_actions, evaluation, noise, history.kept)
            if init is not None:
                meta["init"] = {
                    "checkpoint": str(settings.init),
                    "commit": init.meta.get("commit"),
                    "steps": init.meta.get("steps"),
                }
            save_checkpoint(work, networks, meta)

        save(None)  # the weights are on disk, in the partial folder if what follows fails
        policy = DQNPolicy.in_memory(hp, networks)
        summary = run_tasks(
            policy.for_env,
            hp.arch,
            cell,
            EVAL_SEED,
            settings.eval_episodes,
            terms=hp.terms,
            label=f"evaluating {hp.name}",
            progress=progress,
            settings=EvalSettings(noise=noise),
        ).summary()
        summary["seed"] = EVAL_SEED
        summary["noise"] = None if noise is None else noise.name  # evaluated in the env it trained in
        save(summary)
        training_curves(history, work / "curves.png", f"{hp.name}, seed {settings.seed}")
    return TrainingRun(hp, out, wall, total, plan, summary)


def run_training(
    hp: HyperParams,
    cell: CellConfig,
    seed: int,
    device: torch.device,
    out: Path,
    progress: TrainingProgress | None = None,
    noise: NoiseProfile | None = None,
    init: dict[str, torch.nn.Module] | None = None,
) -> tuple[dict, History, float]:
    """Train every network of `hp` and write log.csv; returns (networks, history, wall seconds).

    `init`: trained networks by name ('left'/'right' or 'policy') to start from."""
    init = init or {}
    out.mkdir(parents=True, exist_ok=True)
    history = History()
    t0 = time.perf_counter()
    fields = [
        "step",
        "stage",
        "policy",
        "epsilon",
        "mean_return",
        "mean_moves",
        "success_rate",
        "loss",
        "updates",
        "greedy_success",
        "greedy_moves",
        "greedy_success_clean",
        "wall_s",
    ]
    with open(out / "log.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()

        def write(row: dict) -> None:
            writer.writerow(row)
            fh.flush()  # a run stopped early keeps its log

        if hp.arch == "a":
            networks = train_arms(hp, cell, seed, device, history, progress, write, noise, init)
        else:
            networks = {
                "policy": train_network(
                    hp,
                    cell,
                    seed,
                    device,
                    history,
                    None,
                    progress,
                    csv_writer=write,
                    noise=noise,
                    init=init.get("policy"),
                ).q
            }
    return networks, history, time.perf_counter() - t0


def _probe_env(hp: HyperParams, cell: CellConfig) -> HandoverEnv:
    if hp.arch == "a":
        return HandoverAEnv(config=cell, **hp.terms.env_options())
    return HandoverBEnv(config=cell, **hp.terms.env_options())
