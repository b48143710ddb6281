"""How many threads torch computes on: the one place that sets it.

The rule: a batch-1 decision runs on one torch thread; training keeps torch's
default (one per physical core), since its batched updates are what threads can
share. A decision multiplies one observation through a 256-wide network, far too
small to split; a second thread only waits, and on a busy host the sleeping
helper must be woken and scheduled for every decision: `dualarm eval` on a loaded
2-core host took 20 ms a decision against 185 µs on one thread.

torch's setting is the whole process's, so a process that decides and then trains
trains on one thread; `dualarm train` trains first and evaluates after.
"""

from __future__ import annotations


def use_inference_threads() -> None:
    """Set torch to one thread for batch-1 decisions (the whole process's setting)."""
    import torch  # lazily: most of dualarm_sim runs without torch

    torch.set_num_threads(1)
