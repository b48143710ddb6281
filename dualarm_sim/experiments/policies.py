"""The policies a task set can be played by, named as a user names them: a checkpoint, 'planner' or 'random'.

A trained checkpoint is loaded by the caller's `load_checkpoint` (the command line passes
`training.policy.DQNPolicy`), so that this package never imports torch or the training package.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from dualarm_sim.config import CHECKPOINTS_DIR
from dualarm_sim.envs.core import PolicyTerms
from dualarm_sim.errors import DualarmError

if TYPE_CHECKING:
    from dualarm_sim.config import CellConfig
    from dualarm_sim.envs.handover import HandoverEnv

BUILT_IN = ("planner", "random")
Policy = Callable[[np.ndarray, dict], int]  # (observation, info) -> action
PolicyFactory = Callable[["HandoverEnv"], Policy]  # one policy per env, picklable for worker processes


class TrainedPolicy(Protocol):
    """What a loaded checkpoint offers (training.policy.DQNPolicy)."""

    arch: str
    terms: PolicyTerms

    def for_env(self, env: HandoverEnv) -> Policy: ...


@dataclass(frozen=True)
class Choice:
    """A policy ready to play: its factory (one policy per env, picklable for worker processes), the terms
    its envs are built with (observation encoding, architecture a's final-move margin), architecture,
    display name and the name the user gave (`spec`)."""

    make: PolicyFactory
    terms: PolicyTerms
    arch: str
    name: str
    spec: str


class RandomPolicy:
    """Uniform random actions, seeded per env: a factory that pickles (for worker processes)."""

    def __init__(self, seed: int):
        self.seed = seed

    def __call__(self, env: HandoverEnv) -> Callable[[np.ndarray, dict], int]:
        rng = np.random.default_rng(self.seed)
        return lambda obs, info: int(rng.integers(env.action_space.n))


def resolve(
    spec: str,
    config: CellConfig,
    arch: str | None = None,
    margin_deg: float = 0.0,
    seed: int = 0,
    load_checkpoint: Callable[[Path, CellConfig], TrainedPolicy] | None = None,
) -> Choice:
    """`spec` (a checkpoint folder or its policy.pt, 'planner', 'random') and `arch` (None: the policy's, or
    b) as a playable policy; `margin_deg` the planner's, `seed` the random policy's."""
    from dualarm_sim.task.dynamics import check_margin
    from dualarm_sim.task.planner import PLANNER_MARGIN, PlannerPolicy

    if margin_deg and spec != "planner":
        raise DualarmError(
            f"--margin is the planner's (--policy planner), not {spec}'s: a trained architecture-a policy keeps "
            "the margin it was trained with (its policy.json's hyperparams.final_margin_deg)"
        )
    if spec == "planner":
        try:  # here, not in the worker processes that build the policy
            check_margin(math.radians(margin_deg), config.task.orientation_tolerance, PLANNER_MARGIN)
        except ValueError as exc:
            raise DualarmError(f"--margin: {exc}") from None
        if not margin_deg:
            return Choice(PlannerPolicy, PolicyTerms(), arch or "b", spec, spec)
        return Choice(
            functools.partial(PlannerPolicy, margin=math.radians(margin_deg)),
            PolicyTerms(),
            arch or "b",
            f"planner, margin {margin_deg:g} deg",
            spec,
        )
    if spec == "random":
        return Choice(RandomPolicy(seed), PolicyTerms(), arch or "b", spec, spec)
    if load_checkpoint is None:
        raise DualarmError(f"{spec}: a checkpoint needs a loader (training.policy.DQNPolicy)")
    policy = load_checkpoint(checkpoint_path(spec), config)
    if arch is not None and arch != policy.arch:
        raise DualarmError(f"--arch {arch}: the policy {spec} is architecture {policy.arch}")
    return trained(policy, Path(spec).name if Path(spec).suffix != ".pt" else Path(spec).parent.name, spec)


def checkpoint_path(spec: str) -> Path:
    """`spec` as a path; `checkpoints/NAME`, where no such folder is here, is the shipped policy NAME
    (config.CHECKPOINTS_DIR: inside an installed package), so the docs' commands run from any folder."""
    path = Path(spec)
    if not path.exists() and path.parts[:1] == ("checkpoints",):
        shipped = CHECKPOINTS_DIR.joinpath(*path.parts[1:])
        if shipped.exists():
            return shipped
    return path


def trained(policy: TrainedPolicy, name: str, spec: str | None = None) -> Choice:
    """A loaded (or just trained) policy as a playable one; its display name says its rule's margin, if any."""
    margin = policy.terms.final_margin_deg
    shown = f"{name}, final-move margin {margin:.3g} deg" if margin else name
    return Choice(policy.for_env, policy.terms, policy.arch, shown, name if spec is None else spec)
