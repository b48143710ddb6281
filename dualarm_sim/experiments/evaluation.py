"""Run a policy over a fixed task set in the kinematic or the physics envs and summarise what happened.

What `dualarm eval`, `compare`, `sweep`, `record` and `plan --episodes` play through: `EvalSettings` says
where and how a task set is played, `run_tasks` plays it (`evaluate`: in one process, `evaluate_parallel`:
in a pool or on Ray). The reports over it are `report`'s (`evaluate_policy`, `record`,
`planner_statistics`); `compare` plays one policy in every env side by side, `sweep` across one
randomization parameter's values.
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_sim.envs.core import PolicyTerms
from dualarm_sim.envs.handover import HandoverAEnv, HandoverBEnv, HandoverEnv
from dualarm_sim.envs.tasks import Tasks
from dualarm_sim.errors import DualarmError, PhysicsError
from dualarm_sim.perception.block import VisionError
from dualarm_sim.progress import Progress, quiet
from dualarm_sim.task.dynamics import OUTCOMES
from dualarm_sim.threads import use_inference_threads

if TYPE_CHECKING:
    import concurrent.futures

    from dualarm_sim.config import CellConfig
    from dualarm_sim.experiments.policies import Policy, PolicyFactory
    from dualarm_sim.experiments.recording import Recording
    from dualarm_sim.physics.randomization import Preset
    from dualarm_sim.task.noise import NoiseProfile

CHUNKS_PER_WORKER = 16  # the parallel evaluation's jobs: a worker plays a chunk of consecutive tasks at a time


@dataclass(frozen=True)
class Episode:
    outcome: str
    moves: int
    steps: int
    orientation_error: float  # radians, at the end
    unstable: bool = False  # a randomized cell's physics diverged: the episode counts as nf
    # The camera did not see the block, or the goal card at the start: the real cell's run stops there
    # (a VisionError, the arms parked); the episode counts as nf.
    vision_fault: bool = False
    # Wall time of the episode (its decisions, moves and sensing): the machine's, not the episode's.
    wall_s: float = field(default=0.0, compare=False)
    sensing: dict | None = None  # the physics env's looks, per sense: {"errors": [...], "in_view": [...]}
    # The block ended within a grid spacing of the goal (a cell env's `at_goal`; the kinematic env's final
    # moves always put it there): a crwa whose block stayed behind has no orientation error at the goal.
    at_goal: bool = True


@dataclass
class Evaluation:
    episodes: list[Episode] = field(default_factory=list)
    decision_seconds: list[float] = field(default_factory=list)

    def summary(self) -> dict:
        """The figures every report uses; angles in degrees, latencies in ms."""
        n = len(self.episodes)
        outcomes = Counter(e.outcome for e in self.episodes)
        # The orientation error of the blocks put down at the goal (the paper's cr and crwa: "at the goal
        # position", with the right or the wrong orientation), not of one a failed final grasp left behind.
        placed = [np.degrees(e.orientation_error) for e in self.episodes if e.outcome in ("cr", "crwa") and e.at_goal]
        moves = Counter(e.moves for e in self.episodes)
        lat = np.array(self.decision_seconds) * 1e3 if self.decision_seconds else np.zeros(1)
        return {
            "episodes": n,
            "success_rate": outcomes["cr"] / n if n else 0.0,
            "mean_moves": float(np.mean([e.moves for e in self.episodes])) if n else 0.0,
            "moves_histogram": {str(k): moves[k] for k in sorted(moves)},
            "outcomes": {name: outcomes[name] for name in OUTCOMES[1:]},
            "orientation_error_deg": {
                "mean": float(np.mean(placed)) if placed else 0.0,
                "std": float(np.std(placed)) if placed else 0.0,
            },
            "latency_ms": {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))},
            "unstable_episodes": sum(e.unstable for e in self.episodes),
            "wall_s_per_move": float(
                sum(e.wall_s for e in self.episodes) / max(1, sum(e.moves for e in self.episodes))
            ),
            **(
                {"sensing": sensing_summary(self.episodes), "vision_faults": sum(e.vision_fault for e in self.episodes)}
                if any(e.sensing for e in self.episodes)
                else {}
            ),
        }


def sensing_summary(episodes: list[Episode]) -> dict:
    """Per sense: looks, the share refused, and the seen errors' median and p95 (position mm; yaw deg or
    height mm), against the simulation's truth."""
    from dualarm_sim.sensing.sensing_model import SENSES, THIRD_AXIS, si_scale

    out = {}
    for sense in SENSES:
        looks = [e for ep in episodes if ep.sensing for e in ep.sensing[sense]["errors"]]
        seen = np.array([e for e in looks if e is not None]).reshape(-1, 3) / si_scale(sense)  # mm, mm, mm | deg
        out[sense] = {
            "looks": len(looks),
            "refused_rate": (len(looks) - len(seen)) / len(looks) if looks else None,
            "position_mm": median_p95(np.linalg.norm(seen[:, :2], axis=1)),
            THIRD_AXIS[sense]: median_p95(np.abs(seen[:, 2])),
        }
    return out


