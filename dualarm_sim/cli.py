"""`dualarm`: the one command-line entry point.

Every subcommand takes `--config PATH` (another cell); those that report
figures take `--json` and then print exactly one JSON object on stdout.
A user mistake is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import re
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from dualarm_sim import arguments
from dualarm_sim.config import ARMS, ASSETS_DIR, CellConfig, load_config
from dualarm_sim.errors import DualarmError, UnreachableError
from dualarm_sim.sensing_model import SENSING

if TYPE_CHECKING:
    from dualarm_sim.envs.handover import HandoverEnv
    from dualarm_sim.evaluation import Evaluation
    from dualarm_sim.noise import NoiseProfile
    from dualarm_sim.recording import Recording
    from dualarm_sim.workspace import Workspace
    from training.hyperparams import HyperParams
    from training.policy import DQNPolicy

PAPER_MUTUAL = 177  # |M'_m| implied by Table I (354 outputs = 2 x 177)
PAPER_TABLE_II = {"a": (98.8, 2.78), "b": (71.4, 4.54)}  # success %, average steps (simulation)

# What each kind of option may be (dualarm_sim.arguments): checked at parse time, before any work.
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
TRAINING_CONFIGS = ASSETS_DIR.parent / "training" / "configs"


# -- shared plumbing ---------------------------------------------------------------------------


def _common(parser: argparse.ArgumentParser, json_flag: bool = True,
            cell_flags: tuple[str, ...] = ("--config", "--cell")) -> None:
    parser.add_argument(*cell_flags, dest="cell", type=CELL_FILE, default=None, metavar="PATH",
                        help="cell file (default: assets/cell.toml)")
    if json_flag:
        parser.add_argument("--json", action="store_true", help="print one JSON object on stdout, nothing else")


@contextmanager
def _progress(args: argparse.Namespace, total: int, label: str) -> Iterator[Callable[..., None]]:
    """A rich progress bar on a terminal; silent in --json mode or when stderr is not a tty.

    Yields `tick(completed=None, live="")`: one more unit, or `completed` units, with a live text.
    """
    err = Console(stderr=True)
    if getattr(args, "json", False) or not err.is_terminal:
        yield lambda completed=None, live="": None
        return
    columns = (TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[live]}"),
               TimeRemainingColumn())
    with Progress(*columns, console=err, transient=True) as bar:
        task = bar.add_task(label, total=total, live="")

        def tick(completed: int | None = None, live: str = "") -> None:
            if completed is None:
                bar.update(task, advance=1, live=live)
            else:
                bar.update(task, completed=completed, live=live)

        yield tick


def _evaluate(args: argparse.Namespace, config: CellConfig, make_policy: Callable, arch: str, seed: int, episodes: int,
              label: str, encoding: str = "raw", noise: Any = None, env_name: str = "kinematic",
              on_step: Callable | None = None, randomize: Any = None, perturb: float = 0.0, workers: int = 1,
              ray: str | None = None, self_calibrate: int = 0, closed_loop: bool = False,
              sensing: str = "model") -> Evaluation:
    """A policy on the fixed task set of (arch, seed, episodes), with a progress bar (over `workers`
    processes or a Ray cluster when asked)."""
    from dualarm_sim.envs.tasks import evaluation_tasks
    from dualarm_sim.evaluation import evaluate_parallel
    from dualarm_sim.workspace import workspace_for

    tasks, final_arms = evaluation_tasks(workspace_for(config), arch, seed, episodes)
    with _progress(args, episodes, label) as tick:
        return evaluate_parallel(make_policy, arch, tasks, final_arms, workers, on_episode=tick, ray=ray,
                                 config=config, encoding=encoding, noise=noise, seed=seed, env_name=env_name,
                                 on_step=on_step, randomize=randomize, perturb=perturb,
                                 self_calibrate=self_calibrate, closed_loop=closed_loop, sensing=sensing)


def _noise(args: argparse.Namespace) -> NoiseProfile | None:
    """The stochastic mode's profile when --randomize or --noise asks for it, else None."""
    from dualarm_sim.noise import load_noise_profile

    return load_noise_profile(args.noise) if args.randomize or args.noise else None


def _scale_flags(p: argparse.ArgumentParser) -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument("--workers", type=arguments.Count(1, MAX_WORKERS), default=None,
                       help="processes for the physics runs (default: all cores)")
    group.add_argument("--ray", default=None, metavar="ADDRESS",
                       help="run the physics episodes as Ray tasks: 'auto' (this machine's cluster), 'local' "
                            "(start one here) or a cluster address; needs pip install '.[cluster]'")


def _workers(args: argparse.Namespace) -> int:
    return args.workers if args.workers is not None else (os.cpu_count() or 1)


def _figures_table(title: str, target: str | None = None) -> Table:
    """The figure / value (/ target) table the reporting commands print."""
    table = Table(title=title)
    table.add_column("figure")
    table.add_column("value", justify="right")
    if target:
        table.add_column(target, justify="right")
    return table


def _console() -> Console:
    """stdout for tables; wide enough when piped to a file or a log."""
    return Console() if sys.stdout.isatty() else Console(width=150)


def _emit_json(payload: dict) -> None:
    print(json.dumps(payload, indent=2, sort_keys=False))


def _parse_pose(pose: tuple[float, float, float]) -> tuple[np.ndarray, float]:
    """An 'X,Y,DEG' option's numbers (millimetres, degrees) -> (xy metres, yaw radians)."""
    x, y, deg = pose
    return np.array([x, y]) / 1e3, math.radians(deg)


# -- workspace ------------------------------------------------------------------------------------


def cmd_workspace(args: argparse.Namespace) -> int:
    from dualarm_sim.perception.camera_model import camera_coverage
    from dualarm_sim.plots import workspace_figure
    from dualarm_sim.workspace import load_or_compute, unusable

    config = load_config(args.cell)
    ws = load_or_compute(config)  # shown even when too small for a task: this command is how one sees why
    problem = unusable(ws)
    if problem:
        print(f"dualarm: warning: {config.source}: {problem}; plan, eval, train and deploy refuse this cell",
              file=sys.stderr)
    picture = workspace_figure(ws, config, args.out)
    sizes = ws.sizes()
    seen = camera_coverage(ws, config)
    if seen < 1.0:
        print(f"dualarm: warning: {config.source}: the camera sees a block whole at only {100 * seen:.1f} % of M'; "
              f"elsewhere the controller cannot see it: mount it higher (cell.toml [camera] position)",
              file=sys.stderr)
    if args.json:
        _emit_json({**sizes, "paper_mutual": PAPER_MUTUAL, "grid_feasible_3d": {
            "left": int(ws.grid_counts[0]), "right": int(ws.grid_counts[1])},
            "config_hash": config.hash, "usable": problem is None, "camera_sees": seen, "picture": str(picture)})
        return 0
    table = Table(title=f"Manipulation spaces (cell {config.hash}, grid {ws.spacing * 1e3:g} mm)")
    for col in ("space", "points", "note"):
        table.add_column(col)
    table.add_row("M'_L", str(sizes["left"]), "left arm, at the grasp plane")
    table.add_row("M'_R", str(sizes["right"]), "right arm, at the grasp plane")
    table.add_row("M'_m", str(sizes["mutual"]),
                  f"mutual: the hand-over points; paper: {PAPER_MUTUAL} ({sizes['mutual'] - PAPER_MUTUAL:+d})")
    table.add_row("M'", str(sizes["union"]), "union: where tasks start and end")
    table.add_row("in view", f"{100 * seen:.1f} %", "of M', where the camera sees a block whole at any yaw")
    _console().print(table)
    print(f"wrote {picture}")
    return 0


# -- plan -----------------------------------------------------------------------------------------


def cmd_plan(args: argparse.Namespace) -> int:
    if args.start or args.goal:
        if not (args.start and args.goal):
            raise DualarmError("a single query needs both --start and --goal")
        return _plan_query(args)
    summary = plan_episodes(args, args.arch, args.episodes, args.seed, args.max_moves)
    if args.json:
        _emit_json(summary)
    else:
        _console().print(_plan_table([summary]))
    return 0


def plan_episodes(args: argparse.Namespace, arch: str, episodes: int, seed: int, max_moves: int) -> dict:
    """The planner as a closed-loop policy on a fixed task set: the `plan --episodes` figures."""
    from dualarm_sim.planner import PlannerPolicy

    result = _evaluate(args, load_config(args.cell), lambda env: PlannerPolicy(env, max_moves), arch, seed,
                       episodes, f"planner, architecture {arch}")
    return {"arch": arch, "seed": seed, "max_moves": max_moves, **result.summary()}


def _plan_table(summaries: list[dict]) -> Table:
    table = Table(title="Exact minimal-move planner (closed loop, kinematic env)")
    for col in ("arch", "episodes", "success", "mean moves", "moves: count", "yaw error (deg)",
                "latency p50 / p99 (ms)", "paper Table II"):
        table.add_column(col, justify="right")
    for s in summaries:
        paper = PAPER_TABLE_II[s["arch"]]
        table.add_row(
            s["arch"], str(s["episodes"]), f"{100 * s['success_rate']:.1f} %", f"{s['mean_moves']:.2f}",
            " ".join(f"{k}:{v}" for k, v in s["moves_histogram"].items()),
            f"{s['orientation_error_deg']['mean']:.2f} ± {s['orientation_error_deg']['std']:.2f}",
            f"{s['latency_ms']['p50']:.3f} / {s['latency_ms']['p99']:.3f}",
            f"{paper[0]} % / {paper[1]} steps (DQN)")
    return table


