"""How many threads torch computes on: the one place that sets it.

The rule: one thread, for decisions and training alike. A decision multiplies one
observation through a 256-wide network, far too small to split; a second thread
only waits, and on a busy host the sleeping helper must be woken and scheduled for
every decision: `dualarm eval` on a loaded 2-core host took 20 ms a decision
against 185 µs on one thread. Training's updates (a batch of 256 through the same
networks) are small too: on a loaded 2-core host one thread trained at 977 env
steps/s, torch's default two at 119.

torch's setting is the whole process's: training sets it for its own run and puts
it back after (`training_threads`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

TRAINING_THREADS = 1


def use_inference_threads() -> None:
    """Set torch to one thread for batch-1 decisions (the whole process's setting)."""
    import torch  # lazily: most of dualarm_sim runs without torch

    torch.set_num_threads(1)


@contextmanager
def training_threads() -> Iterator[None]:
    """torch on TRAINING_THREADS while a network trains, the process's setting restored after."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(TRAINING_THREADS)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