def median_p95(values: Sequence[float] | np.ndarray) -> dict | None:
    """{"median", "p95"} of some errors; None for none."""
    array = np.asarray(values, float)
    return {"median": float(np.median(array)), "p95": float(np.percentile(array, 95))} if array.size else None


def make_envs(
    arch: str,
    config: CellConfig | str | Path | None = None,
    terms: PolicyTerms = PolicyTerms(),
    settings: EvalSettings | None = None,
) -> list[HandoverEnv]:
    """The envs an evaluation plays in (`settings`: where and how; default the kinematic env): architecture a's
    two (one per final arm), or b's one."""
    s = settings if settings is not None else EvalSettings()
    a_env: type[HandoverEnv]
    b_env: type[HandoverEnv]
    options: dict[str, Any]
    if s.physics:
        from dualarm_sim.envs.physics import HandoverPhysicsAEnv, HandoverPhysicsBEnv

        a_env, b_env = HandoverPhysicsAEnv, HandoverPhysicsBEnv
        options = {
            "randomize": s.randomize,
            "perturb": s.perturb,
            "self_calibrate": s.self_calibrate,
            "closed_loop": s.closed_loop,
            "sensing": s.sensing,
        }
    else:
        a_env, b_env, options = HandoverAEnv, HandoverBEnv, {"noise": s.noise}
    if arch == "a":
        return [a_env(final_robot=arm, config=config, **terms.env_options(), **options) for arm in ("left", "right")]
    return [b_env(config=config, **terms.env_options(), **options)]


def evaluate(
    make_policy: PolicyFactory,
    arch: str,
    tasks: Tasks,
    final_arms: np.ndarray | None,
    config: CellConfig | str | Path | None = None,
    settings: EvalSettings | None = None,
    terms: PolicyTerms = PolicyTerms(),
    *,
    seed: int = 0,
    first_episode: int = 0,
    on_episode: Callable[[], None] | None = None,
    on_step: Callable[[HandoverEnv, int | None, float, dict], None] | None = None,
    envs: list[HandoverEnv] | None = None,
) -> Evaluation:
    """Play every task once, in this process, in the envs of `settings` (default the kinematic env);
    architecture a runs each task in the env of its final arm.

    Episode i (counted from `first_episode`) is reset with a seed drawn from (seed, i): with a noise
    profile (the kinematic env's stochastic mode) or a randomization preset every policy evaluated with
    the same seed meets the same draws, however the tasks are split between workers. `on_step(env,
    action, reward, info)` is called after every reset (action None, reward 0) and step (a recording's
    hook). `envs`: the `make_envs` of these settings, built before (a worker keeps its own between chunks).
    """
    settings = settings if settings is not None else EvalSettings()
    if envs is None:
        envs = make_envs(arch, config, terms, settings)
    policies = [make_policy(env) for env in envs]
    result = Evaluation()
    for i in range(len(tasks)):
        which = int(final_arms[i]) if final_arms is not None else 0
        episode_seed = int(np.random.SeedSequence([seed, first_episode + i]).generate_state(1)[0])
        result.episodes.append(
            _episode(envs[which], policies[which], tasks[i], episode_seed, settings, result.decision_seconds, on_step)
        )
        if on_episode:
            on_episode()
    return result