def _plan_query(args: argparse.Namespace) -> int:
    from dualarm_sim.dynamics import Rules, carry
    from dualarm_sim.planner import planner_for
    from dualarm_sim.workspace import workspace_for

    config = load_config(args.cell)
    ws = workspace_for(config)
    planner = planner_for(ws, Rules.from_config(config), args.max_moves)
    (start_xy, theta), (goal_xy, goal_theta) = _parse_pose(args.start), _parse_pose(args.goal)
    start, goal = (_grid_index(ws, xy, what) for xy, what in ((start_xy, "start"), (goal_xy, "goal")))
    if args.arch == "a":
        if ws.reach[0, goal] == ws.reach[1, goal]:
            raise UnreachableError("architecture a needs a goal that only one arm reaches (in M' - M'_m); "
                                   f"goal ({goal_xy[0] * 1e3:g}, {goal_xy[1] * 1e3:g}) mm is in the mutual space")
        final_arm = 0 if ws.reach[0, goal] else 1
        plan = planner.solve_a(start, theta, final_arm, float(goal_theta - ws.phi[final_arm, goal]), goal)
    else:
        plan = planner.solve_b(start, theta, goal, goal_theta)
    if plan is None:
        payload = {"found": False, "max_moves": args.max_moves}
        if args.json:
            _emit_json(payload)
        else:
            print(f"no plan within {args.max_moves} moves")
        return 0
    rows: list[dict[str, Any]] = []
    yaw, pos = theta, start
    for arm, dest in plan.moves:
        yaw, pos = float(carry(ws, arm, pos, dest, yaw)), dest
        rows.append({"arm": ARMS[arm], "to_mm": [round(float(v) * 1e3, 1) for v in ws.points[dest]],
                     "yaw_deg": round(math.degrees(yaw), 2)})
    payload = {"found": True, "moves": rows, "n_moves": plan.n_moves,
               "orientation_error_deg": math.degrees(plan.error)}
    if args.json:
        _emit_json(payload)
        return 0
    table = Table(title=f"Plan: {plan.n_moves} move(s), final yaw error {math.degrees(plan.error):.2f} deg")
    for col in ("move", "arm", "place at (mm)", "block yaw after (deg)"):
        table.add_column(col, justify="right")
    for i, row in enumerate(rows, 1):
        table.add_row(str(i), row["arm"], f"({row['to_mm'][0]:.0f}, {row['to_mm'][1]:.0f})", f"{row['yaw_deg']:.2f}")
    _console().print(table)
    return 0


def _grid_index(ws: Workspace, xy: np.ndarray, what: str) -> int:
    index = int(ws.index_of(xy))
    if index < 0:
        nearest = ws.points[int(np.argmin(np.linalg.norm(ws.points - xy, axis=1)))] * 1e3
        raise UnreachableError(f"--{what} ({xy[0] * 1e3:g}, {xy[1] * 1e3:g}) mm is not a point of M' (grid "
                               f"{ws.spacing * 1e3:g} mm); the nearest is ({nearest[0]:.0f}, {nearest[1]:.0f}) mm")
    return index


# -- train / eval -------------------------------------------------------------------------------

EVAL_SEED = 12_345  # the evaluation tasks written into policy.json; no training run draws from it


def cmd_train(args: argparse.Namespace) -> int:
    from training.curves import training_curves
    from training.hyperparams import load_hyperparams
    from training.policy import DQNPolicy, save_checkpoint
    from training.run_folder import run_folder
    from training.train import metadata, pick_device, run_training, stages, total_env_steps

    noise = _noise(args)
    hp = load_hyperparams(args.config or f"improved_{args.arch}")
    if hp.arch != args.arch:
        raise DualarmError(f"--config {args.config} is for architecture {hp.arch}, not --arch {args.arch}")
    hp = hp.with_steps(args.steps, args.refine_steps)
    cell = load_config(args.cell)
    init = None
    if args.init is not None:
        init = DQNPolicy(args.init, cell)
        if (init.arch, init.encoding) != (hp.arch, hp.encoding):
            raise DualarmError(f"--init {args.init}: a policy for architecture {init.arch} with the "
                               f"'{init.encoding}' encoding; {hp.name} trains {hp.arch} with '{hp.encoding}'")
        hp = dataclasses.replace(hp, pretrain_head_steps=0, pretrain_full_steps=0)  # it is trained already
    device = pick_device(args.device)
    out = Path(args.out or f"runs/{hp.name}-seed{args.seed}")
    total, plan = total_env_steps(hp), {s.name: s.steps for s in stages(hp)}  # plan: each network's
    with run_folder(out, replace=args.force) as work:
        with _progress(args, total, "training") as tick:
            def progress(steps: int, eps: float, mean_return: float, mean_moves: float) -> None:
                tick(steps, f"eps {eps:.3f}  return {mean_return:6.2f}  length {mean_moves:5.2f}")

            networks, history, wall = run_training(hp, cell, args.seed, device, work, progress, noise,
                                                   None if init is None else init.networks)
        probe = _probe_env(hp, cell)
        n_obs, n_actions = int(probe.observation_space.shape[0]), int(probe.action_space.n)

        def save(evaluation: Any) -> None:
            meta = metadata(hp, cell, args.seed, networks, wall, n_obs, n_actions, evaluation, noise)
            if init is not None:
                meta["init"] = {"checkpoint": str(args.init), "commit": init.meta.get("commit"),
                                "steps": init.meta.get("steps")}
            save_checkpoint(work, networks, meta)

        save(None)  # the weights are on disk, in the partial folder if what follows fails
        policy = DQNPolicy.in_memory(hp, networks)
        summary = _evaluate(args, cell, policy.for_env, hp.arch, EVAL_SEED, args.eval_episodes,
                            f"evaluating {hp.name}", hp.encoding, noise).summary()
        summary["seed"] = EVAL_SEED
        summary["noise"] = None if noise is None else noise.name  # evaluated in the env it trained in
        save(summary)
        training_curves(history, work / "curves.png", f"{hp.name}, seed {args.seed}")
    result: dict[str, Any] = {"out": str(out), "wall_time_s": round(wall, 1), "steps": total, "stages": plan,
                              "evaluation": summary,
                              "files": [str(out / f) for f in ("policy.pt", "policy.json", "log.csv", "curves.png")]}
    if args.json:
        _emit_json(result)
        return 0
    mode = "" if noise is None else f", stochastic mode '{noise.name}'"
    table = _figures_table(f"Trained {hp.name} (seed {args.seed}{mode}) in {wall / 60:.1f} min, "
                           f"{total:,} env steps")
    table.add_row(f"success on {summary['episodes']} evaluation tasks", f"{100 * summary['success_rate']:.1f} %")
    table.add_row("mean moves", f"{summary['mean_moves']:.2f}")
    table.add_row("env steps per stage" + (", each network" if hp.arch == "a" else ""),
                  "  ".join(f"{name} {steps:,}" for name, steps in plan.items()))
    table.add_row("outcomes", " ".join(f"{k}:{v}" for k, v in summary["outcomes"].items()))
    for f in result["files"]:
        table.add_row("file", f)
    _console().print(table)
    return 0


def _probe_env(hp: HyperParams, cell: CellConfig) -> HandoverEnv:
    from dualarm_sim.envs.handover import HandoverAEnv, HandoverBEnv

    if hp.arch == "a":
        return HandoverAEnv(config=cell, encoding=hp.encoding)
    return HandoverBEnv(config=cell, encoding=hp.encoding)


def cmd_eval(args: argparse.Namespace) -> int:
    from dualarm_sim.planner import PlannerPolicy
    from dualarm_sim.plots import moves_boxplot, outcome_bars

    cell = load_config(args.cell)
    factory, encoding, arch, name = _resolve_policy(args, cell)
    noise = _noise(args)
    if noise is not None and args.env == "physics":
        raise DualarmError("--randomize / --noise: a noise profile drives the kinematic env's stochastic mode; "
                           "the physics env is randomized by the domain-randomization presets")
    if args.perturb and args.env != "physics":
        raise DualarmError("--perturb moves the block or the goal by hand in the physics cell: add --env physics")
    world = f" in {args.env}" + (f", perturbed with probability {args.perturb:g} per step" if args.perturb else "")
    for flag, value in (("--self-calibrate", args.self_calibrate), ("--closed-loop", args.closed_loop),
                        ("--sensing rendered", args.sensing == "rendered")):
        if value and args.env != "physics":
            raise DualarmError(f"{flag} changes how the physics cell moves or senses: add --env physics")
    if args.closed_loop:
        world += ", closed loop"
    if args.sensing == "rendered":
        world += ", rendered sensing"
    scale = {"workers": _workers(args), "ray": args.ray, "self_calibrate": args.self_calibrate,
             "closed_loop": args.closed_loop, "sensing": args.sensing} if args.env == "physics" else {}
    recording = _open_recording(args.record, cell, args.env, f"eval {name}, seed {args.seed}") if args.record \
        else None
    try:
        runs = {name: _evaluate(args, cell, recording.watch(factory) if recording else factory, arch, args.seed,
                                args.episodes, f"evaluating {name}{world}", encoding, noise, args.env,
                                on_step=recording.log_step if recording else None, perturb=args.perturb,
                                **scale)}
    finally:
        recorded = recording.close() if recording else None
    if args.policy != "planner" or args.margin:
        runs["planner (optimum)"] = _evaluate(args, cell, PlannerPolicy, arch, args.seed, args.episodes,
                                              f"planner on the same tasks{world}", noise=noise, env_name=args.env,
                                              perturb=args.perturb, **scale)
    summaries = {k: r.summary() for k, r in runs.items()}
    summary, optimum = summaries[name], summaries.get("planner (optimum)")
    summary["decision_latency_us"] = float(np.median(runs[name].decision_seconds) * 1e6)  # batch 1, CPU
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = [moves_boxplot({k: [e.moves for e in r.episodes] for k, r in runs.items()}, out / "eval_moves.png",
                           f"Moves per episode, architecture {arch}"),
             outcome_bars({k: v["outcomes"] for k, v in summaries.items()}, out / "eval_outcomes.png",
                          f"Outcomes, architecture {arch}")]
    summary.update({"arch": arch, "policy": args.policy, "seed": args.seed, "env": args.env, "perturb": args.perturb,
                    "closed_loop": args.closed_loop, "sensing": args.sensing,
                    "noise": None if noise is None else noise.name,
                    "planner_mean_moves": (optimum or summary)["mean_moves"], "files": [str(f) for f in files]})
    if recorded:
        summary["recording"] = recorded.as_dict()
        summary["files"].append(str(recorded.path))
    if args.json:
        _emit_json(summary)
        return 0
    _console().print(_eval_table(name, summary, optimum, arch))
    for f in files:
        print(f"wrote {f}")
    return 0


