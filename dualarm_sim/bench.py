"""Performance figures of `dualarm bench`: medians and percentiles, never asserted by tests."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from dualarm_sim.envs.batched import BatchedHandoverEnv
from dualarm_sim.envs.core import ConfigSource, HandoverCore, resolve_config
from dualarm_sim.envs.handover import HandoverBEnv
from dualarm_sim.envs.tasks import evaluation_tasks
from dualarm_sim.planner import planner_for


def env_step_us(config: ConfigSource = None, steps: int = 20_000, seed: int = 0) -> float:
    """Median wall time of one unwrapped single-env step (architecture b, random actions), µs."""
    env = HandoverBEnv(config=config)
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, env.action_space.n, steps)
    env.reset(seed=seed)
    times = np.empty(steps)
    for i, action in enumerate(actions):
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(int(action))
        times[i] = time.perf_counter() - t0
        if terminated or truncated:
            env.reset()
    return float(np.median(times) * 1e6)


def batched_steps_per_s(config: ConfigSource = None, num_envs: int = 4096, batches: int = 100, seed: int = 0,
                        repeats: int = 5) -> float:
    """Env-steps per second of the batched architecture-b env (random actions), median of repeats."""
    env = BatchedHandoverEnv("b", num_envs, config=config)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, env.single_action_space.n, (batches, num_envs))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        rates.append(batches * num_envs / (time.perf_counter() - t0))
    return float(np.median(rates))


def planner_latency_ms(config: ConfigSource = None, queries: int = 1000, seed: int = 0) -> tuple[float, float]:
    """p50 and p99 of one planner query from a random task's start (architecture b), ms."""
    core = HandoverCore.build(config, "b")
    planner = planner_for(core.ws, core.rules)
    tasks, _ = evaluation_tasks(core.ws, "b", seed, queries)
    times = np.empty(queries)
    for i in range(queries):
        t0 = time.perf_counter()
        planner.solve_b(int(tasks.start[i]), float(tasks.theta[i]), int(tasks.goal[i]), float(tasks.goal_theta[i]))
        times[i] = time.perf_counter() - t0
    return float(np.percentile(times, 50) * 1e3), float(np.percentile(times, 99) * 1e3)


# The configs of the shipped checkpoints (checkpoints/<name>: the config that made it), whose training rates
# `bench` reports; finetune_robust trains in the stochastic mode on the closed-loop noise profile.
SHIPPED_CONFIGS = {"arch_a": "improved_a", "arch_b": "improved_b", "arch_b_randomized": "finetune_robust",
                   "paper_a": "paper_a", "paper_b": "paper_b"}


def train_steps_per_s(config: ConfigSource = None, name: str = "improved_b", steps: int = 4_000,
                      repeats: int = 3) -> float:
    """Env steps per second of config `name`'s task stage on the CPU, updates included, median of `repeats`
    short runs; each is timed from its first update to its end, so setting up and the replay's warm-up are
    not in it. Architecture a: one final arm's network (the two train one after the other)."""
    import torch

    from dualarm_sim.noise import CLOSED_LOOP_PROFILE, load_noise_profile
    from training.hyperparams import load_hyperparams
    from training.train import History, train_network

    hp = load_hyperparams(name)
    # The task stage alone, past learning_starts: steady-state training.
    hp = dataclasses.replace(hp.with_steps(steps + hp.learning_starts, refine_steps=0),
                             pretrain_head_steps=0, pretrain_full_steps=0)
    noise = load_noise_profile(CLOSED_LOOP_PROFILE) if name == "finetune_robust" else None
    cell = resolve_config(config)  # a CellConfig too, as the other benchmarks take
    rates = []
    for _ in range(repeats):
        marks: list[tuple[int, float]] = []

        def progress(done: int, *_: float, marks: list[tuple[int, float]] = marks) -> None:
            if done > hp.learning_starts + hp.num_envs:  # updates have begun
                marks.append((done, time.perf_counter()))

        train_network(hp, cell, 0, torch.device("cpu"), History(), "left" if hp.arch == "a" else None,
                      progress, noise=noise)
        (s0, t0), (s1, t1) = marks[0], marks[-1]
        rates.append((s1 - s0) / (t1 - t0))
    return float(np.median(rates))


def train_rates(config: ConfigSource = None, steps: int = 4_000, repeats: int = 3) -> dict[str, float]:
    """`train_steps_per_s` of each shipped checkpoint's config, by config name."""
    return {name: train_steps_per_s(config, name, steps, repeats) for name in SHIPPED_CONFIGS.values()}