def _episode(
    env: HandoverEnv,
    policy: Policy,
    task: Tasks,
    seed: int,
    settings: EvalSettings,
    decision_seconds: list[float],
    on_step: Callable[[HandoverEnv, int | None, float, dict], None] | None,
) -> Episode:
    """One task played to its end in `env`, each decision's time added to `decision_seconds`."""
    started = time.perf_counter()
    steps, done = 0, False
    info: dict = {"moves": 0}  # until the reset's
    try:
        obs, info = env.reset(seed=seed, options={"task": task})
        if on_step:
            on_step(env, None, 0.0, info)
        while not done:
            t0 = time.perf_counter()
            action = policy(obs, info)
            decision_seconds.append(time.perf_counter() - t0)
            obs, reward, terminated, truncated, info = env.step(action)
            if on_step:
                on_step(env, action, reward, info)
            steps += 1
            done = terminated or truncated
    except (PhysicsError, VisionError) as exc:
        unstable = isinstance(exc, PhysicsError)
        if unstable and settings.randomize is None:
            raise  # the nominal cell must be stable: that is a bug to see, not a statistic
        # A variation at the edge of its ranges can make MuJoCo diverge: reported, not hidden. A block (or the
        # goal card at the start) not seen: where the real cell's run stops.
        return Episode(
            "nf",
            info["moves"],
            steps,
            np.pi,
            unstable=unstable,
            vision_fault=not unstable,
            wall_s=time.perf_counter() - started,
            sensing=_looks(env),
        )
    return Episode(
        info["outcome"],
        info["moves"],
        steps,
        info["orientation_error"],
        wall_s=time.perf_counter() - started,
        sensing=_looks(env),
        at_goal=bool(info.get("at_goal", True)),
    )


def _looks(env: HandoverEnv) -> dict | None:
    """The episode's looks (the physics env's senses): each one's error against the truth (None: refused),
    and whether the object was inside the true camera's image; plain lists, so that episodes compare."""
    senses = getattr(env, "senses", None)
    if senses is None:
        return None
    return {
        k: {"errors": [None if e is None else [float(x) for x in e] for e in v], "in_view": list(senses.in_view[k])}
        for k, v in senses.errors.items()
    }


_WORKER_ENVS: dict[bytes, list[HandoverEnv]] = {}  # a worker's envs, built once (a MuJoCo compile each)


def _worker_envs(
    arch: str, config: CellConfig | str | Path | None, terms: PolicyTerms, settings: EvalSettings
) -> list[HandoverEnv]:
    """This process's envs for these settings, built on first use."""
    import pickle

    key = pickle.dumps((arch, config, terms, dataclasses.replace(settings, workers=1, ray=None)))
    if key not in _WORKER_ENVS:
        _WORKER_ENVS[key] = make_envs(arch, config, terms, settings)
    return _WORKER_ENVS[key]


def _evaluate_chunk(job: tuple) -> Evaluation:
    make_policy, arch, tasks, final_arms, start, config, settings, terms, seed = job
    use_inference_threads()  # a worker process decides at batch 1; the other cores run other workers
    return evaluate(
        make_policy,
        arch,
        tasks,
        final_arms,
        config,
        settings,
        terms,
        seed=seed,
        first_episode=start,
        envs=_worker_envs(arch, config, terms, settings),
    )