def _resolve_policy(args: argparse.Namespace, cell: CellConfig) -> tuple[Callable, str, str, str]:
    """--policy (a checkpoint folder or its policy.pt, 'planner', 'random') and --arch as
    (policy factory, observation encoding, architecture, display name)."""
    from dualarm_sim.planner import PlannerPolicy, check_margin

    if args.margin and args.policy != "planner":
        raise DualarmError(f"--margin is the planner's (--policy planner), not {args.policy}'s")
    if args.policy == "planner":
        try:  # here, not in the worker processes that build the policy
            check_margin(math.radians(args.margin), cell.task.orientation_tolerance)
        except ValueError as exc:
            raise DualarmError(f"--margin: {exc}") from None
        if not args.margin:
            return PlannerPolicy, "raw", args.arch or "b", args.policy
        return (functools.partial(PlannerPolicy, margin=math.radians(args.margin)), "raw", args.arch or "b",
                f"planner, margin {args.margin:g} deg")
    if args.policy == "random":
        return _random_policy(args.seed), "raw", args.arch or "b", args.policy
    from training.policy import DQNPolicy

    policy = DQNPolicy(Path(args.policy), cell)
    if args.arch is not None and args.arch != policy.arch:
        raise DualarmError(f"--arch {args.arch}: the policy {args.policy} is architecture {policy.arch}")
    name = Path(args.policy).name if Path(args.policy).suffix != ".pt" else Path(args.policy).parent.name
    return policy.for_env, policy.encoding, policy.arch, name


class _random_policy:
    """Uniform random actions, seeded per env: a factory that pickles (for worker processes)."""

    def __init__(self, seed: int):
        self.seed = seed

    def __call__(self, env: HandoverEnv) -> Callable[[np.ndarray, dict], int]:
        rng = np.random.default_rng(self.seed)
        return lambda obs, info: int(rng.integers(env.action_space.n))


def _eval_table(name: str, summary: dict, optimum: dict | None, arch: str) -> Table:
    mode = f", stochastic mode '{summary['noise']}'" if summary.get("noise") else ""
    mode += ", MuJoCo physics" if summary.get("env") == "physics" else ""
    table = Table(title=f"Evaluation on {summary['episodes']} tasks (seed {summary['seed']}{mode}), "
                        f"architecture {arch}")
    for col in ("policy", "success", "mean moves", "yaw error (deg)", "cr / crwa / wr / nf"):
        table.add_column(col, justify="right")

    def row(label: str, s: dict) -> None:
        o = s["outcomes"]
        table.add_row(label, f"{100 * s['success_rate']:.1f} %", f"{s['mean_moves']:.2f}",
                      f"{s['orientation_error_deg']['mean']:.2f} ± {s['orientation_error_deg']['std']:.2f}",
                      f"{o['cr']} / {o['crwa']} / {o['wr']} / {o['nf']}")

    row(name, summary)
    if optimum is not None:
        exact = not mode  # the planner's moves are the optimum only in its own, exact model
        row("planner (optimum, same tasks)" if exact else "planner (same tasks)", optimum)
    for a, (success, steps) in PAPER_TABLE_II.items():
        table.add_row(f"paper Table II, arch {a} (simulation)", f"{success} %", f"{steps}", "", "")
    return table


# -- record ---------------------------------------------------------------------------------------


def _open_recording(path: Path, cell: CellConfig, env_name: str, name: str, fps: float | None = None,
                    camera_fps: float | None = None) -> Recording:
    """A Rerun recording of the episodes an evaluation runs (`record`, `eval --record`)."""
    from dualarm_sim.recording import DEFAULT_CAMERA_FPS, DEFAULT_FPS, Recording

    return Recording(path, cell, physics=env_name == "physics", fps=DEFAULT_FPS if fps is None else fps,
                     camera_fps=DEFAULT_CAMERA_FPS if camera_fps is None else camera_fps, name=name)


def cmd_record(args: argparse.Namespace) -> int:
    """Episodes of a policy, headless, into a Rerun .rrd file a person can watch."""
    cell = load_config(args.cell)
    factory, encoding, arch, name = _resolve_policy(args, cell)
    preset = None
    if args.randomize is not None:
        from dualarm_sim.randomization import load_preset

        if args.env != "physics":
            raise DualarmError("--randomize PRESET randomizes the physics env; use --env physics")
        preset = load_preset(args.randomize)
    recording = _open_recording(args.out, cell, args.env, f"{name}, seed {args.seed}, {args.env}", args.fps,
                                args.camera_fps)
    try:
        result = _evaluate(args, cell, recording.watch(factory), arch, args.seed, args.episodes,
                           f"recording {name} in {args.env}", encoding, None, args.env, on_step=recording.log_step,
                           randomize=preset)
    finally:
        recorded = recording.close()
    summary = result.summary()
    payload = {**recorded.as_dict(), "policy": args.policy, "arch": arch, "env": args.env, "seed": args.seed,
               "fps": args.fps if args.env == "physics" else None,
               "camera_fps": args.camera_fps if args.env == "physics" else None,
               "success_rate": summary["success_rate"], "mean_moves": summary["mean_moves"],
               "outcomes": summary["outcomes"]}
    if args.json:
        _emit_json(payload)
        return 0
    table = _figures_table(f"Recorded {name}, arch {arch}: {args.episodes} task(s), {args.env} env")
    table.add_row("success", f"{100 * summary['success_rate']:.1f} %")
    table.add_row("decisions", str(recorded.steps))
    if args.env == "physics":
        table.add_row("simulated time", f"{recorded.sim_time_s:.1f} s")
        table.add_row(f"physics frames ({args.fps:g} Hz) / camera images ({args.camera_fps:g} Hz)",
                      f"{recorded.frames} / {recorded.images}")
    table.add_row("wall time", f"{recorded.wall_time_s:.1f} s")
    table.add_row("file", f"{recorded.path} ({recorded.size_mb:.1f} MB)")
    _console().print(table)
    print(f"wrote {recorded.path}; watch it with: rerun {recorded.path}")
    return 0


# -- bench ----------------------------------------------------------------------------------------


def cmd_bench(args: argparse.Namespace) -> int:
    from dualarm_sim.bench import run_all

    figures = run_all(args.cell, quick=args.quick)
    if args.json:
        _emit_json(figures)
        return 0
    table = _figures_table("dualarm bench (this machine)", "target")
    table.add_row("single env step, median", f"{figures['env_step_us']:.1f} µs", "≤ 30 µs")
    table.add_row("batched env at 4096", f"{figures['batched_steps_per_s'] / 1e6:.2f} M steps/s", "≥ 1 M steps/s")
    table.add_row("planner query p50", f"{figures['planner_p50_ms']:.3f} ms", "")
    table.add_row("planner query p99", f"{figures['planner_p99_ms']:.3f} ms", "≤ 2 ms")
    table.add_row("training, improved_b on CPU", f"{figures['train_steps_per_s']:,.0f} env steps/s", "")
    table.add_row("policy decision, batch 1, CPU", f"{figures['decision_latency_us']:.0f} µs", "≤ 200 µs")
    table.add_row("policy decision, a busy loop on every core", f"{figures['decision_latency_loaded_us']:.0f} µs "
                  f"({figures['decision_latency_load_ratio']:.1f} x idle)", "≤ 2 x idle")
    table.add_row("physics pick-and-place, one core", f"{figures['physics_realtime_factor']:.1f} x real time",
                  "≥ 25 x")
    table.add_row("physics steps", f"{figures['physics_steps_per_s']:,.0f} steps/s", "")
    _console().print(table)
    return 0


# -- compare --------------------------------------------------------------------------------------

PAPER_TABLE_III = {"a": (90.0, 3.67, 4.56, 4.78), "b": (72.0, 4.83, 5.15, 5.12)}  # real cell: %, steps, deg ± deg


def cmd_compare(args: argparse.Namespace) -> int:
    from dualarm_sim.noise import CLOSED_LOOP_PROFILE, load_noise_profile
    from dualarm_sim.plots import compare_figure
    from dualarm_sim.randomization import load_preset

    workers = _workers(args)
    cell = load_config(args.cell)
    factory, encoding, arch, name = _resolve_policy(args, cell)
    noise = load_noise_profile(args.noise if args.noise or not args.closed_loop else CLOSED_LOOP_PROFILE)
    wide = load_preset(args.preset)
    results, files = _compare_runs(args, cell, (factory, encoding, arch, name), noise, wide, workers, args.record,
                                   args.ray, args.perturb, args.self_calibrate, args.closed_loop, args.sensing)
    out = Path(args.out)
    loop = (", closed loop" if args.closed_loop else "") + (", rendered sensing" if args.sensing == "rendered" else "")
    plot = compare_figure(results, out / "compare.png", f"{name}: kinematic vs physics{loop}, {args.episodes} tasks")
    summary = {**{k: {key: v[key] for key in ("episodes", "success_rate", "mean_moves", "orientation_error_deg",
                                              "outcomes", "unstable_episodes", "wall_s_per_move", "sensing")
                      if key in v} for k, v in results.items()},
               "policy": args.policy, "arch": arch, "seed": args.seed, "noise": noise.name, "preset": wide.name,
               "workers": workers, "ray": args.ray, "perturb": args.perturb, "closed_loop": args.closed_loop,
               "sensing": args.sensing,
               "files": [str(plot), *files]}
    if args.json:
        _emit_json(summary)
        return 0
    _console().print(_compare_table(f"{name} on {args.episodes} tasks (seed {args.seed}): kinematic vs physics{loop}",
                                    {name: results}, arch, noise.name, wide.name, args.perturb))
    _print_unstable(results)
    print(f"wrote {plot}")
    return 0


