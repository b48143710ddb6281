"""`dualarm train`: a DQN training run (training.run): checkpoint, metadata, log, curves and its evaluation."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from dualarm_sim import arguments
from dualarm_sim.commands import flags, progress, tables
from dualarm_sim.config import load_config

# The noise profile a deploy mode's policy trains on (fitted to the `wide` physics cell in that mode, assets/noise/).
DEPLOY_NOISE = {"closed-loop": "wide_closed_loop", "open-loop": "wide_fitted"}

# The names --config takes, read off the folder (training.hyperparams.CONFIG_DIR): the training package is
# found here, and imported only when a run starts.
_training = importlib.util.find_spec("training")
assert _training is not None and _training.origin is not None  # one distribution with dualarm_sim
TRAINING_CONFIGS = Path(_training.origin).parent / "configs"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="DQN training; writes policy.pt, policy.json, log.csv and curves.png")
    flags.common(p, cell_flags=("--cell",))
    p.add_argument("--arch", choices=("a", "b"), required=True)
    p.add_argument(
        "--config",
        type=arguments.InputFile("hyperparameter", arguments.stems(TRAINING_CONFIGS)),
        default=None,
        metavar="FILE",
        help="hyperparameter file or name in training/configs/ (default: improved_<arch>)",
    )
    p.add_argument(
        "--steps",
        type=arguments.Count(1),
        default=None,
        metavar="N",
        help="the run's budget of env steps after pretraining: the task stage and the refining stage "
        "together, split in the config's proportion, rounded (a config without a refining stage "
        "keeps none; default: the config's two summed)",
    )
    p.add_argument(
        "--refine-steps",
        type=arguments.Count(),
        default=None,
        metavar="M",
        help="the refining stage's share of that budget (0: none); the task stage gets the rest, so "
        "M must be less than it",
    )
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    p.add_argument(
        "--out",
        type=arguments.output_folder,
        default=None,
        metavar="DIR",
        help="output folder (default: runs/<config>-seed<S>), refused if it holds files unless --force; "
        "the run is written to a hidden .<name>.*.partial folder beside it and moved into place "
        "when complete, so a run that fails or is stopped leaves DIR untouched and keeps its "
        "partial folder (log.csv included)",
    )
    p.add_argument(
        "--force", action="store_true", help="replace a non-empty --out folder, once the new run is complete"
    )
    p.add_argument("--eval-episodes", type=flags.EPISODES, default=1000)
    p.add_argument(
        "--init",
        type=arguments.InputFile("checkpoint"),
        default=None,
        metavar="CKPT",
        help="start from this checkpoint's weights (fine-tuning; pretraining stages are skipped)",
    )
    flags.noise_flags(p, default="--deploy's")
    p.add_argument(
        "--deploy",
        choices=tuple(DEPLOY_NOISE),
        default="closed-loop",
        help="with --randomize: how the policy will be deployed, and so the noise it trains on: 'closed-loop' "
        "(default; the camera-guided moves, noise profile wide_closed_loop) or 'open-loop' (wide_fitted); "
        "--noise names another profile (e.g. one `fit-noise` fitted to an identified cell). Without --config "
        "and --init, --randomize trains the plain policy first (into OUT-plain), then fine-tunes it on the "
        "noise (finetune_robust)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.task.noise import load_noise_profile
    from training.run import RunSettings
    from training.run import run as train

    randomized = args.randomize or args.noise is not None
    noise = load_noise_profile(args.noise or DEPLOY_NOISE[args.deploy]) if randomized else None
    settings = RunSettings(
        args.arch,
        args.config,
        args.steps,
        args.refine_steps,
        args.seed,
        args.device,
        args.out,
        args.force,
        args.eval_episodes,
        args.init,
        noise,
    )
    done = train(settings, load_config(args.cell), progress.for_args(args))
    if args.json:
        tables.emit_json(done.as_dict())
        return 0
    hp, summary = done.hp, done.evaluation
    mode = "" if noise is None else f", stochastic mode '{noise.name}'"
    table = tables.figures(
        f"Trained {hp.name} (seed {args.seed}{mode}) in {done.wall_s / 60:.1f} min, {done.steps:,} env steps",
        [
            (f"success on {summary['episodes']} evaluation tasks", f"{100 * summary['success_rate']:.1f} %"),
            ("mean moves", f"{summary['mean_moves']:.2f}"),
            (
                "env steps per stage" + (", each network" if hp.arch == "a" else ""),
                "  ".join(f"{name} {steps:,}" for name, steps in done.stages.items()),
            ),
            ("outcomes", tables.counts(summary["outcomes"])),
            *(
                ()
                if done.plain is None
                else [
                    (
                        f"the plain stage ({done.plain.hp.name}, noise-free), in {done.plain.wall_s / 60:.1f} min",
                        f"{100 * done.plain.evaluation['success_rate']:.1f} % of noise-free tasks",
                    )
                ]
            ),
            *(("file", f) for f in done.files),
        ],
    )
    tables.show(table)
    return 0
