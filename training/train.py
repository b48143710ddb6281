"""Training one of a config's networks: the stages, the batched env, the replay and log.csv's rows (with their
greedy checks).

Architecture a's two networks side by side are `training.arms`'; log.csv, the checkpoint, its evaluation and
the curves are `training.run`'s (`dualarm train` calls it). This module returns a trained network and the
metadata that goes beside a checkpoint.

Architecture b with pretraining runs the paper's three stages (IV-B2):
  1. the final head alone on the one-step env (goal = start), choosing only
     between the two final moves;
  2. the complete network on the one-step env;
  3. the complete network on the task.
Beyond the paper, a refining stage may follow (`refine_steps`). Architecture a
trains one network per final arm, each through the same stages.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from dualarm_sim.config import CellConfig
from dualarm_sim.envs.batched import BatchedHandoverEnv
from dualarm_sim.envs.tasks import sample_tasks
from dualarm_sim.errors import DualarmError
from dualarm_sim.task import dynamics
from dualarm_sim.task.noise import NoiseProfile
from dualarm_sim.threads import training_threads
from training.dqn import Agent, epsilon
from training.episodes import EpisodeCollector
from training.hyperparams import HyperParams
from training.replay import ReplayBuffer

LOG_EVERY = 10_000  # env steps between CSV rows
CHECK_TASKS = 500  # greedy success on these fixed tasks at each CSV row: the learning curve against wall time
CHECK_SEED = 424_242  # the checks' task set; no training run or evaluation set draws from it
# A stochastic-mode run's checks (`_Checks`, on its noise and noise-free): more tasks, as keep_best chooses
# between rows by them. On 500 tasks a success rate's standard error is 0.45 points near 99 % and 2 points
# near 75 %, as large as the differences between rows; on 2000, half that (about 0.5 s a row on one core).
STOCHASTIC_CHECK_TASKS = 2000


@dataclass(frozen=True)
class Stage:
    name: str
    steps: int
    one_step_env: bool
    head_only: bool
    hp: HyperParams  # the stage's own (the refining stage: its step size, exploration, replay warm-up)


def stages(hp: HyperParams) -> list[Stage]:
    refine = dataclasses.replace(
        hp,
        learning_rate=hp.refine_learning_rate,
        eps_start=hp.refine_eps_start,
        learning_starts=hp.refine_learning_starts,
    )
    plan = [
        Stage("pretrain_head", hp.pretrain_head_steps, True, True, hp),
        Stage("pretrain_full", hp.pretrain_full_steps, True, False, hp),
        Stage("train", hp.steps, False, False, hp),
        Stage("refine", hp.refine_steps, False, False, refine),
    ]
    return [s for s in plan if s.steps > 0]


@dataclass
class History:
    """Per-episode figures (for the curves) and the CSV rows."""

    stage: list[str] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    moves: list[int] = field(default_factory=list)
    rows: list[dict] = field(default_factory=list)
    kept: list[dict] = field(default_factory=list)  # with keep_best: each network's row it ended on
    started: float = field(default_factory=time.perf_counter)  # the rows' wall_s counts from here

    def wall_s(self) -> float:
        return time.perf_counter() - self.started

    def log(self, row: dict, csv_writer: Callable[[dict], None] | None) -> None:
        """A CSV row kept, and written where a writer is given."""
        self.rows.append(row)
        if csv_writer is not None:
            csv_writer(row)


Progress = Callable[[int, float, float, float], None]  # steps done, epsilon, mean return, mean moves


def train_network(
    hp: HyperParams,
    cell: CellConfig,
    seed: int,
    device: torch.device,
    history: History,
    final_robot: str | None = None,
    progress: Progress | None = None,
    offset: int = 0,
    csv_writer: Callable[[dict], None] | None = None,
    noise: NoiseProfile | None = None,
    init: torch.nn.Module | None = None,
) -> Agent:
    """Train one Q-network through every stage of `hp`; with `noise`, in the kinematic env's stochastic mode.

    `init`: a trained network of the same shape to start from (fine-tuning)."""
    with training_threads():
        return _train_network(hp, cell, seed, device, history, final_robot, progress, offset, csv_writer, noise, init)


def _train_network(
    hp: HyperParams,
    cell: CellConfig,
    seed: int,
    device: torch.device,
    history: History,
    final_robot: str | None,
    progress: Progress | None,
    offset: int,
    csv_writer: Callable[[dict], None] | None,
    noise: NoiseProfile | None,
    init: torch.nn.Module | None,
) -> Agent:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    agent = None
    done_steps = offset
    best = _Best(hp.keep_best_clean_floor)
    for stage_index, stage in enumerate(stages(hp)):
        env = _batched_env(hp, cell, final_robot, hp.num_envs, noise, stage.one_step_env, hp.calm_share)
        agent = agent if agent is not None else _new_agent(hp, env, device, init)
        allowed = _trainable(agent, stage.head_only, env.single_action_space.n)
        agent.set_learning_rate(stage.hp.learning_rate)
        replay, collector = _stage_replay(hp, env, seed, stage_index)
        checks = _Checks(hp, cell, final_robot, noise)
        obs, infos = env.reset(seed=seed + 1000 * stage_index)
        collector.begin(np.ones(hp.num_envs, bool), *env.goal_arrays())
        running_return = np.zeros(hp.num_envs)
        pending_updates, stage_steps, last_loss = 0.0, 0, float("nan")
        recent = _Recent()
        stats = recent.means()
        while stage_steps < stage.steps:
            eps = epsilon(stage.hp, stage_steps, stage.steps)
            next_obs, rewards, terminated, truncated, infos = _act_and_record(
                env, agent, collector, obs, infos, eps, rng, allowed
            )
            running_return += rewards
            done = terminated | truncated
            if done.any():
                collector.begin(done, *env.goal_arrays())
                _episodes_ended(done, running_return, infos, stage.name, history, recent)
                stats = recent.means()  # they change only when episodes end
            obs = next_obs
            stage_steps += hp.num_envs
            done_steps += hp.num_envs
            if len(replay) >= max(stage.hp.learning_starts, hp.batch_size):
                if stage.hp.final_learning_rate > 0:
                    agent.set_learning_rate(_annealed(stage.hp, stage_steps / stage.steps))
                pending_updates += hp.num_envs / hp.env_steps_per_update
                while pending_updates >= 1:
                    last_loss = agent.update(replay.sample(hp.batch_size, device))
                    pending_updates -= 1
            if done_steps // LOG_EVERY != (done_steps - hp.num_envs) // LOG_EVERY:
                row = _log_row(done_steps, stage.name, final_robot, eps, stats, last_loss, agent, checks, history)
                history.log(row, csv_writer)
                if hp.keep_best:
                    best.offer(row, agent)
            if progress is not None:
                progress(done_steps, eps, stats["mean_return"], stats["mean_moves"])
    assert agent is not None  # made in the first stage
    if hp.keep_best and best.row is not None:
        agent.q.load_state_dict(best.weights)
        history.kept.append(best.row)
    return agent


def _annealed(hp: HyperParams, done: float) -> float:
    """The step size `done` (0-1) of the way through a stage that anneals it to `final_learning_rate`."""
    return hp.learning_rate + (hp.final_learning_rate - hp.learning_rate) * min(done, 1.0)


def _stage_replay(
    hp: HyperParams, env: BatchedHandoverEnv, seed: int, stage_index: int
) -> tuple[ReplayBuffer, EpisodeCollector]:
    """A stage's fresh replay, and the collector that turns its env's steps into transitions there."""
    n_obs, n_actions = env.single_observation_space.shape[0], env.single_action_space.n
    replay = ReplayBuffer(hp.buffer_size, n_obs, n_actions, hp.masking, seed + 7919 * (stage_index + 1))
    collector = EpisodeCollector(
        env.core,
        hp.num_envs,
        replay,
        hp.gamma,
        hp.n_step,
        hp.her,
        hp.masking,
        seed + 104729 * (stage_index + 1),
        hp.expected_final_reward,
        hp.refused_reward if hp.refused_reward != HyperParams.refused_reward else None,
    )
    return replay, collector


def _act_and_record(
    env: BatchedHandoverEnv,
    agent: Agent,
    collector: EpisodeCollector,
    obs: np.ndarray,
    infos: dict,
    eps: float,
    rng: np.random.Generator,
    allowed: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
    """One epsilon-greedy step of every env, its transitions recorded; the step's results, rewards shaped."""
    actions = agent.act(obs, infos["action_mask"], eps, rng, allowed)
    states, seen = env.state_arrays(), env.seen_draw
    next_obs, rewards, terminated, truncated, infos = env.step(actions)
    rewards = collector.shaped(rewards, infos["moved"], terminated)
    collector.record(
        obs,
        actions,
        rewards,
        infos["final_obs"],
        infos["final_action_mask"],
        terminated,
        truncated,
        infos["moved"],
        states,
        (seen, env.last_draw),
    )
    return next_obs, rewards, terminated, truncated, infos


