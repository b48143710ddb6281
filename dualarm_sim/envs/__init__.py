"""Gymnasium envs of the hand-over task (registered under `dualarm/` by `import dualarm_sim`)."""

from dualarm_sim.envs.batched import BatchedHandoverEnv
from dualarm_sim.envs.handover import HandoverAEnv, HandoverBEnv
from dualarm_sim.envs.tasks import Tasks, sample_tasks

__all__ = ["BatchedHandoverEnv", "HandoverAEnv", "HandoverBEnv", "Tasks", "sample_tasks"]