def _compare_runs(args: argparse.Namespace, cell: CellConfig, policy: tuple, noise: Any, preset: Any, workers: int,
                  record: Path | None = None, ray: str | None = None, perturb: float = 0.0, self_calibrate: int = 0,
                  closed_loop: bool = False, sensing: str = "model") -> tuple[dict, list]:
    """One policy's (results per env, recording files) on the task set of (arch, args.seed, args.episodes);
    with `perturb`, a run of the nominal physics cell perturbed by hand; with `self_calibrate`, one of the
    randomized cell calibrating itself before each episode; `closed_loop`: every physics run camera-guided;
    `sensing`: how every physics run senses."""
    from dualarm_sim.envs.tasks import evaluation_tasks
    from dualarm_sim.evaluation import evaluate_parallel
    from dualarm_sim.workspace import workspace_for

    factory, encoding, arch, name = policy
    tasks, final_arms = evaluation_tasks(workspace_for(cell), arch, args.seed, args.episodes)
    runs = {"kinematic": {}, "kinematic_randomized": {"noise": noise},
            "physics_nominal": {"env_name": "physics"},
            "physics_wide": {"env_name": "physics", "randomize": preset}}
    if perturb:
        runs["physics_perturbed"] = {"env_name": "physics", "perturb": perturb}
    if self_calibrate:
        runs["physics_wide_calibrated"] = {"env_name": "physics", "randomize": preset, "self_calibrate": self_calibrate}
    results, files = {}, []
    for env_name, options in runs.items():
        physics = options.get("env_name") == "physics"
        parallel, cluster = (workers, ray) if physics else (1, None)
        if physics:
            options = {**options, "closed_loop": closed_loop, "sensing": sensing}
        recording, make = None, factory
        if record is not None and env_name == "physics_wide":  # the hooks run here: one process
            recording = _open_recording(record, cell, "physics", f"{name}, seed {args.seed}, physics wide")
            options, make = {**options, "on_step": recording.log_step}, recording.watch(factory)
        try:
            with _progress(args, args.episodes, f"{name} in {env_name}") as tick:
                results[env_name] = evaluate_parallel(make, arch, tasks, final_arms, parallel, on_episode=tick,
                                                      ray=cluster, config=cell, encoding=encoding, seed=args.seed,
                                                      **options).summary()
        finally:
            if recording is not None:
                files.append(str(recording.close().path))
    return results, files


def _result_cells(r: dict) -> tuple[str, str, str, str]:
    """An evaluation summary as table cells: success, mean moves, yaw error mean ± std, outcome counts."""
    e = r["orientation_error_deg"]
    return (f"{100 * r['success_rate']:.1f} %", f"{r['mean_moves']:.2f}", f"{e['mean']:.2f} ± {e['std']:.2f}",
            " / ".join(str(v) for v in r["outcomes"].values()))


def _print_unstable(results: dict) -> None:
    for env_name, r in results.items():
        if r.get("unstable_episodes"):
            print(f"{env_name}: {r['unstable_episodes']} episode(s) of a randomized cell diverged in MuJoCo "
                  f"(counted as nf)")


def _compare_table(title: str, per_policy: dict, arch: str, noise_name: str, preset_name: str,
                   perturb: float = 0.0) -> Table:
    table = Table(title=title)
    for col in ("policy", "env", "success", "mean moves", "yaw error (deg)", "cr / crwa / wr / nf"):
        table.add_column(col, justify="right")
    labels = {"kinematic": "kinematic", "kinematic_randomized": f"kinematic, noise '{noise_name}'",
              "physics_nominal": "physics, nominal cell", "physics_wide": f"physics, preset '{preset_name}'",
              "physics_perturbed": f"physics, nominal, perturbed p = {perturb:g}",
              "physics_wide_calibrated": f"physics, preset '{preset_name}', self-calibrated"}
    for name, results in per_policy.items():
        for key, r in results.items():
            table.add_row(name, labels[key], *_result_cells(r))
    success, steps = PAPER_TABLE_II[arch]
    table.add_row("paper", f"Table II, arch {arch} (simulation)", f"{success} %", f"{steps}", "", "")
    success, steps, err, std = PAPER_TABLE_III[arch]
    table.add_row("paper", f"Table III, arch {arch} (real cell)", f"{success} %", f"{steps}", f"{err} ± {std}", "")
    return table


# -- sweep ----------------------------------------------------------------------------------------


def cmd_sweep(args: argparse.Namespace) -> int:
    from dualarm_sim.envs.tasks import evaluation_tasks
    from dualarm_sim.evaluation import evaluate_parallel
    from dualarm_sim.plots import sweep_figure
    from dualarm_sim.randomization import PARAMETERS, load_preset
    from dualarm_sim.workspace import workspace_for

    workers = _workers(args)
    cell = load_config(args.cell)
    factory, encoding, arch, name = _resolve_policy(args, cell)
    base = load_preset(args.preset)
    presets = [base.with_fixed(args.param, v) for v in args.values]  # every value checked before any run
    tasks, final_arms = evaluation_tasks(workspace_for(cell), arch, args.seed, args.episodes)
    param = PARAMETERS[args.param]
    points = []
    for value, preset in zip(args.values, presets, strict=True):
        with _progress(args, args.episodes, f"{name}, {args.param} = {value:g} {param.unit}") as tick:
            r = evaluate_parallel(factory, arch, tasks, final_arms, workers, on_episode=tick, ray=args.ray,
                                  config=cell, encoding=encoding, seed=args.seed, env_name="physics",
                                  randomize=preset, closed_loop=args.closed_loop, sensing=args.sensing).summary()
        points.append({"value": value, **{k: r[k] for k in ("success_rate", "mean_moves", "orientation_error_deg",
                                                            "outcomes", "unstable_episodes")}})
    plot = sweep_figure(points, args.param, param.unit, Path(args.out) / "sweep.png",
                        f"{name} in physics, {args.episodes} tasks per value (preset '{base.name}' otherwise)")
    result = {"policy": args.policy, "arch": arch, "param": args.param, "unit": param.unit, "preset": base.name,
              "closed_loop": args.closed_loop, "sensing": args.sensing,
              "episodes": args.episodes, "seed": args.seed, "points": points, "files": [str(plot)]}
    if args.json:
        _emit_json(result)
        return 0
    table = Table(title=f"{name} across {args.param} ({args.episodes} tasks each, seed {args.seed}, "
                        f"preset '{base.name}' otherwise)")
    for col in (f"value ({param.unit})", "success", "mean moves", "yaw error (deg)", "cr / crwa / wr / nf"):
        table.add_column(col, justify="right")
    for pt in points:
        table.add_row(f"{pt['value']:g}", *_result_cells(pt))
    _console().print(table)
    _print_unstable({f"{args.param} = {p['value']:g}": p for p in points})
    print(f"wrote {plot}")
    return 0


# -- fit-noise ------------------------------------------------------------------------------------


def cmd_fit_noise(args: argparse.Namespace) -> int:
    from dualarm_sim import noise_fit
    from dualarm_sim.noise import load_noise_profile
    from dualarm_sim.perception.eye import OBSERVATION_FRAMES
    from dualarm_sim.plots import noise_fit_figure
    from dualarm_sim.randomization import load_preset

    config, preset = load_config(args.cell), load_preset(args.preset)
    with _progress(args, args.moves, f"moves in physics '{preset.name}'") as tick:
        errors = noise_fit.collect(config, preset, args.moves, args.seed, on_move=tick, closed_loop=args.closed_loop,
                                   sensing=args.sensing)
    n_fit = int(0.7 * args.moves)
    fit, held = errors.subset(slice(0, n_fit)), errors.subset(slice(n_fit, None))
    out = Path(args.out)
    profile = noise_fit.fit_profile(fit, preset, out.stem)
    loop = " --closed-loop" if args.closed_loop else ""
    header = (f"Noise profile fitted by `dualarm fit-noise --preset {preset.name} --moves {args.moves} "
              f"--seed {args.seed}{loop}`\nto randomized physics ({n_fit} moves; {args.moves - n_fit} held out).\n"
              "Sensor noise: the preset's sensing parameters (their mean, on one frame), not fitted,\n"
              f"over the square root of the {OBSERVATION_FRAMES} frames an observation averages.")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(noise_fit.profile_toml(profile, header))
    load_noise_profile(out)  # what was written reads back
    samples = noise_fit.held_out_samples(profile, held, args.seed + 1)
    check = {**noise_fit.held_out_check(samples), "miss_rate": noise_fit.held_out_misses(profile, held)}
    plot = noise_fit_figure(samples, out.with_name(f"{out.stem}_fit.png"),
                            f"Noise profile '{profile.name}' against randomized physics '{preset.name}'")
    result = {"preset": preset.name, "moves": args.moves, "fit_moves": n_fit, "closed_loop": args.closed_loop,
              "placed_rate": float(np.mean(errors.placed)),
              "profile": {"left": dataclasses.asdict(profile.placement.left),
                          "right": dataclasses.asdict(profile.placement.right),
                          "sensor": dataclasses.asdict(profile.sensor)},
              "held_out": check, "files": [str(out), str(plot)]}
    if args.json:
        _emit_json(result)
        return 0
    table = Table(title=f"Noise profile fitted to physics '{preset.name}' ({args.moves} moves, seed {args.seed})")
    for col in ("", "left", "right"):
        table.add_column(col, justify="right")
    left, right = profile.placement.left, profile.placement.right
    table.add_row("position sigma (mm)", f"{left.position_std_mm:.2f}", f"{right.position_std_mm:.2f}")
    table.add_row("yaw sigma (deg) + per turn", f"{left.yaw_std_deg:.2f} + {left.yaw_std_per_turn:.3f}",
                  f"{right.yaw_std_deg:.2f} + {right.yaw_std_per_turn:.3f}")
    table.add_row("yaw tail: share, sigma (deg)", *(f"{100 * p.yaw_tail_probability:.1f} %, {p.yaw_tail_std_deg:.1f}"
                                                     for p in (left, right)))
    table.add_row("miss probability", f"{100 * left.miss_probability:.1f} %", f"{100 * right.miss_probability:.1f} %")
    for key in ("position_error_mm", "yaw_error_deg"):
        ks = check[key]
        table.add_row(f"held-out KS, {key}", f"D = {ks['ks_statistic']:.3f}", f"p = {ks['p_value']:.2f}")
    misses = check["miss_rate"]
    table.add_row("held-out misses, physics / model", f"{100 * misses['physics']:.1f} %",
                  f"{100 * misses['model']:.1f} %")
    table.add_row("moves placed", f"{100 * result['placed_rate']:.1f} %", "")
    _console().print(table)
    for f in result["files"]:
        print(f"wrote {f}")
    return 0