def _log_row(
    step: int,
    stage: str,
    final_robot: str | None,
    eps: float,
    stats: dict,
    loss: float,
    agent: Agent,
    checks: _Checks,
    history: History,
) -> dict:
    """log.csv's row at `step`: the recent episodes, the learner, and the greedy policy on the check tasks."""
    check_success, check_moves, clean_success = checks.run(agent)
    return {
        "step": step,
        "stage": stage,
        "policy": final_robot or "policy",
        "epsilon": round(eps, 5),
        **stats,
        "loss": loss,
        "updates": agent.updates,
        "greedy_success": check_success,
        "greedy_moves": check_moves,
        "greedy_success_clean": clean_success,
        "wall_s": round(history.wall_s(), 2),
    }


def _new_agent(hp: HyperParams, env: BatchedHandoverEnv, device: torch.device, init: torch.nn.Module | None) -> Agent:
    """The run's agent, made at its first stage (from `init`'s weights when fine-tuning)."""
    box = (env.single_observation_space.low, env.single_observation_space.high)
    agent = Agent(hp, env.single_observation_space.shape[0], env.single_action_space.n, device, box)
    if init is not None:
        agent.start_from(init)
    return agent


def _batched_env(
    hp: HyperParams,
    cell: CellConfig,
    final_robot: str | None,
    num_envs: int,
    noise: NoiseProfile | None,
    one_step: bool = False,
    calm_share: float = 0.0,
) -> BatchedHandoverEnv:
    """A batched env of `hp`'s task: a stage's (`one_step`: pretraining's, goal = start) or the checks'."""
    return BatchedHandoverEnv(
        hp.arch,
        num_envs,
        config=cell,
        **hp.terms.env_options(),
        final_robot=final_robot,
        max_steps=hp.max_steps,
        orientation_cost=hp.orientation_cost,
        goal_at_start=one_step,
        noise=noise,
        calm_share=calm_share,
    )


