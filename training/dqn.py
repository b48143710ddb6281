"""Deep Q-learning (Mnih et al. 2015) as the paper uses it, readable top to bottom.

- experience replay sampled uniformly (`ReplayBuffer`);
- a target network copied from the online one every C updates;
- epsilon-greedy exploration, epsilon decaying exponentially;
- Adam, and the loss of paper eq. (L_i):
      (r + gamma * max_a' Q(s', a'; phi^-) - Q(s, a; phi))^2

Switches beyond the paper (each off in the paper's configs): action masking
(greedy, random and target choices only among feasible actions), Double DQN
(the online net picks a', the target net values it), the Huber loss, and
n-step returns (through the replay's stored discount).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable

import numpy as np
import torch
import torch.nn.functional as F

from dualarm_sim.errors import DualarmError
from training.hyperparams import HyperParams
from training.networks import build_network


def epsilon(hp: HyperParams, step: int, stage_steps: int) -> float:
    """Exponential decay from eps_start towards eps_end; eps_decay is the e-folding fraction of the stage."""
    return hp.eps_end + (hp.eps_start - hp.eps_end) * math.exp(-step / (hp.eps_decay * max(stage_steps, 1)))


def masked(q: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    return q if mask is None else q.masked_fill(~mask, -torch.inf)


def _adam(params: Iterable[torch.nn.Parameter], lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam in one fused kernel: its elementwise passes over the weights (foreach: five of them, each
    a kernel per tensor) took 40 % of a 256-256 network's update at batch 64 on the CPU."""
    return torch.optim.Adam(params, lr=lr, fused=device.type in ("cpu", "cuda"))


class Agent:
    def __init__(
        self,
        hp: HyperParams,
        n_obs: int,
        n_actions: int,
        device: torch.device,
        box: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        """`box`: the observation space's (low, high), for a config that scales its inputs."""
        self.hp, self.device, self.n_actions = hp, device, n_actions
        self.q = build_network(hp, n_obs, n_actions, box).to(device)
        self.target = copy.deepcopy(self.q).requires_grad_(False)
        self.optimizer = _adam(self.q.parameters(), hp.learning_rate, device)
        self.updates = 0

    def start_from(self, net: torch.nn.Module) -> None:
        """Take a trained network's weights (online and target); a network of another shape is an error."""
        try:
            self.q.load_state_dict(net.state_dict())
        except RuntimeError as exc:
            raise DualarmError(f"the initial weights do not fit this config's network ({exc})") from None
        self.target.load_state_dict(self.q.state_dict())

    def set_learning_rate(self, lr: float) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def restrict_training(self, params: Iterable[torch.nn.Parameter]) -> None:
        """Optimise only `params` (the paper's first pretraining stage trains the final head alone)."""
        self.optimizer = _adam(params, self.hp.learning_rate, self.device)

    @torch.no_grad()
    def act(
        self, obs: np.ndarray, mask: np.ndarray, eps: float, rng: np.random.Generator, allowed: np.ndarray | None = None
    ) -> np.ndarray:
        """Epsilon-greedy actions for a batch. `mask` (feasible) is honoured only with masking on;
        `allowed` limits the choice regardless (the final head's pretraining)."""
        n = len(obs)
        choose = mask.copy() if self.hp.masking else np.ones_like(mask)
        if allowed is not None:
            choose &= allowed
        fallback = allowed if allowed is not None else True
        choose[~choose.any(1)] = fallback  # nothing feasible: any allowed action (it will be refused)
        q = self.q(torch.as_tensor(obs, device=self.device))
        greedy = masked(q, torch.as_tensor(choose, device=self.device)).argmax(1).cpu().numpy()
        # A uniform choice among the allowed actions: the argmax of random scores on them.
        random = np.argmax(rng.random(choose.shape) * choose, axis=1)
        explore = rng.random(n) < eps
        return np.where(explore, random, greedy)

    @torch.no_grad()
    def greedy(self, obs: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Greedy actions for a batch (among the feasible ones with masking on, as the policy decides)."""
        q = self.q(torch.as_tensor(obs, device=self.device))
        if self.hp.masking:
            choose = mask | ~mask.any(1, keepdims=True)
            q = masked(q, torch.as_tensor(choose, device=self.device))
        return q.argmax(1).cpu().numpy()

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        q = self.q(batch["obs"]).gather(1, batch["action"][:, None]).squeeze(1)
        with torch.no_grad():
            next_mask = batch.get("next_mask")
            if next_mask is not None:
                # A state with no feasible action has nothing to bootstrap from.
                next_mask = next_mask | ~next_mask.any(1, keepdim=True)
            target_q = self.target(batch["next_obs"])
            if self.hp.double_dqn:
                best = masked(self.q(batch["next_obs"]), next_mask).argmax(1, keepdim=True)
                next_value = target_q.gather(1, best).squeeze(1)
            else:
                next_value = masked(target_q, next_mask).max(1).values
            target = batch["ret"] + batch["discount"] * next_value
        if self.hp.huber:
            return F.smooth_l1_loss(q, target)
        return F.mse_loss(q, target)

    def update(self, batch: dict[str, torch.Tensor]) -> float:
        loss = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.updates += 1
        if self.updates % self.hp.target_update == 0:
            self.target.load_state_dict(self.q.state_dict())
        return float(loss.detach())