# -- vision-check ---------------------------------------------------------------------------------


def cmd_markers(args: argparse.Namespace) -> int:
    from dualarm_sim.marker_sheet import cards, write_sheet

    config = load_config(args.cell)
    path = write_sheet(config, args.out)
    if args.json:
        _emit_json({"cards": [{"id": i, "black_square_mm": round(1e3 * size, 2), "use": label}
                              for label, i, size in cards(config)], "files": [str(path)]})
        return 0
    for label, i, size in cards(config):
        print(f"id {i}: {1e3 * size:.1f} mm square, {label}")
    print(f"wrote {path}: print it at 100 % (actual size) and measure the squares")
    return 0


def cmd_fit_sensing(args: argparse.Namespace) -> int:
    from dualarm_sim import sensing_fit
    from dualarm_sim.randomization import load_preset
    from dualarm_sim.sensing_model import SENSING_DIR, THIRD_AXIS, load_sensing_model, save_sensing_model

    config, preset = load_config(args.cell), load_preset(args.preset)
    out = Path(args.out) if args.out else SENSING_DIR / f"{preset.name}.toml"
    with _progress(args, args.episodes, f"rendered episodes of '{preset.name}' cells") as tick:
        looks = sensing_fit.collect(config, preset, args.episodes, args.seed, _workers(args), args.ray, on_episode=tick)
    fit, held = sensing_fit.split(looks)
    command = f"dualarm fit-sensing --preset {preset.name} --episodes {args.episodes} --seed {args.seed}"
    model = sensing_fit.fit_model(fit, preset.name, command)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_sensing_model(model, out)
    load_sensing_model(out)  # what was written reads back
    check = sensing_fit.held_out_check(model, held, args.seed + 1)
    result = {"preset": preset.name, "episodes": args.episodes, "fit_episodes": len(fit), "seed": args.seed,
              "model": dataclasses.asdict(model), "held_out": check, "files": [str(out)]}
    if args.json:
        _emit_json(result)
        return 0
    table = Table(title=f"Sensing model fitted to rendered '{preset.name}' ({len(fit)} episodes; "
                        f"{len(held)} held out)")
    for col in ("sense", "looks", "refused in view", "mean (x, y, 3rd)", "cell bias sd", "look sd",
                "held-out KS D, looks about their cell (x, y, 3rd)", "refused held out: rendered / model"):
        table.add_column(col, justify="right")
    for sense in ("block", "gripper", "goal"):
        m, c = model[sense], check[sense]
        ps = ", ".join("-" if c[a] is None or c[a]["residuals"] is None else f"{c[a]['residuals']['ks_statistic']:.2f}"
                       for a in ("x_mm", "y_mm", THIRD_AXIS[sense]))
        refused = c["refused_rate"]
        table.add_row(f"{sense} (mm, mm, {THIRD_AXIS[sense].split('_')[1]})", str(m.looks), f"{100 * m.refused:.1f} %",
                      ", ".join(f"{v:.2f}" for v in m.mean), ", ".join(f"{v:.2f}" for v in m.between_std),
                      ", ".join(f"{v:.2f}" for v in m.within_std), ps,
                      " / ".join("-" if v is None else f"{100 * v:.1f} %" for v in refused.values()))
    _console().print(table)
    print(f"wrote {out}")
    return 0


def cmd_vision_check(args: argparse.Namespace) -> int:
    from dualarm_sim.plots import vision_check_figure
    from dualarm_sim.randomization import load_preset
    from dualarm_sim.vision_check import vision_check

    config, preset = load_config(args.cell), load_preset(args.preset)
    with _progress(args, args.poses, f"scenes of cells drawn from '{preset.name}'") as tick:
        errors = vision_check(config, preset, args.poses, args.seed, on_pose=tick)
    plot = vision_check_figure(errors, args.out, f"Perception against the truth: {args.poses} scenes, preset "
                                                 f"'{preset.name}', seed {args.seed}, after camera calibration")
    result: dict[str, Any] = {name: e.summary() for name, e in errors.items()}
    result.update(poses=args.poses, preset=preset.name, seed=args.seed, files=[str(plot)])
    if args.json:
        _emit_json(result)
        return 0
    table = Table(title=f"Perception on rendered frames of '{preset.name}' cells ({args.poses} scenes, seed "
                        f"{args.seed}), after camera calibration")
    for col in ("object", "position median / p95 (mm)", "yaw median / p95 (deg)", "refused", "seen whole"):
        table.add_column(col, justify="right")

    def pair(stats: dict | None) -> str:
        return "-" if stats is None else f"{stats['median']:.2f} / {stats['p95']:.2f}"

    for name in ("block", "gripper", "goal"):
        r = result[name]
        refused = "-" if r["refused_rate"] is None else f"{100 * r['refused_rate']:.1f} %"
        table.add_row(name, pair(r["position_mm"]), pair(r["yaw_deg"]), refused, str(r["seen"]))
    _console().print(table)
    print(f"wrote {plot}")
    return 0


# -- physics-check --------------------------------------------------------------------------------


def cmd_physics_check(args: argparse.Namespace) -> int:
    from dualarm_sim.physics.check import physics_check

    config = load_config(args.cell)
    with _progress(args, args.moves, "moves in physics") as tick:
        figures = physics_check(config, args.moves, args.seed, on_move=lambda _: tick())
    if args.json:
        _emit_json(figures)
        return 0
    table = _figures_table(f"{args.moves} random feasible moves (seed {args.seed}): physics against the kinematic "
                           "model", "target (nominal cell)")
    pos, yaw = figures["position_error_mm"], figures["yaw_error_deg"]
    table.add_row("grasp success", f"{100 * figures['grasp_success_rate']:.1f} %", "≥ 99 %")
    table.add_row("position error median / p95", f"{pos['median']:.2f} / {pos['p95']:.2f} mm", "median ≤ 3 mm")
    table.add_row("yaw error median / p95", f"{yaw['median']:.2f} / {yaw['p95']:.2f} deg", "≤ 1 / ≤ 3 deg")
    table.add_row("tilt of the placed block, p95", f"{figures['tilt_deg']['p95']:.2f} deg", "≤ 2 deg")
    table.add_row("toothpick slip in the fingers, median", f"{figures['grasp_slip_mm']['median']:.2f} mm", "")
    table.add_row("real-time factor", f"{figures['realtime_factor']:.1f} x", "≥ 25 x")
    _console().print(table)
    return 0


