"""DQN hyperparameters: one frozen dataclass, read from a TOML file in training/configs/.

Every switch beyond the paper can be turned off; with all of them off and the
paper's networks and step counts, a config reproduces Table I.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from dualarm_sim.config import bounded, choice, parse_table, read_toml
from dualarm_sim.envs.core import PolicyTerms
from dualarm_sim.errors import ConfigError, DualarmError

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


@dataclass(frozen=True)
class HyperParams:
    name: str = choice("custom", ())
    arch: str = choice("b", ("a", "b"))
    # Networks (Table I, Figs. 4-5): "mlp" is one stack; "parallel" is Fig. 5's two stacks,
    # one for the 2M hand-over moves and one for the two final moves (architecture b only).
    network: str = choice("mlp", ("mlp", "parallel"))
    hidden: tuple[int, ...] = bounded((64,), 1, 4096)
    activation: str = choice("sigmoid", ("sigmoid", "relu", "tanh"))
    scale_inputs: bool = False  # each input mapped from the observation space's box to [-1, 1] (networks.py)
    # DQN (Mnih et al. 2015; paper III-B-3)
    learning_rate: float = bounded(1e-3, 0.0, 1.0, strict_lo=True)
    # 0: the step size stays; else each stage's falls linearly from its own to this by the stage's end.
    final_learning_rate: float = bounded(0.0, 0.0, 1.0)
    gamma: float = bounded(0.99, 0.0, 1.0)
    batch_size: int = bounded(64, 1, 65536)
    buffer_size: int = bounded(200_000, 100, 50_000_000)
    learning_starts: int = bounded(2_000, 0)  # env steps before the first update
    target_update: int = bounded(500, 1)  # C: updates between target-network copies
    eps_start: float = bounded(1.0, 0.0, 1.0)
    eps_end: float = bounded(0.02, 0.0, 1.0)
    eps_decay: float = bounded(0.2, 0.0, 10.0, strict_lo=True)  # e-folding, as a fraction of the steps
    # Throughput: the batched env advances num_envs tasks at once.
    num_envs: int = bounded(16, 1, 65536)
    env_steps_per_update: int = bounded(16, 1, 65536)
    # Step counts (env steps). Pretraining is architecture b's, on the one-step env (paper IV-B2).
    steps: int = bounded(150_000, 1)
    pretrain_head_steps: int = bounded(0, 0)
    pretrain_full_steps: int = bounded(0, 0)
    # A refining stage after the task stage (beyond the paper; 0 steps: none): a fresh replay of the
    # trained policy's own episodes, a little exploration and a smaller step size, to settle on the optimum.
    refine_steps: int = bounded(0, 0)
    refine_learning_rate: float = bounded(3e-4, 0.0, 1.0, strict_lo=True)
    refine_eps_start: float = bounded(0.1, 0.0, 1.0)
    refine_learning_starts: int = bounded(10_000, 0)
    # Switches beyond the paper
    encoding: str = choice("raw", ("raw", "features", "relative"))
    masking: bool = False  # mask infeasible actions instead of the -25 penalty
    double_dqn: bool = False
    huber: bool = False
    n_step: int = bounded(1, 1, 25)
    her: float = bounded(0.0, 0.0, 1.0)  # fraction of episodes also stored with a hindsight goal
    orientation_cost: float = bounded(5.0, 0.0)  # C of -C*|dtheta|, per radian
    # Architecture a's reward for a refused request (the arm asked cannot pick the block, which stays): the
    # env's, a step's -1, unless set. The paper gives architecture b -25 for it and a nothing (III-B-2).
    refused_reward: float = bounded(-1.0, -1000.0, 0.0)
    # Architecture b with --randomize: learn from a final move's reward averaged over the placement
    # noise, not the drawn one (same optimum, far less variance in the target).
    expected_final_reward: bool = False
    # With --randomize: this share of the training tasks meets no noise (`BatchedHandoverEnv.calm_share`),
    # so the fine-tuned policy still knows the noise-free cell's exact states.
    calm_share: float = bounded(0.0, 0.0, 1.0)
    # End on the best check row's network, not the last (training.train._Best): the most successful on the
    # checks' noise among the rows that succeed on at least this share of the noise-free checks.
    keep_best: bool = False
    keep_best_clean_floor: float = bounded(0.99, 0.0, 1.0)
    # Architecture a: its rule makes the final move only where it would land this far inside the
    # orientation tolerance (deg; `dynamics.Rules.final_margin`). It travels in the checkpoint, so every
    # env the policy plays in, deploy's included, applies the rule it was trained with.
    final_margin_deg: float = bounded(0.0, 0.0, 180.0)
    max_steps: int = bounded(25, 1, 1000)

    @property
    def terms(self) -> PolicyTerms:
        """What the trained policy's envs are built with."""
        return PolicyTerms(self.encoding, math.radians(self.final_margin_deg))

    @property
    def total_steps(self) -> int:
        return self.pretrain_head_steps + self.pretrain_full_steps + self.steps + self.refine_steps

    def with_steps(self, steps: int | None = None, refine_steps: int | None = None) -> HyperParams:
        """These hyperparameters with `train --steps N --refine-steps M` applied; the only place they are.

        N is the run's budget of env steps after pretraining: the task stage and the refining stage
        together (default: the config's two summed). M is the refining stage's share of it; without M
        the budget is split in the config's proportion, rounded, so a config without a refining stage
        keeps none. The task stage gets the rest, at least one step: M must be less than N.
        """
        if steps is not None and steps < 1:
            raise DualarmError(f"--steps must be a positive whole number of env steps, got {steps}")
        if refine_steps is not None and refine_steps < 0:
            raise DualarmError(f"--refine-steps must be 0 or more, got {refine_steps}")
        budget = self.steps + self.refine_steps if steps is None else steps
        if refine_steps is None:
            refine_steps = min(round(budget * self.refine_steps / (self.steps + self.refine_steps)), budget - 1)
        elif refine_steps >= budget:
            given = "--steps" if steps is not None else f"{self.name}'s steps + refine_steps"
            raise DualarmError(
                f"--refine-steps {refine_steps} leaves no task stage in the budget of {budget} env "
                f"steps ({given}); it must be less than that"
            )
        return replace(self, steps=budget - refine_steps, refine_steps=refine_steps)


def load_hyperparams(path: str | Path) -> HyperParams:
    """A config by path, or by name from training/configs/ (e.g. "improved_b")."""
    path = Path(path)
    if not path.suffix and not path.exists():
        path = CONFIG_DIR / f"{path}.toml"
    hp = parse_table(read_toml(path, "hyperparameter"), HyperParams, path)
    if hp.expected_final_reward and hp.arch != "b":
        raise ConfigError(
            f"{path}: 'expected_final_reward' averages architecture b's final-move reward; "
            f"architecture a's final move earns 0 whatever it lands"
        )
    if hp.refused_reward != HyperParams.refused_reward and hp.arch != "a":
        raise ConfigError(f"{path}: 'refused_reward' is architecture a's; b's refused request costs the paper's -25")
    if hp.final_margin_deg and hp.arch != "a":
        raise ConfigError(
            f"{path}: 'final_margin_deg' is architecture a's rule; b's policy makes the final move itself"
        )
    if hp.network == "parallel" and hp.arch != "b":
        raise ConfigError(f"{path}: 'network = \"parallel\"' is architecture b's (Fig. 5); use 'mlp' for a")
    return hp
