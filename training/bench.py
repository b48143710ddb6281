"""The learner's and the policy's performance figures of `dualarm bench`: training speed and decision latency.

Medians, never asserted by tests; `dualarm bench` shows them beside the simulator's (`dualarm_sim.experiments.bench`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from dualarm_sim.envs.core import ConfigSource, resolve_config
from dualarm_sim.envs.handover import HandoverBEnv
from dualarm_sim.experiments.bench import busy_cores

# The configs of the shipped checkpoints (checkpoints/<name>: the config that made it), whose training rates
# `bench` reports; finetune_robust trains in the stochastic mode on the closed-loop noise profile.
SHIPPED_CONFIGS = {
    "arch_a": "improved_a",
    "arch_b": "improved_b",
    "arch_b_randomized": "finetune_robust",
    "paper_a": "paper_a",
    "paper_b": "paper_b",
}


def train_steps_per_s(
    config: ConfigSource = None, name: str = "improved_b", steps: int = 4_000, repeats: int = 3
) -> float:
    """Env steps per second of config `name`'s task stage on the CPU, updates included, median of `repeats`
    short runs; each is timed from its first update to its end, so setting up and the replay's warm-up are
    not in it. Architecture a: one final arm's network (the two train one after the other)."""
    import torch

    from dualarm_sim.task.noise import CLOSED_LOOP_PROFILE, load_noise_profile
    from training.hyperparams import load_hyperparams
    from training.train import History, train_network

    hp = load_hyperparams(name)
    # The task stage alone, past learning_starts: steady-state training.
    hp = dataclasses.replace(
        hp.with_steps(steps + hp.learning_starts, refine_steps=0), pretrain_head_steps=0, pretrain_full_steps=0
    )
    noise = load_noise_profile(CLOSED_LOOP_PROFILE) if name == "finetune_robust" else None
    cell = resolve_config(config)  # a CellConfig too, as the other benchmarks take
    rates = []
    for _ in range(repeats):
        marks: list[tuple[int, float]] = []

        def progress(done: int, *_: float, marks: list[tuple[int, float]] = marks) -> None:
            if done > hp.learning_starts + hp.num_envs:  # updates have begun
                marks.append((done, time.perf_counter()))

        train_network(
            hp, cell, 0, torch.device("cpu"), History(), "left" if hp.arch == "a" else None, progress, noise=noise
        )
        (s0, t0), (s1, t1) = marks[0], marks[-1]
        rates.append((s1 - s0) / (t1 - t0))
    return float(np.median(rates))


def train_rates(config: ConfigSource = None, steps: int = 4_000, repeats: int = 3) -> dict[str, float]:
    """`train_steps_per_s` of each shipped checkpoint's config, by config name."""
    return {name: train_steps_per_s(config, name, steps, repeats) for name in SHIPPED_CONFIGS.values()}


def policy_decision_us(config: ConfigSource = None) -> tuple[float, float, float]:
    """Median greedy decision at batch 1 on the CPU of an `improved_b` network (the shipped arch_b's shape), its
    observation's encoding and action mask included, µs: on an idle machine, the same with a 1 ms pause before
    each, and with every core busy (a busy loop per core), as on a host shared with other work."""
    from training.hyperparams import load_hyperparams
    from training.networks import build_network
    from training.policy import decision_latency_us, greedy_actor

    hp = load_hyperparams("improved_b")
    env = HandoverBEnv(config=config, encoding=hp.encoding)
    net = build_network(hp, env.observation_space.shape[0], int(env.action_space.n)).eval()
    act = greedy_actor(net, hp.masking)
    idle = decision_latency_us(act, env)
    paused = decision_latency_us(act, env, pause_s=1e-3)
    with busy_cores():
        loaded = decision_latency_us(act, env)
    return idle, paused, loaded


def decision_inputs_us(config: ConfigSource = None) -> float:
    """The part of `policy_decision_us` before the network, µs: one task's observation encoded anew
    (`improved_b`'s encoding) and its action mask, median on an idle machine. The rest is the network's."""
    from training.hyperparams import load_hyperparams
    from training.policy import decision_latency_us

    env = HandoverBEnv(config=config, encoding=load_hyperparams("improved_b").encoding)

    def first_feasible(_: np.ndarray, info: dict) -> int:  # an answer that costs nothing, to step on
        return int(np.argmax(info["action_mask"]))

    return decision_latency_us(first_feasible, env)


def run_all(config: ConfigSource = None, quick: bool = False) -> dict:
    """Training speed of every shipped config and the policy's decision latency."""
    train = train_rates(config, steps=4_000 // (10 if quick else 1), repeats=1 if quick else 3)
    decision, decision_paused, decision_loaded = policy_decision_us(config)
    return {
        "train_steps_per_s": train["improved_b"],  # the shipped arch_b's config
        "train_steps_per_s_by_config": train,
        "decision_latency_us": decision,
        "decision_latency_after_pause_us": decision_paused,
        "decision_latency_loaded_us": decision_loaded,
        "decision_latency_load_ratio": decision_loaded / decision,
        "decision_inputs_us": decision_inputs_us(config),  # of decision_latency_us: the encoding and the mask
    }