# -- demo -----------------------------------------------------------------------------------------


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job on the embedded defaults: workspace, its picture, the planner on 1000 tasks."""
    from dualarm_sim.plots import workspace_figure
    from dualarm_sim.workspace import workspace_for

    out = Path(args.out)
    config = load_config(args.cell)
    console = _console()
    ws = workspace_for(config)
    sizes = ws.sizes()
    picture = workspace_figure(ws, config, out / "workspace.png")
    console.print(f"[bold]Manipulation spaces[/]: M'_L {sizes['left']}, M'_R {sizes['right']}, "
                  f"M'_m {sizes['mutual']} (paper {PAPER_MUTUAL}), M' {sizes['union']}")
    summaries = [plan_episodes(args, arch, args.episodes, args.seed, args.max_moves) for arch in ("a", "b")]
    console.print(_plan_table(summaries))
    policy_summary = _demo_policy(args, config, console, summaries[1])
    physics = _demo_physics(args, config, console)
    compared = _demo_compare(args, config, console)
    camera = _demo_camera(args, config, console, out)
    vision = _demo_vision(args, config, console, out)
    sensing = _demo_sensing(args, config, console)
    results = out / "demo.json"
    results.write_text(json.dumps({"workspace": sizes, "planner": summaries, "arch_b_policy": policy_summary,
                                   "physics": physics, "compare": compared, "camera": camera, "vision": vision,
                                   "sensing": sensing}, indent=2))
    table = Table(title="dualarm demo: what was measured and written")
    table.add_column("item")
    table.add_column("value", justify="right")
    table.add_row("|M'_m| (paper 177)", str(sizes["mutual"]))
    for s in summaries:
        table.add_row(f"planner success, arch {s['arch']} ({s['episodes']} tasks)", f"{100 * s['success_rate']:.1f} %")
        table.add_row(f"planner mean moves, arch {s['arch']}", f"{s['mean_moves']:.2f}")
        table.add_row(f"planner p99 latency, arch {s['arch']}", f"{s['latency_ms']['p99']:.3f} ms")
    if policy_summary:
        table.add_row(f"shipped arch_b DQN success ({policy_summary['episodes']} tasks)",
                      f"{100 * policy_summary['success_rate']:.1f} %")
        table.add_row("shipped arch_b DQN mean moves (planner)",
                      f"{policy_summary['mean_moves']:.2f} ({summaries[1]['mean_moves']:.2f})")
    check = physics["check"]
    table.add_row(f"physics: grasp success ({check['moves']} random moves)",
                  f"{100 * check['grasp_success_rate']:.1f} %")
    table.add_row("physics: position / yaw error, median",
                  f"{check['position_error_mm']['median']:.2f} mm / {check['yaw_error_deg']['median']:.2f} deg")
    table.add_row("physics: real-time factor", f"{check['realtime_factor']:.1f} x")
    for name, run in physics["episodes"].items():
        table.add_row(f"physics: {name} success ({run['episodes']} tasks)", f"{100 * run['success_rate']:.1f} %")
    for name, envs in compared.items():
        table.add_row(f"compare: {name} success, kinematic / physics wide / perturbed ({args.compare_episodes} tasks)",
                      " / ".join(f"{100 * envs[k]['success_rate']:.0f} %"
                                 for k in ("kinematic", "physics_wide", "physics_perturbed")))
    table.add_row("camera calibration: mount offset found (set)",
                  f"{', '.join(f'{v:+.1f}' for v in camera['found_mm'])} mm "
                  f"({', '.join(f'{v:+.0f}' for v in camera['offset_mm'])})")
    for name in ("block", "gripper", "goal"):
        pos = vision[name]["position_mm"]
        table.add_row(f"vision-check: {name} position error, median ({args.vision_poses} wide scenes)",
                      "-" if pos is None else f"{pos['median']:.2f} mm")
    for mode, run in sensing.items():
        table.add_row(f"sensing {mode}: arch_b_randomized, physics wide, closed loop ({run['episodes']} tasks)",
                      f"{100 * run['success_rate']:.0f} %, {run['wall_s_per_move']:.2f} s per move")
    table.add_row("file", str(picture))
    table.add_row("file", camera["file"])
    table.add_row("file", vision["file"])
    table.add_row("file", str(results))
    console.print(table)
    return 0


CHECKPOINTS = ASSETS_DIR.parent / "checkpoints"  # the shipped policies


def _shipped_policy(name: str, config: CellConfig) -> DQNPolicy | None:
    """A shipped DQN policy of checkpoints/, or None when this checkout has none of that name."""
    from training.policy import DQNPolicy

    folder = CHECKPOINTS / name
    return DQNPolicy(folder, config) if (folder / "policy.pt").exists() else None


def _demo_compare(args: argparse.Namespace, config: CellConfig, console: Console) -> dict:
    """The shipped arch_b against arch_b_randomized in the envs of `dualarm compare` (a few tasks), the
    physics cell open loop and then camera-guided."""
    from dualarm_sim.noise import CLOSED_LOOP_PROFILE, load_noise_profile
    from dualarm_sim.randomization import load_preset

    wide = load_preset("wide")
    few = argparse.Namespace(**{**vars(args), "episodes": args.compare_episodes})
    compared = {}
    for closed_loop in (False, True):
        noise = load_noise_profile(CLOSED_LOOP_PROFILE if closed_loop else None)
        runs = {}
        for name in ("arch_b", "arch_b_randomized"):
            policy = _shipped_policy(name, config)
            if policy is None:
                continue
            runs[name], _ = _compare_runs(few, config, (policy.for_env, policy.encoding, "b", name), noise, wide,
                                          os.cpu_count() or 1, perturb=DEMO_PERTURB, closed_loop=closed_loop)
        loop = ", closed loop" if closed_loop else ", open loop"
        console.print(_compare_table(f"dualarm compare{' --closed-loop' if closed_loop else ''} on "
                                     f"{args.compare_episodes} tasks (seed {args.seed})", runs, "b", noise.name,
                                     wide.name, DEMO_PERTURB))
        compared.update({f"{name}{loop}": r for name, r in runs.items()})
    return compared


DEMO_PERTURB = 0.3  # the demo's closed-loop check: a hand moves the block or the goal after 30 % of the steps
DEMO_CAMERA_OFFSET_MM = (12.0, -8.0, 15.0)


def _demo_camera(args: argparse.Namespace, config: CellConfig, console: Console, out: Path) -> dict:
    """Camera calibration on the virtual cell, its camera mounted off by DEMO_CAMERA_OFFSET_MM."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from hardware.camera_calibration import calibrate_virtual, calibration_toml

    fitted, rms, points = calibrate_virtual(config, np.array(DEMO_CAMERA_OFFSET_MM) * 1e-3, 9)
    path = out / "camera.toml"
    path.write_text(calibration_toml(fitted, rms, len(points), "dualarm demo: the virtual cell's camera, mounted "
                                                               f"{DEMO_CAMERA_OFFSET_MM} mm off"))
    found = [round(float(v), 2) for v in 1e3 * (fitted.position - np.asarray(config.camera.position))]
    console.print(f"[bold]Camera calibration[/] (virtual cell, camera {DEMO_CAMERA_OFFSET_MM} mm off): found "
                  f"{found} mm from {len(points)} marks, {rms:.3f} px RMS")
    return {"offset_mm": list(DEMO_CAMERA_OFFSET_MM), "found_mm": found, "rms_px": rms, "file": str(path)}


def _demo_vision(args: argparse.Namespace, config: CellConfig, console: Console, out: Path) -> dict:
    """`dualarm vision-check` on a few scenes of a wide cell: perception on rendered frames after calibration."""
    from dualarm_sim.plots import vision_check_figure
    from dualarm_sim.randomization import load_preset
    from dualarm_sim.vision_check import vision_check

    with _progress(args, args.vision_poses, "vision-check scenes") as tick:
        errors = vision_check(config, load_preset("wide"), args.vision_poses, args.seed, on_pose=tick)
    plot = vision_check_figure(errors, out / "vision_check.png", f"vision-check: {args.vision_poses} scenes of "
                                                                  f"wide cells, seed {args.seed}")
    summary = {name: e.summary() for name, e in errors.items()}
    console.print("[bold]Perception[/] on rendered frames of a wide cell, after calibration: " + ", ".join(
        f"{name} {s['position_mm']['median']:.2f} mm" for name, s in summary.items() if s["position_mm"]))
    return {**summary, "poses": args.vision_poses, "file": str(plot)}


def _demo_sensing(args: argparse.Namespace, config: CellConfig, console: Console) -> dict:
    """arch_b_randomized in wide physics cells, camera-guided, sensing through rendered frames and through the
    model fitted to them, on the same few tasks and cells."""
    from dualarm_sim.randomization import load_preset

    policy = _shipped_policy("arch_b_randomized", config)
    if policy is None:
        return {}
    runs = {mode: _evaluate(args, config, policy.for_env, "b", args.seed, args.compare_episodes,
                            f"arch_b_randomized, {mode} sensing", policy.encoding, env_name="physics",
                            randomize=load_preset("wide"), workers=os.cpu_count() or 1, closed_loop=True,
                            sensing=mode).summary() for mode in ("rendered", "model")}
    console.print("[bold]Sensing[/] (arch_b_randomized, wide physics, closed loop): " + ", ".join(
        f"{mode} {100 * r['success_rate']:.0f} % at {r['wall_s_per_move']:.2f} s per move" for mode, r in runs.items()))
    return {mode: {k: r[k] for k in ("episodes", "success_rate", "mean_moves", "wall_s_per_move", "sensing")}
            for mode, r in runs.items()}


def _demo_physics(args: argparse.Namespace, config: CellConfig, console: Console) -> dict:
    """Random moves in physics against the kinematic model, then the planner and arch_b in the MuJoCo cell."""
    from dualarm_sim.physics.check import physics_check
    from dualarm_sim.planner import PlannerPolicy

    with _progress(args, args.physics_moves, "moves in physics") as tick:
        check = physics_check(config, args.physics_moves, args.seed, on_move=lambda _: tick())
    n = args.physics_episodes
    runs = {"planner": _evaluate(args, config, PlannerPolicy, "b", args.seed, n, "planner in physics",
                                 env_name="physics").summary()}
    policy = _shipped_policy("arch_b", config)
    if policy is not None:
        runs["arch_b DQN"] = _evaluate(args, config, policy.for_env, "b", args.seed, n, "arch_b in physics",
                                       policy.encoding, env_name="physics").summary()
    for name, run in runs.items():
        run.update(seed=args.seed, env="physics")
        console.print(_eval_table(name, run, runs["planner"] if name != "planner" else None, "b"))
    return {"check": check, "episodes": runs}


def _demo_policy(args: argparse.Namespace, config: CellConfig, console: Console, planner_b: dict) -> dict | None:
    """The shipped arch_b policy on the planner's tasks (architecture b, same seed)."""

    policy = _shipped_policy("arch_b", config)
    if policy is None:
        console.print("[yellow]no shipped policy checkpoints/arch_b; skipping its evaluation[/]")
        return None
    summary = _evaluate(args, config, policy.for_env, "b", args.seed, args.episodes, "shipped arch_b policy",
                        policy.encoding).summary()
    summary.update(seed=args.seed, policy=str(CHECKPOINTS / "arch_b"))
    console.print(_eval_table("shipped arch_b (DQN)", summary, planner_b, "b"))
    return summary


# -- deploy / calibrate ---------------------------------------------------------------------------