def _trainable(agent: Agent, head_only: bool, n_actions: int) -> np.ndarray | None:
    """What a stage trains (the final head alone in the first pretraining stage, else all of it), and the
    actions it may take (None: all)."""
    if not head_only:
        agent.restrict_training(agent.q.parameters())
        return None
    agent.restrict_training(agent.q.finals.parameters())  # type: ignore[union-attr]  # a head network
    allowed = np.zeros(n_actions, bool)
    allowed[-2:] = True
    return allowed


def _episodes_ended(
    done: np.ndarray, running_return: np.ndarray, infos: dict, stage: str, history: History, recent: _Recent
) -> None:
    """The ended episodes into the history and the recent means; their returns start again at 0."""
    for i in np.flatnonzero(done):
        history.stage.append(stage)
        history.returns.append(float(running_return[i]))
        history.moves.append(int(infos["moves"][i]))
        recent.add(running_return[i], infos["moves"][i], infos["outcome"][i] == dynamics.CR)
    running_return[done] = 0.0


class _Checks:
    """Greedy success on a fixed task set (CHECK_TASKS of them, the task env's, whatever the stage), all
    tasks at once in one batched env: each task's first episode counts. In the stochastic mode the set is
    STOCHASTIC_CHECK_TASKS long, and is also run on the noise-free cell, where a robust policy must stay as
    good as a plain one."""

    def __init__(self, hp: HyperParams, cell: CellConfig, final_robot: str | None, noise: NoiseProfile | None):
        n = CHECK_TASKS if noise is None else STOCHASTIC_CHECK_TASKS
        self.env = _batched_env(hp, cell, final_robot, n, noise)
        self.clean_env = None if noise is None else _batched_env(hp, cell, final_robot, n, None)
        final_arm = self.env.core.final_arm
        self.tasks = sample_tasks(self.env.core.ws, hp.arch, np.random.default_rng(CHECK_SEED), n, final_arm)

    def run(self, agent: Agent) -> tuple[float, float, float | None]:
        """(success rate, mean moves) of the greedy policy, and its success on the noise-free cell (None
        when the checks are noise-free already)."""
        success, moves = self._run(self.env, agent)
        clean = None if self.clean_env is None else self._run(self.clean_env, agent)[0]
        return success, moves, clean

    @torch.no_grad()
    def _run(self, env: BatchedHandoverEnv, agent: Agent) -> tuple[float, float]:
        obs, infos = env.reset(seed=CHECK_SEED, options={"tasks": self.tasks})
        n = len(self.tasks)
        success = np.zeros(n, bool)
        moves = np.zeros(n)
        running = np.ones(n, bool)
        actions = np.zeros(n, np.int64)  # a task's later episodes are not scored: they keep action 0
        while running.any():
            actions[running] = agent.greedy(obs[running], infos["action_mask"][running])
            obs, _, terminated, truncated, infos = env.step(actions)
            ended = running & (terminated | truncated)
            success[ended] = infos["outcome"][ended] == dynamics.CR
            moves[ended] = infos["moves"][ended]
            running &= ~ended
        return round(float(success.mean()), 4), round(float(moves.mean()), 3)


