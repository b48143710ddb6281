"""Uniform experience replay (Mnih et al. 2015), stored as preallocated numpy arrays.

Each entry is an n-step transition: (s, a, R, s', discount) with
R = sum_j gamma^j r_{t+j} and discount = gamma^n, or 0 when the episode
terminated inside the n steps. With action masking on, the feasible actions of
s' are stored too, so the target's max runs over feasible actions only.
"""

from __future__ import annotations

import numpy as np
import torch


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, n_actions: int, store_masks: bool, seed: int):
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros(capacity, np.int64)
        self.ret = np.zeros(capacity, np.float32)
        self.discount = np.zeros(capacity, np.float32)
        self.next_mask = np.zeros((capacity, n_actions), bool) if store_masks else None
        self.size = 0
        self._head = 0
        self._rng = np.random.default_rng(seed)
        # torch views of the same memory: a batch is gathered straight into tensors, one copy, no conversion.
        self._tensors = {name: torch.from_numpy(array) for name, array in self._arrays().items()}

    def _arrays(self) -> dict[str, np.ndarray]:
        arrays: dict[str, np.ndarray] = {
            "obs": self.obs,
            "action": self.action,
            "ret": self.ret,
            "next_obs": self.next_obs,
            "discount": self.discount,
        }
        if self.next_mask is not None:
            arrays["next_mask"] = self.next_mask
        return arrays

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        ret: np.ndarray,
        next_obs: np.ndarray,
        discount: np.ndarray,
        next_mask: np.ndarray | None = None,
    ) -> None:
        """Append a batch of transitions, overwriting the oldest when full."""
        n = len(action)
        idx = (self._head + np.arange(n)) % self.capacity
        self.obs[idx], self.action[idx], self.ret[idx] = obs, action, ret
        self.next_obs[idx], self.discount[idx] = next_obs, discount
        if self.next_mask is not None:
            self.next_mask[idx] = next_mask
        self._head = (self._head + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, device: torch.device) -> dict[str, torch.Tensor]:
        idx = torch.from_numpy(self._rng.integers(0, self.size, batch_size))
        return {k: v.index_select(0, idx).to(device) for k, v in self._tensors.items()}
