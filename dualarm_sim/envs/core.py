"""What the single and the batched envs share: the task rules, bound to one cell.

Both envs keep their state as arrays (one task, or N) and step it through
`HandoverCore`, so they cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dualarm_sim import dynamics
from dualarm_sim.config import ARMS, CellConfig, load_config
from dualarm_sim.envs.observations import Encoder
from dualarm_sim.kinematics import angle_error, wrap
from dualarm_sim.workspace import Workspace, workspace_for

ARCHS = ("a", "b")


def resolve_config(config: CellConfig | str | Path | None) -> CellConfig:
    return config if isinstance(config, CellConfig) else load_config(config)


def arm_index(name: str | int) -> int:
    if isinstance(name, (int, np.integer)) and name in (0, 1):
        return int(name)
    if name in ARMS:
        return ARMS.index(name)
    raise ValueError(f"unknown arm {name!r}; choose 'left' or 'right'")


@dataclass(frozen=True, eq=False)
class HandoverCore:
    ws: Workspace
    rules: dynamics.Rules
    arch: str
    encoder: Encoder
    final_arm: int | None = None  # architecture a only

    @classmethod
    def build(cls, config, arch: str, encoding: str = "raw", final_robot: str | int | None = None,
              max_steps: int | None = None, orientation_cost: float | None = None) -> "HandoverCore":
        if arch not in ARCHS:
            raise ValueError(f"unknown architecture {arch!r}; choose 'a' or 'b'")
        cell = resolve_config(config)
        overrides = {}
        if max_steps is not None:
            overrides["max_steps"] = int(max_steps)
        if orientation_cost is not None:
            overrides["orientation_cost"] = float(orientation_cost)
        rules = dynamics.Rules.from_config(cell, **overrides)
        ws = workspace_for(cell)
        final_arm = arm_index(final_robot if final_robot is not None else "left") if arch == "a" else None
        return cls(ws=ws, rules=rules, arch=arch, final_arm=final_arm,
                   encoder=Encoder(ws, arch, encoding, rules.period))

    @property
    def n_actions(self) -> int:
        return dynamics.n_actions(self.ws, self.arch)

    def goal_rel(self, goal, goal_theta):
        """theta_g^rel: the goal yaw relative to the final arm (architecture a's target)."""
        if self.arch == "b":
            return np.zeros_like(goal_theta)
        return wrap(goal_theta - self.ws.phi[self.final_arm, goal])

    def step(self, pos, theta, arm, goal, goal_theta, goal_rel, action) -> dynamics.Transition:
        if self.arch == "a":
            return dynamics.step_a(self.ws, self.rules, self.final_arm, pos, theta, arm, goal, goal_rel, action)
        return dynamics.step_b(self.ws, self.rules, pos, theta, arm, goal, goal_theta, action)

    def observe(self, pos, theta, arm, goal, goal_theta, goal_rel) -> np.ndarray:
        if self.arch == "a":
            return self.encoder.encode_a(pos, theta, goal_rel, arm)
        return self.encoder.encode_b(pos, theta, goal, goal_theta, arm)

    def orientation_error(self, pos, theta, goal_theta, goal_rel):
        """Yaw error, radians: of the block now (b), or of the final move made from here (a)."""
        if self.arch == "a":
            return angle_error(theta - self.ws.phi[self.final_arm, pos], goal_rel, self.rules.period)
        return angle_error(theta, goal_theta, self.rules.period)

    def action_mask(self, pos, goal) -> np.ndarray:
        return dynamics.feasible_actions(self.ws, self.arch, pos, goal)
