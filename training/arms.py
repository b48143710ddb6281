"""Architecture a's two networks, one per final arm: trained side by side, one process each, where the CPU has
the cores.

The two never share anything (each its env, replay, seed and agent), and each trains on one torch thread
(`threads.training_threads`), so on two cores the pair takes the time of one: `improved_a` 134 s one after the
other, 70 s side by side on an idle 2-core machine. A worker reports through a queue: each CSV row as it is made
(the parent writes log.csv as rows come, so a run stopped early keeps its log) and its progress. The networks are
the same to the bit as when trained one after the other (a test holds them to it): same seeds, one thread each.

On a GPU, or with one core, the arms train one after the other in this process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from collections.abc import Callable
from concurrent import futures
from typing import Any

import torch

from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.noise import NoiseProfile
from training.hyperparams import HyperParams
from training.train import History, Progress, train_network

_POLL_S = 0.1  # how often the parent looks at the queue while both workers train
_PROGRESS_EVERY = 1_000  # env steps between a worker's progress reports


def train_arms(
    hp: HyperParams,
    cell: CellConfig,
    seed: int,
    device: torch.device,
    history: History,
    progress: Progress | None,
    csv_writer: Callable[[dict], None],
    noise: NoiseProfile | None,
    init: dict[str, torch.nn.Module],
) -> dict[str, torch.nn.Module]:
    """Train one network per final arm (seed + k for the k-th of ARMS); the rows and episodes go into `history`
    in ARMS' order, and `progress` counts both arms' steps."""
    if not side_by_side(device):
        return {
            arm: train_network(
                hp, cell, seed + k, device, history, arm, progress, k * hp.total_steps, csv_writer, noise, init.get(arm)
            ).q
            for k, arm in enumerate(ARMS)
        }
    # spawn, not fork: a forked child of a process whose torch has started its OpenMP threads hangs at its
    # first update (seen under pytest). A spawned worker imports the caller's __main__ again, so a script
    # that trains architecture a keeps its work under `if __name__ == "__main__":`, as for any spawned pool.
    context = mp.get_context("spawn")
    with context.Manager() as manager, futures.ProcessPoolExecutor(len(ARMS), mp_context=context) as pool:
        reports = manager.Queue()
        running = [
            pool.submit(
                _train_one, hp, cell, seed + k, arm, k * hp.total_steps, noise, init.get(arm), history.started, reports
            )
            for k, arm in enumerate(ARMS)
        ]
        done_by_arm = dict.fromkeys(ARMS, 0)
        while True:
            finished, _ = futures.wait(running, timeout=_POLL_S, return_when=futures.FIRST_EXCEPTION)
            _relay(reports, csv_writer, history, progress, done_by_arm, hp.total_steps)
            if len(finished) == len(running) or any(f.exception() is not None for f in finished):
                break
        results = [f.result() for f in running]  # the first worker's error, raised here
    networks = {}
    for arm, (net, arm_history) in zip(ARMS, results, strict=True):
        networks[arm] = net
        history.stage += arm_history.stage
        history.returns += arm_history.returns
        history.moves += arm_history.moves
    return networks


def side_by_side(device: torch.device) -> bool:
    """Whether `train_arms` trains the two networks in processes of their own: on the CPU, with a core each."""
    return device.type == "cpu" and len(os.sched_getaffinity(0)) >= len(ARMS)


def _relay(
    reports: Any,
    csv_writer: Callable[[dict], None],
    history: History,
    progress: Progress | None,
    done_by_arm: dict[str, int],
    arm_steps: int,
) -> None:
    """Everything the workers have reported so far: rows into the log, progress as both arms' steps done."""
    while True:
        try:
            kind, arm, payload = reports.get_nowait()
        except queue.Empty:
            return
        if kind == "row":
            history.log(payload, csv_writer)
        elif progress is not None:
            done, *figures = payload
            done_by_arm[arm] = done - ARMS.index(arm) * arm_steps  # each worker counts from its arm's offset
            progress(sum(done_by_arm.values()), *figures)


def _train_one(
    hp: HyperParams,
    cell: CellConfig,
    seed: int,
    arm: str,
    offset: int,
    noise: NoiseProfile | None,
    init: torch.nn.Module | None,
    started: float,
    reports: Any,
) -> tuple[torch.nn.Module, History]:
    """One arm's network, in a worker process; its rows and progress go to `reports`."""
    history = History(started=started)  # perf_counter is the system's monotonic clock: the parent's wall_s

    def row(r: dict) -> None:
        reports.put(("row", arm, r))

    def tick(done: int, eps: float, mean_return: float, mean_moves: float) -> None:
        # A put is a round trip to the manager: one each _PROGRESS_EVERY steps, and the last.
        if done // _PROGRESS_EVERY != (done - hp.num_envs) // _PROGRESS_EVERY or done >= offset + hp.total_steps:
            reports.put(("progress", arm, (done, eps, mean_return, mean_moves)))

    agent = train_network(hp, cell, seed, torch.device("cpu"), history, arm, tick, offset, row, noise, init)
    history.rows.clear()  # the parent logged each as it came
    return agent.q, history