def evaluate_parallel(
    make_policy: PolicyFactory,
    arch: str,
    tasks: Tasks,
    final_arms: np.ndarray | None,
    config: CellConfig | str | Path | None,
    settings: EvalSettings,
    terms: PolicyTerms = PolicyTerms(),
    *,
    seed: int = 0,
    on_episode: Callable[[], None] | None = None,
    on_step: Callable[[HandoverEnv, int | None, float, dict], None] | None = None,
) -> Evaluation:
    """`evaluate` split over `settings.workers` processes (one env, one MuJoCo model per worker), or over a
    Ray cluster (`settings.ray`: its address, see `cluster`); the same episodes either way.

    The policy factory must pickle (a class, or a bound method of a picklable policy)."""
    workers, ray = settings.workers, settings.ray
    if on_step or (ray is None and (workers <= 1 or len(tasks) < 2)):
        return evaluate(
            make_policy,
            arch,
            tasks,
            final_arms,
            config,
            settings,
            terms,
            seed=seed,
            on_episode=on_episode,
            on_step=on_step,
        )  # hooks run here
    if ray is not None:
        from dualarm_sim.experiments import cluster

        workers = cluster.connect(ray)
    jobs = _chunks(make_policy, arch, tasks, final_arms, config, settings, terms, seed, workers)
    merged = Evaluation()
    if ray is not None:
        _merge(merged, cluster.ray_map(_evaluate_chunk, jobs), on_episode)
        return merged
    with _process_pool(workers, arch, config, terms, settings) as pool:
        _merge(merged, pool.map(_evaluate_chunk, jobs), on_episode)
    return merged


def _chunks(
    make_policy: PolicyFactory,
    arch: str,
    tasks: Tasks,
    final_arms: np.ndarray | None,
    config: CellConfig | str | Path | None,
    settings: EvalSettings,
    terms: PolicyTerms,
    seed: int,
    workers: int,
) -> list[tuple]:
    """`_evaluate_chunk`'s jobs: the tasks in consecutive chunks, each with where it starts in the task set."""
    # Small chunks: the progress bar moves, and the last ones keep every worker busy to the end (four a
    # worker left one idle for a tenth of a 200-task rendered compare).
    bounds = np.linspace(0, len(tasks), min(len(tasks), workers * CHUNKS_PER_WORKER) + 1).astype(int)
    return [
        (
            make_policy,
            arch,
            tasks[lo:hi],
            None if final_arms is None else final_arms[lo:hi],
            int(lo),
            config,
            settings,
            terms,
            seed,
        )
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)
        if hi > lo
    ]


def _merge(merged: Evaluation, parts: Iterable[Evaluation], on_episode: Callable[[], None] | None) -> None:
    """The chunks' evaluations added to `merged` in order, as each one arrives (one tick per episode)."""
    for part in parts:
        merged.episodes.extend(part.episodes)
        merged.decision_seconds.extend(part.decision_seconds)
        if on_episode:
            for _ in part.episodes:
                on_episode()


def _process_pool(
    workers: int, arch: str, config: CellConfig | str | Path | None, terms: PolicyTerms, settings: EvalSettings
) -> concurrent.futures.ProcessPoolExecutor:
    """`workers` processes on this machine: forked with this process's envs, or where they render, fresh ones."""
    import concurrent.futures
    import multiprocessing

    if settings.sensing == "rendered":
        # A forked child of a process that has rendered (an EGL context) hangs at its first frame: workers that
        # render start from a clean server process instead, and build their envs themselves.
        context: multiprocessing.context.BaseContext = multiprocessing.get_context("forkserver")
        # The server (it never renders) imports the simulator once, for this run's pools and later ones: each
        # worker forks from it with MuJoCo, OpenCV and SciPy loaded, not importing them anew (2-3 s of a core).
        multiprocessing.set_forkserver_preload(["dualarm_sim.envs.physics", "dualarm_sim.experiments.evaluation"])
    else:
        # Built here, once: the forked workers start with them (and the reach maps).
        _worker_envs(arch, config, terms, settings)
        context = multiprocessing.get_context("fork")
    return concurrent.futures.ProcessPoolExecutor(workers, mp_context=context)