def cmd_deploy(args: argparse.Namespace) -> int:
    """The policy closed loop on the real cell (--port) or the virtual one (--virtual)."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # the virtual camera renders headless
    from dualarm_sim.workspace import workspace_for
    from hardware.calibration import load_calibration
    from hardware.camera_calibration import load_camera_calibration
    from hardware.deploy import DeployInterrupted, deploy

    cell = load_config(args.cell)
    factory, encoding, arch, name = _resolve_policy(args, cell)
    goal = None
    if args.goal:
        xy, theta = _parse_pose(args.goal)
        goal = (_grid_index(workspace_for(cell), xy, "goal"), theta)
    calibration = load_calibration(cell, args.calibration) if args.calibration else None
    camera_model = load_camera_calibration(args.camera_calibration, cell) if args.camera_calibration else None
    echo = (lambda line: print(line, file=sys.stderr)) if args.json else print
    options = {"baudrate": args.baud} if args.baud else {}
    # Deploy records what the loop saw and decided, step by step (the cell's frames run in the controller).
    recording = _open_recording(args.record, cell, "kinematic", f"deploy {name}, seed {args.seed}") \
        if args.record else None
    try:
        with _progress(args, args.episodes, f"deploying {name}") as tick:
            summary = deploy(cell, factory, arch, encoding, port=args.port, virtual=args.virtual, goal=goal,
                             episodes=args.episodes, seed=args.seed, dry=args.dry_run, log_path=args.log,
                             camera_spec=args.camera, calibration=calibration, time_scale=args.time_scale,
                             echo=echo, on_episode=tick, settings={"policy": args.policy},
                             on_step=recording.log_step if recording else None, camera_model=camera_model,
                             **options)
    except DeployInterrupted as exc:
        print(f"dualarm: {exc}", file=sys.stderr)
        return 130
    finally:
        if recording is not None:
            recorded = recording.close()
            print(f"wrote {recorded.path}", file=sys.stderr)
    summary["policy"] = args.policy
    if args.json:
        _emit_json(summary)
        return 0
    table = _figures_table(f"deploy {name} ({summary['mode']}), architecture {arch}, seed {args.seed}")
    table.add_row("episodes", str(summary["episodes"]))
    table.add_row("success", f"{100 * summary['success_rate']:.1f} %")
    table.add_row("mean moves", f"{summary['mean_moves']:.2f}")
    table.add_row("outcomes (camera)", " ".join(f"{k}:{v}" for k, v in summary["outcomes"].items()))
    vision = summary["vision_error"]
    if vision["position_mm_median"] is not None:
        table.add_row("vision error, median (against the simulation)",
                      f"{vision['position_mm_median']:.2f} mm / {vision['yaw_deg_median']:.2f} deg")
    table.add_row("wall time", f"{summary['wall_time_s']:.1f} s")
    table.add_row("log", summary["log"])
    _console().print(table)
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Jog every servo to its reference poses and write the calibration file."""
    from hardware.calibration import calibrate_on_port

    options = {"baudrate": args.baud} if args.baud else {}
    calibration = calibrate_on_port(args.port, load_config(args.cell), args.out, **options)
    print(f"calibration written to {calibration.source}; use it with: dualarm deploy --calibration {args.out}")
    return 0


