"""Architecture a's two networks, one per final arm: trained side by side, one process each, where the CPU has
the cores.

The two never share anything (each its env, replay, seed and agent), and each trains on one torch thread
(`threads.training_threads`), so on two cores the pair takes the time of one: `improved_a` 134 s one after the
other, 70 s side by side on an idle 2-core machine. A worker reports through a queue: each CSV row as it is made
(the parent writes log.csv as rows come, so a run stopped early keeps its log), its progress, and at the end its
network or its error; the parent stops both workers when either fails, or when it does itself. The networks are
the same to the bit as when trained one after the other (a test holds them to it): same seeds, one thread each.

On a GPU, or with one core, the arms train one after the other in this process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import queue
from collections.abc import Callable
from typing import Any

import torch

from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.errors import DualarmError
from dualarm_sim.task.noise import NoiseProfile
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
    reports = context.Queue()
    workers = {
        arm: context.Process(
            target=_train_one,
            args=(hp, cell, seed + k, arm, k * hp.total_steps, noise, init.get(arm), history.started, reports),
        )
        for k, arm in enumerate(ARMS)
    }
    try:
        for worker in workers.values():
            worker.start()
        results = _relay(reports, workers, csv_writer, history, progress)
    finally:  # a worker's error, Ctrl-C or the parent's own failure: neither worker trains on for nothing
        for worker in workers.values():
            if worker.is_alive():
                worker.terminate()
            worker.join()
    networks = {}
    for arm in ARMS:
        net, arm_history = results[arm]
        networks[arm] = net
        history.stage += arm_history.stage
        history.returns += arm_history.returns
        history.moves += arm_history.moves
        history.kept += arm_history.kept
    return networks


def side_by_side(device: torch.device) -> bool:
    """Whether `train_arms` trains the two networks in processes of their own: on the CPU, with a core each."""
    return device.type == "cpu" and len(os.sched_getaffinity(0)) >= len(ARMS)


def _relay(
    reports: Any,
    workers: dict[str, Any],
    csv_writer: Callable[[dict], None],
    history: History,
    progress: Progress | None,
) -> dict[str, tuple[torch.nn.Module, History]]:
    """What the workers report, until both have sent their network: rows into the log as they come, progress as
    both arms' steps done; a worker's error is raised here, and one that dies without a word is a DualarmError."""
    results: dict[str, tuple[torch.nn.Module, History]] = {}
    done_by_arm = dict.fromkeys(ARMS, 0)
    while len(results) < len(ARMS):
        try:
            kind, arm, payload = reports.get(timeout=_POLL_S)
        except queue.Empty:
            for arm, worker in workers.items():
                if worker.exitcode is not None and arm not in results:
                    raise DualarmError(
                        f"the training process of the {arm} arm's network stopped (exit code {worker.exitcode}) "
                        "before it was done"
                    ) from None
            continue
        if kind == "row":
            history.log(payload, csv_writer)
        elif kind == "progress":
            done_by_arm[arm], *figures = payload
            if progress is not None:
                progress(sum(done_by_arm.values()), *figures)
        elif kind == "error":
            raise payload
        else:
            results[arm] = pickle.loads(payload)
    return results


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
) -> None:
    """One arm's network, in a worker process: its rows, progress, and the network with its history (or its
    error) go to `reports`."""
    history = History(started=started)  # perf_counter is the system's monotonic clock: the parent's wall_s

    def row(r: dict) -> None:
        reports.put(("row", arm, r))

    def tick(done: int, eps: float, mean_return: float, mean_moves: float) -> None:
        # Each put is pickled and piped to the parent: one each _PROGRESS_EVERY steps, and the last. The steps
        # are this arm's own (`done` counts from its offset in the log), so the parent adds the two.
        if done // _PROGRESS_EVERY != (done - hp.num_envs) // _PROGRESS_EVERY or done >= offset + hp.total_steps:
            reports.put(("progress", arm, (done - offset, eps, mean_return, mean_moves)))

    try:
        agent = train_network(hp, cell, seed, torch.device("cpu"), history, arm, tick, offset, row, noise, init)
    except Exception as exc:  # raised again in the parent
        reports.put(("error", arm, exc))
        return
    history.rows.clear()  # the parent logged each as it came
    # Pickled here, whole: the queue's own pickler would share the tensors' memory through a descriptor that
    # dies with this process, which ends as soon as the put is flushed.
    reports.put(("done", arm, pickle.dumps((agent.q, history))))