# -- task sets: where and how they are played -----------------------------------------------------


@dataclass(frozen=True)
class EvalSettings:
    """Where a task set is played and what changes the cell: checked once, here.

    `env` "kinematic" (`noise`: its stochastic mode) or "physics" (the MuJoCo cell: `randomize` a preset,
    `perturb` the chance per step of a hand moving the block or the goal, `self_calibrate` hand-eye points per
    arm before each episode, `closed_loop` camera-guided moves, `sensing` "model" or "rendered"); the physics
    episodes run over `workers` processes or a Ray cluster (`ray`, its address)."""

    env: str = "kinematic"
    noise: NoiseProfile | None = None
    randomize: Preset | None = None
    perturb: float = 0.0
    self_calibrate: int = 0
    closed_loop: bool = False
    sensing: str = "model"
    workers: int = 1
    ray: str | None = None

    def __post_init__(self) -> None:
        if self.env not in ("kinematic", "physics"):
            raise DualarmError(f"unknown env {self.env!r}; choose 'kinematic' or 'physics'")
        if self.noise is not None and self.env == "physics":
            raise DualarmError(
                "--randomize / --noise: a noise profile drives the kinematic env's stochastic mode; "
                "the physics env is randomized by the domain-randomization presets"
            )
        if self.perturb and self.env != "physics":
            raise DualarmError("--perturb moves the block or the goal by hand in the physics cell: add --env physics")
        for flag, value in (
            ("--self-calibrate", self.self_calibrate),
            ("--closed-loop", self.closed_loop),
            ("--sensing rendered", self.sensing == "rendered"),
        ):
            if value and self.env != "physics":
                raise DualarmError(f"{flag} changes how the physics cell moves or senses: add --env physics")
        if self.randomize is not None and self.env != "physics":
            raise DualarmError("--randomize PRESET randomizes the physics env; use --env physics")

    @property
    def physics(self) -> bool:
        return self.env == "physics"

    def describe(self) -> str:
        """' in physics, perturbed ..., closed loop, rendered sensing': for a label."""
        world = f" in {self.env}" + (f", perturbed with probability {self.perturb:g} per step" if self.perturb else "")
        return (
            world
            + (", closed loop" if self.closed_loop else "")
            + (", rendered sensing" if self.sensing == "rendered" else "")
        )

    def spread(self) -> EvalSettings:
        """These settings with the physics episodes' spread; a kinematic task set runs in this process."""
        return self if self.physics else dataclasses.replace(self, workers=1, ray=None)


def run_tasks(
    make_policy: PolicyFactory,
    arch: str,
    config: CellConfig,
    seed: int,
    episodes: int,
    settings: EvalSettings = EvalSettings(),
    terms: PolicyTerms = PolicyTerms(),
    label: str = "evaluating",
    progress: Progress = quiet,
    recording: Recording | None = None,
) -> Evaluation:
    """A policy on the fixed task set of (arch, seed, episodes), under `settings`, of the tasks whose start and
    goal cell.toml's camera sees (all of them on the shipped cell: an identified camera may see less of M', and
    deploy, as a person, lays out only those); a `recording` watches every episode (then in this process)."""
    from dualarm_sim.envs.tasks import evaluation_tasks_in_view, task_points_in_view
    from dualarm_sim.task.workspace import workspace_for

    ws = workspace_for(config)
    tasks, final_arms = evaluation_tasks_in_view(ws, arch, seed, episodes, task_points_in_view(config, ws.points))
    make, on_step = (make_policy, None) if recording is None else (recording.watch(make_policy), recording.log_step)
    with progress(episodes, label) as tick:
        return evaluate_parallel(
            make,
            arch,
            tasks,
            final_arms,
            config,
            settings.spread(),
            terms,
            seed=seed,
            on_episode=tick,
            on_step=on_step,
        )
