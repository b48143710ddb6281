"""Physics evaluations as Ray tasks, for a user with a cluster (`--ray auto|local|ADDRESS`).

Ray is the optional `[cluster]` extra (`pip install '.[cluster]'`). The work is
cut into the same chunks of episodes as the local process pool, and episode i
is seeded from (seed, i) wherever it runs, so a Ray run gives exactly the local
run's results. Every node needs this package installed, as the driver has it.

`local` starts a Ray instance on this machine for the run; `auto` joins the
cluster this machine belongs to (`ray start`); anything else is a cluster
address (`host:6379` or `ray://host:10001`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator
from types import ModuleType

from dualarm_sim.errors import DualarmError


def _ray() -> ModuleType:
    try:
        import ray
    except ImportError:
        raise DualarmError("--ray needs Ray, the optional cluster extra: pip install '.[cluster]'") from None
    return ray


def connect(address: str) -> int:
    """Join (or, for 'local', start) a Ray cluster; returns how many CPUs it has."""
    ray = _ray()
    if not ray.is_initialized():
        try:
            ray.init(
                address=None if address == "local" else address,
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.ERROR,
                configure_logging=True,
            )
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise DualarmError(f"--ray {address}: cannot reach a Ray cluster ({type(exc).__name__}: {exc})") from None
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def ray_map(fn: Callable, jobs: Iterable) -> Iterator:
    """fn(job) for every job as a Ray task (one CPU each), yielded in the jobs' order."""
    ray = _ray()
    remote = ray.remote(num_cpus=1, max_retries=0)(fn)
    refs = [remote.remote(job) for job in jobs]
    for ref in refs:
        try:
            yield ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            raise exc.as_instanceof_cause() from None  # the worker's own error (a PhysicsError, ...)