def cmd_calibrate_camera(args: argparse.Namespace) -> int:
    """Put the block at marks over the table, detect it, and fit where the camera really is."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dualarm_sim.perception.camera_fit import calibrate, marks
    from hardware.camera import open_camera
    from hardware.camera_calibration import calibrate_virtual, calibration_toml, load_camera_calibration

    cell = load_config(args.cell)
    marks_seen = []
    seen = lambda k, mark: marks_seen.append(mark)  # noqa: E731
    if args.virtual:
        offset = np.array(args.camera_offset)
        fitted, rms, points = calibrate_virtual(cell, offset, args.marks, seen)
    else:
        camera = open_camera(args.camera, cell)
        points = marks(cell, args.marks)

        def place(k: int, xy: np.ndarray) -> None:
            input(f"mark {k + 1} of {len(points)}: put the block's centre at ({1e3 * xy[0]:.0f}, {1e3 * xy[1]:.0f}) "
                  f"mm, arms out of view, then press Enter ")
        with camera:
            fitted, rms = calibrate(camera, cell, place, points, seen)
    header = (f"Camera calibration by `dualarm calibrate-camera` from {len(points)} marks "
              f"({'virtual cell' if args.virtual else args.camera}).\nUse it with: dualarm deploy "
              f"--camera-calibration {args.out}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(calibration_toml(fitted, rms, len(points), header))
    load_camera_calibration(args.out, cell)  # what was written reads back
    shift = 1e3 * (fitted.position - np.asarray(cell.camera.position))
    result: dict[str, Any] = {"position_mm": [round(1e3 * float(v), 2) for v in fitted.position],
              "shift_from_cell_mm": [round(float(v), 2) for v in shift], "rms_px": round(rms, 3),
              "marks": marks_seen, "files": [str(args.out)]}
    if args.json:
        _emit_json(result)
        return 0
    table = _figures_table(f"Camera calibrated from {len(points)} marks")
    table.add_row("camera position (mm)", ", ".join(f"{v:.1f}" for v in result["position_mm"]))
    table.add_row("off cell.toml's by (mm)", ", ".join(f"{v:+.1f}" for v in result["shift_from_cell_mm"]))
    table.add_row("residual (px RMS)", f"{rms:.3f}")
    table.add_row("file", str(args.out))
    _console().print(table)
    return 0


# -- entry point ------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from dualarm_sim.planner import DEFAULT_MAX_MOVES

    parser = arguments.Parser(prog="dualarm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("workspace", help="compute M'_L, M'_R, M'_m; print their sizes; write the picture")
    _common(p)
    p.add_argument("--out", type=arguments.OutputFile(arguments.PICTURE_SUFFIXES), default=Path("workspace.png"),
                   help="picture path, .png, .pdf or .svg (default: workspace.png)")
    p.set_defaults(func=cmd_workspace)

    p = sub.add_parser("plan", help="the exact minimal-move planner: one query, or --episodes N statistics")
    _common(p)
    p.add_argument("--episodes", type=EPISODES, default=1000)
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--arch", choices=("a", "b"), default="b")
    p.add_argument("--max-moves", type=MAX_MOVES, default=DEFAULT_MAX_MOVES, help="move cap of the search")
    p.add_argument("--start", type=POSE, metavar="X,Y,DEG", help="one query: start position (mm) and yaw (deg)")
    p.add_argument("--goal", type=POSE, metavar="X,Y,DEG", help="one query: goal position (mm) and yaw (deg)")
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("train", help="DQN training; writes policy.pt, policy.json, log.csv and curves.png")
    _common(p, cell_flags=("--cell",))
    p.add_argument("--arch", choices=("a", "b"), required=True)
    p.add_argument("--config", type=arguments.InputFile("hyperparameter", arguments.stems(TRAINING_CONFIGS)),
                   default=None, metavar="FILE",
                   help="hyperparameter file or name in training/configs/ (default: improved_<arch>)")
    p.add_argument("--steps", type=arguments.Count(1), default=None, metavar="N",
                   help="the run's budget of env steps after pretraining: the task stage and the refining stage "
                        "together, split in the config's proportion, rounded (a config without a refining stage "
                        "keeps none; default: the config's two summed)")
    p.add_argument("--refine-steps", type=arguments.Count(), default=None, metavar="M",
                   help="the refining stage's share of that budget (0: none); the task stage gets the rest, so "
                        "M must be less than it")
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    p.add_argument("--out", type=arguments.output_folder, default=None, metavar="DIR",
                   help="output folder (default: runs/<config>-seed<S>), refused if it holds files unless --force; "
                        "the run is written to a hidden .<name>.*.partial folder beside it and moved into place "
                        "when complete, so a run that fails or is stopped leaves DIR untouched and keeps its "
                        "partial folder (log.csv included)")
    p.add_argument("--force", action="store_true",
                   help="replace a non-empty --out folder, once the new run is complete")
    p.add_argument("--eval-episodes", type=EPISODES, default=1000)
    p.add_argument("--init", type=arguments.InputFile("checkpoint"), default=None, metavar="CKPT",
                   help="start from this checkpoint's weights (fine-tuning; pretraining stages are skipped)")
    _noise_flags(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("eval", help="success rate, moves, yaw error and outcomes of a policy on a fixed task set")
    _common(p)
    _policy_flags(p, episodes=1000)
    p.add_argument("--env", choices=("kinematic", "physics"), default="kinematic")
    p.add_argument("--out", type=arguments.output_folder, default=Path("eval_out"), help="folder for the plots")
    p.add_argument("--record", type=RECORDING, default=None, metavar="PATH",
                   help="also write a Rerun recording (.rrd) of the policy's episodes")
    p.add_argument("--perturb", type=arguments.fraction, default=0.0, metavar="P",
                   help="physics: after each step, with probability P, move the block or change the goal by hand")
    p.add_argument("--self-calibrate", type=SIGHTINGS, default=0, metavar="N",
                   help="physics: before each episode each arm shows its gripper to the camera at N points, and "
                        "the moves are aimed through the fitted correction")
    _physics_flags(p)
    _scale_flags(p)
    _noise_flags(p)
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("record", help="a headless Rerun recording (.rrd) of a policy's episodes")
    _common(p)
    _policy_flags(p, episodes=1)
    p.add_argument("--env", choices=("physics", "kinematic"), default="physics")
    p.add_argument("--out", type=RECORDING, default=Path("run.rrd"), help="the .rrd file (default: run.rrd)")
    p.add_argument("--fps", type=arguments.positive(1000.0, "Hz"), default=30.0,
                   help="physics frames per simulated second (default 30)")
    p.add_argument("--camera-fps", type=arguments.Number(0.0, 100.0, unit="Hz"), default=15.0,
                   help="top-camera images per simulated second, 0 for none (default 15)")
    p.add_argument("--randomize", type=PRESET, default=None, metavar="PRESET",
                   help="domain-randomization preset of the physics env (none, nominal, wide or a file)")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("compare", help="the same tasks in the kinematic and the physics envs, nominal and randomized")
    _common(p)
    _policy_flags(p, episodes=100)
    p.add_argument("--noise", type=NOISE, default=None, metavar="PROFILE",
                   help="the kinematic env's noise profile (default: the shipped default profile, or its "
                        "closed-loop twin with --closed-loop)")
    p.add_argument("--preset", type=PRESET, default="wide", help="randomization preset of the randomized physics")
    _scale_flags(p)
    p.add_argument("--perturb", type=arguments.fraction, default=0.0, metavar="P",
                   help="also run the nominal physics cell with the block moved or the goal changed by hand, "
                        "with probability P after each step")
    p.add_argument("--self-calibrate", type=SIGHTINGS, default=0, metavar="N",
                   help="also run the randomized physics with each cell calibrating itself first: each arm shows "
                        "its gripper to the camera at N points")
    _physics_flags(p)
    p.add_argument("--out", type=arguments.output_folder, default=Path("compare_out"), help="folder for the plot")
    p.add_argument("--record", type=RECORDING, default=None, metavar="PATH",
                   help="also write a Rerun recording (.rrd) of the randomized physics episodes")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("sweep", help="a policy in physics across the values of one randomization parameter")
    _common(p)
    _policy_flags(p, episodes=50)
    p.add_argument("--param", required=True, metavar="NAME", help="parameter, e.g. servo.calibration_offset_deg "
                   "(every servo, arm or axis it covers held at the value)")
    p.add_argument("--values", type=arguments.Number(), nargs="+", required=True, metavar="V",
                   help="the values to evaluate at")
    p.add_argument("--preset", type=PRESET, default="none",
                   help="the other parameters' randomization (default none: all nominal, the swept one alone)")
    _physics_flags(p)
    _scale_flags(p)
    p.add_argument("--out", type=arguments.output_folder, default=Path("sweep_out"), help="folder for the plot")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("fit-noise", help="fit the kinematic env's stochastic mode to randomized physics")
    _common(p)
    p.add_argument("--preset", type=PRESET, default="wide", help="randomization preset (name or file)")
    p.add_argument("--moves", type=arguments.Count(20, MAX_EPISODES), default=200,
                   help="physics moves to collect, 70 %% fitted and 30 %% held out (at least 20; default 200)")
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--out", type=TOML_FILE, required=True, metavar="PROFILE",
                   help="the noise profile (.toml) to write")
    _physics_flags(p)
    p.set_defaults(func=cmd_fit_noise)

    p = sub.add_parser("markers", help="the goal card and gripper fiducials to print, at true size on an A4 sheet")
    _common(p)
    p.add_argument("--out", type=arguments.OutputFile((".pdf", ".png", ".svg")), default="markers.pdf",
                   help="the sheet (.pdf, .png or .svg; default markers.pdf)")
    p.set_defaults(func=cmd_markers)

    p = sub.add_parser("fit-sensing", help="fit the physics env's fast sensing model to rendered sensing")
    _common(p)
    p.add_argument("--preset", type=PRESET, default="wide", help="randomization preset (name or file)")
    p.add_argument("--episodes", type=arguments.Count(10, MAX_EPISODES), default=60,
                   help="rendered physics episodes (closed loop, self-calibrated), 70 %% fitted and 30 %% held "
                        "out (at least 10; default 60)")
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--out", type=TOML_FILE, default=None, metavar="MODEL",
                   help="the sensing model (.toml) to write (default: assets/sensing/<preset>.toml, which the "
                        "physics env's model sensing reads)")
    _scale_flags(p)
    p.set_defaults(func=cmd_fit_sensing)

    p = sub.add_parser("vision-check", help="perception against the simulation's truth on rendered frames of "
                                            "randomized cells, after camera calibration")
    _common(p)
    p.add_argument("--preset", type=PRESET, default="wide", help="randomization preset (name or file)")
    p.add_argument("--poses", type=EPISODES, default=200, help="scenes: block, goal card and grippers (default 200)")
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--out", type=arguments.OutputFile(arguments.PICTURE_SUFFIXES), default=Path("vision_check.png"),
                   help="the plot of the errors over the table (default: vision_check.png)")
    p.set_defaults(func=cmd_vision_check)

    p = sub.add_parser("physics-check", help="random feasible moves in the kinematic model and in physics")
    _common(p)
    p.add_argument("--moves", type=EPISODES, default=500)
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.set_defaults(func=cmd_physics_check)

    p = sub.add_parser("bench", help="performance figures of this machine")
    _common(p)
    p.add_argument("--quick", action="store_true", help="a tenth of the samples (a smoke run)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("demo", help="the main job on the embedded defaults (what `make demo` runs)")
    _common(p, json_flag=False)
    p.add_argument("--out", type=arguments.output_folder, default=Path("demo_out"))
    p.add_argument("--episodes", type=EPISODES, default=1000)
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--max-moves", type=MAX_MOVES, default=DEFAULT_MAX_MOVES)
    p.add_argument("--physics-moves", type=EPISODES, default=20, help="random moves of the physics check")
    p.add_argument("--physics-episodes", type=EPISODES, default=10, help="tasks run in the MuJoCo cell")
    p.add_argument("--compare-episodes", type=EPISODES, default=3, help="tasks of the closing `compare`")
    p.add_argument("--vision-poses", type=EPISODES, default=10, help="scenes of the closing `vision-check`")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("deploy", help="run a policy closed loop on the real cell (--port) or the virtual one")
    _common(p)
    _policy_flags(p, episodes=1)
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", default=None, metavar="DEV", help="the SSC-32's serial port, e.g. /dev/ttyUSB0")
    where.add_argument("--virtual", action="store_true",
                       help="the virtual cell: a virtual SSC-32 on a pty and a rendered camera on the MuJoCo cell")
    p.add_argument("--goal", type=POSE, metavar="X,Y,DEG", default=None,
                   help="goal position (mm) and yaw (deg) of every episode (default: random goals from --seed)")
    p.add_argument("--dry-run", action="store_true", help="print the SSC-32 commands instead of sending them")
    p.add_argument("--log", type=arguments.OutputFile((".jsonl",)), default=None, metavar="FILE",
                   help="JSON-lines log of every command and pose (default: deploy_logs/deploy-<time>.jsonl)")
    p.add_argument("--camera", default="realsense", metavar="SPEC",
                   help="realsense[:SERIAL] or opencv:N|PATH (real cell only; default realsense)")
    p.add_argument("--camera-calibration", type=arguments.InputFile("camera calibration"), default=None,
                   metavar="FILE",
                   help="the camera as `dualarm calibrate-camera` measured it (default: cell.toml [camera])")
    p.add_argument("--calibration", type=arguments.InputFile("servo calibration"), default=None, metavar="FILE",
                   help="servo calibration (default: hardware/calibration/nominal.toml)")
    p.add_argument("--baud", type=arguments.baud, default=None, help="the SSC-32's baud rate (default 9600)")
    p.add_argument("--time-scale", type=arguments.positive(100.0), default=4.0,
                   help="virtual cell: simulated seconds per wall-clock second (default 4, at most 100)")
    p.add_argument("--record", type=RECORDING, default=None, metavar="PATH",
                   help="also write a Rerun recording (.rrd) of the decisions and the observed poses")
    p.set_defaults(func=cmd_deploy)

    p = sub.add_parser("calibrate-camera", help="fit the camera's pose to the block put at marks on the table")
    _common(p)
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--camera", default=None, metavar="SPEC",
                       help="the real camera: 'realsense' or an OpenCV device (index or path); you place the block")
    where.add_argument("--virtual", action="store_true", help="the MuJoCo cell's camera; the block placed for you")
    p.add_argument("--camera-offset", type=arguments.Numbers(3, "X,Y,Z (millimetres)", 1e-3), default=(0.0, 0.0, 0.0),
                   metavar="X,Y,Z", help="--virtual: mount the simulated camera this far (mm) off cell.toml's position")
    p.add_argument("--marks", type=arguments.Count(4, 100), default=9,
                   help="how many table marks to put the block at (4 to 100; default 9)")
    p.add_argument("--out", type=TOML_FILE, default=Path("camera.toml"), metavar="FILE",
                   help="the camera calibration file to write (default: camera.toml)")
    p.set_defaults(func=cmd_calibrate_camera)

    p = sub.add_parser("calibrate", help="jog each servo to reference poses and write a servo calibration file")
    _common(p, json_flag=False)
    p.add_argument("--port", required=True, metavar="DEV", help="the SSC-32's serial port")
    p.add_argument("--out", type=TOML_FILE, default=Path("calibration.toml"), metavar="FILE",
                   help="the calibration file to write (default: calibration.toml)")
    p.add_argument("--baud", type=arguments.baud, default=None, help="the SSC-32's baud rate (default 9600)")
    p.set_defaults(func=cmd_calibrate)
    return parser


def _policy_flags(p: argparse.ArgumentParser, episodes: int) -> None:
    """What every command that runs a policy on a task set takes."""
    p.add_argument("--policy", type=arguments.InputFile("checkpoint", ("planner", "random")), required=True,
                   help="checkpoint folder or its policy.pt, 'planner' or 'random'")
    p.add_argument("--margin", type=arguments.Number(0.0, 180.0, unit="deg"), default=0.0, metavar="DEG",
                   help="with --policy planner: plan for a final yaw this far inside the orientation tolerance, "
                        "so that a noisy last placement still lands within it (default 0: the shortest plan)")
    p.add_argument("--arch", choices=("a", "b"), default=None)
    p.add_argument("--episodes", type=EPISODES, default=episodes)
    p.add_argument("--seed", type=arguments.seed, default=0)


def _physics_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--closed-loop", action="store_true",
                   help="physics: the camera guides every move (hover over the pick and the place point, see the "
                        "error, correct, descend); default open loop, as the real cell runs today")
    p.add_argument("--sensing", choices=SENSING, default="model",
                   help="physics: how the controller senses the cell: 'rendered' runs perception on rendered "
                        "frames of the true cell (the camera calibrated first), 'model' (default, fast) adds "
                        "errors fitted to rendered sensing to the truth (assets/sensing/<preset>.toml)")


def _noise_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--randomize", action="store_true",
                   help="the kinematic env's stochastic mode: noisy placements and measurements")
    p.add_argument("--noise", type=NOISE, metavar="PROFILE", default=None,
                   help="noise profile file or name in assets/noise/ (default: wide_fitted; implies --randomize)")


_POSE_OPTIONS = ("--start", "--goal")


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
    try:
        args = build_parser().parse_args(_attach_negative_poses(list(argv)))
    except SystemExit as exc:  # --help (0), or a value the parser refused (2, its one line already said)
        return int(exc.code or 0)
    try:
        return args.func(args)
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


if __name__ == "__main__":
    sys.exit(main())
