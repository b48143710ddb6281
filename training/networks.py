"""Q-networks of Table I and Figs. 4-5 (sigmoid activations in the paper's configs)."""

from __future__ import annotations

import torch
from torch import nn

from training.hyperparams import HyperParams

ACTIVATIONS = {"sigmoid": nn.Sigmoid, "relu": nn.ReLU, "tanh": nn.Tanh}


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str) -> nn.Sequential:
    layers, width = [], n_in
    for h in hidden:
        layers += [nn.Linear(width, h), ACTIVATIONS[activation]()]
        width = h
    layers.append(nn.Linear(width, n_out))
    return nn.Sequential(*layers)


class QNetwork(nn.Module):
    """One stack: obs -> a Q-value per action (architecture a: 5-64-2M; b: 7-512-512-(2M+2))."""

    def __init__(self, n_obs: int, n_actions: int, hidden: tuple[int, ...], activation: str):
        super().__init__()
        self.body = mlp(n_obs, hidden, n_actions, activation)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(obs)


class ParallelQNetwork(nn.Module):
    """Fig. 5: a 2M-output stack for the hand-over moves beside a 2-output stack for the final moves.

    The final head can be trained alone first (the paper's pretraining), which a
    shared last layer would not allow.
    """

    def __init__(self, n_obs: int, n_actions: int, hidden: tuple[int, ...], activation: str):
        super().__init__()
        self.moves = mlp(n_obs, hidden, n_actions - 2, activation)
        self.finals = mlp(n_obs, hidden, 2, activation)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.moves(obs), self.finals(obs)], dim=-1)


def build_network(hp: HyperParams, n_obs: int, n_actions: int) -> nn.Module:
    cls = ParallelQNetwork if hp.network == "parallel" else QNetwork
    return cls(n_obs, n_actions, tuple(hp.hidden), hp.activation)