@dataclass
class _Best:
    """The snapshot a network ends on with `keep_best`: of the check rows whose noise-free success reaches
    `floor`, the one that succeeds most often on the checks (its own noise); with none there, the most
    often noise-free. Ties keep the later, trained longer. The checks' tasks and draws are the same at
    every row, so rows differ only by the network."""

    floor: float
    rank: tuple = ()
    weights: dict = field(default_factory=dict)
    row: dict | None = None

    def offer(self, row: dict, agent: Agent) -> None:
        clean = row["greedy_success"] if row["greedy_success_clean"] is None else row["greedy_success_clean"]
        rank = (clean >= self.floor, row["greedy_success"] if clean >= self.floor else clean)
        if self.row is None or rank >= self.rank:
            self.rank, self.row = rank, row
            self.weights = {k: v.detach().clone() for k, v in agent.q.state_dict().items()}


class _Recent:
    """Running means over the last 500 episodes (the paper's curve window)."""

    def __init__(self, window: int = 500):
        self.items: deque[tuple[float, float, float]] = deque(maxlen=window)

    def add(self, ret: float, moves: int, success: bool) -> None:
        self.items.append((float(ret), float(moves), float(success)))

    def means(self) -> dict:
        last = np.array(self.items) if self.items else np.full((1, 3), np.nan)
        return {
            "mean_return": float(last[:, 0].mean()),
            "mean_moves": float(last[:, 1].mean()),
            "success_rate": float(last[:, 2].mean()),
        }


def commit_id() -> str:
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parent,
            timeout=5,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise DualarmError("--device cuda: no CUDA device is available here (use auto or cpu)")
    return torch.device(name)


def metadata(
    hp: HyperParams,
    cell: CellConfig,
    seed: int,
    networks: dict,
    wall: float,
    n_obs: int,
    n_actions: int,
    evaluation: dict,
    noise: NoiseProfile | None = None,
    kept: list[dict] | None = None,
) -> dict:
    return {
        "arch": hp.arch,
        "hyperparams": dataclasses.asdict(hp),
        "cell_hash": cell.hash,
        # The stochastic mode's profile it trained on (None: the deterministic kinematic env).
        "noise": None if noise is None else {"name": noise.name, "hash": noise.hash, **dataclasses.asdict(noise)},
        "seed": seed,
        "steps": hp.total_steps * len(networks),
        "wall_time_s": round(wall, 1),
        "commit": commit_id(),
        "networks": list(networks),
        "n_obs": n_obs,
        "n_actions": n_actions,
        "evaluation": evaluation,
        # With keep_best: the check row (step, successes) each network ended on.
        **({"kept": kept} if kept else {}),
        "torch": torch.__version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def total_env_steps(hp: HyperParams) -> int:
    per_network = sum(math.ceil(s.steps / hp.num_envs) * hp.num_envs for s in stages(hp))
    return per_network * (2 if hp.arch == "a" else 1)