_SPIN = "import sys\nsys.stdout.write('.')\nsys.stdout.flush()\nwhile True:\n    pass\n"


@contextmanager
def busy_cores(count: int | None = None) -> Iterator[None]:
    """`count` busy-loop processes (default: one per core) for the block's duration; always stopped."""
    procs = []
    try:
        for _ in range(count or os.cpu_count() or 1):
            procs.append(subprocess.Popen([sys.executable, "-c", _SPIN], stdout=subprocess.PIPE))
        for proc in procs:
            proc.stdout.read(1)  # type: ignore[union-attr]  # stdout=PIPE; spinning, past its start-up
        yield
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait()
            proc.stdout.close()  # type: ignore[union-attr]  # stdout=PIPE


def policy_decision_us(config: ConfigSource = None) -> tuple[float, float]:
    """Median greedy decision at batch 1 on the CPU of an `improved_b` network (the shipped arch_b's shape), its
    observation's encoding and action mask included, µs: on an idle machine, and with every core busy (a busy
    loop per core), as on a host shared with other work."""
    from training.hyperparams import load_hyperparams
    from training.networks import build_network
    from training.policy import decision_latency_us, greedy_actor

    hp = load_hyperparams("improved_b")
    env = HandoverBEnv(config=config, encoding=hp.encoding)
    net = build_network(hp, env.observation_space.shape[0], int(env.action_space.n)).eval()
    act = greedy_actor(net, hp.masking)
    idle = decision_latency_us(act, env)
    with busy_cores():
        loaded = decision_latency_us(act, env)
    return idle, loaded


def decision_inputs_us(config: ConfigSource = None) -> float:
    """The part of `policy_decision_us` before the network, µs: one task's observation encoded anew
    (`improved_b`'s encoding) and its action mask, median on an idle machine. The rest is the network's."""
    from training.hyperparams import load_hyperparams
    from training.policy import decision_latency_us

    env = HandoverBEnv(config=config, encoding=load_hyperparams("improved_b").encoding)

    def first_feasible(_: np.ndarray, info: dict) -> int:  # an answer that costs nothing, to step on
        return int(np.argmax(info["action_mask"]))

    return decision_latency_us(first_feasible, env)


def physics_speed(config: ConfigSource = None, moves: int = 5, seed: int = 0) -> tuple[float, float]:
    """(median simulated seconds per wall second, median physics steps per second) of full pick-and-places.

    MuJoCo steps on one thread, so this is one core's figure."""
    from dualarm_sim.physics.check import random_moves
    from dualarm_sim.physics.simulation import PhysicsCell

    cell = PhysicsCell(resolve_config(config))
    rtf, rate = [], []
    for arm, pick, place, yaw in random_moves(cell.config, moves, seed):
        cell.reset(pick, yaw)
        t0 = time.perf_counter()
        result = cell.pick_and_place(arm, pick, place)
        wall = time.perf_counter() - t0
        rtf.append(result.sim_time / wall)
        rate.append(result.sim_time / cell.model.opt.timestep / wall)
    return float(np.median(rtf)), float(np.median(rate))


def run_all(config: ConfigSource = None, quick: bool = False) -> dict:
    scale = 10 if quick else 1
    p50, p99 = planner_latency_ms(config, queries=1000 // scale)
    rtf, physics_rate = physics_speed(config, moves=2 if quick else 10)
    train = train_rates(config, steps=4_000 // scale, repeats=1 if quick else 3)
    decision, decision_loaded = policy_decision_us(config)
    decision_inputs = decision_inputs_us(config)
    return {
        "env_step_us": env_step_us(config, steps=20_000 // scale),
        "batched_steps_per_s": batched_steps_per_s(config, batches=100 // scale, repeats=5 if not quick else 1),
        "planner_p50_ms": p50,
        "planner_p99_ms": p99,
        "train_steps_per_s": train["improved_b"],  # the shipped arch_b's config
        "train_steps_per_s_by_config": train,
        "decision_latency_us": decision,
        "decision_latency_loaded_us": decision_loaded,
        "decision_latency_load_ratio": decision_loaded / decision,
        "decision_inputs_us": decision_inputs,  # of decision_latency_us: the encoding and the mask
        "physics_realtime_factor": rtf,
        "physics_steps_per_s": physics_rate,
    }
