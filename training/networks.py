"""Q-networks of Table I and Figs. 4-5 (sigmoid activations in the paper's configs).

With `scale_inputs` a network first maps each input from the observation space's box to [-1, 1]
(`InputBox`, fixed buffers saved with the weights): the raw encoding gives positions in metres
(0.2-0.3 m), which under a sigmoid at the default initialisation move a unit by a tenth of its range.
"""

from __future__ import annotations

import numpy as np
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


class InputBox(nn.Module):
    """x -> (x - centre) / radius: the observation space's box onto [-1, 1], per input."""

    centre: torch.Tensor
    radius: torch.Tensor

    def __init__(self, n_obs: int):
        super().__init__()
        self.register_buffer("centre", torch.zeros(n_obs))
        self.register_buffer("radius", torch.ones(n_obs))

    def set_box(self, low: np.ndarray, high: np.ndarray) -> None:
        low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
        self.centre.copy_(torch.as_tensor((low + high) / 2))
        self.radius.copy_(torch.as_tensor(np.maximum((high - low) / 2, 1e-6)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.centre) / self.radius


class QNetwork(nn.Module):
    """One stack: obs -> a Q-value per action (architecture a: 5-64-2M; b: 7-512-512-(2M+2))."""

    def __init__(
        self, n_obs: int, n_actions: int, hidden: tuple[int, ...], activation: str, scale_inputs: bool = False
    ):
        super().__init__()
        self.inputs = InputBox(n_obs) if scale_inputs else None
        self.body = mlp(n_obs, hidden, n_actions, activation)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(obs if self.inputs is None else self.inputs(obs))


class ParallelQNetwork(nn.Module):
    """Fig. 5: a 2M-output stack for the hand-over moves beside a 2-output stack for the final moves.

    The final head can be trained alone first (the paper's pretraining), which a
    shared last layer would not allow.
    """

    def __init__(
        self, n_obs: int, n_actions: int, hidden: tuple[int, ...], activation: str, scale_inputs: bool = False
    ):
        super().__init__()
        self.inputs = InputBox(n_obs) if scale_inputs else None
        self.moves = mlp(n_obs, hidden, n_actions - 2, activation)
        self.finals = mlp(n_obs, hidden, 2, activation)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs if self.inputs is None else self.inputs(obs)
        return torch.cat([self.moves(x), self.finals(x)], dim=-1)


def build_network(
    hp: HyperParams, n_obs: int, n_actions: int, box: tuple[np.ndarray, np.ndarray] | None = None
) -> nn.Module:
    """The config's network; `box` (low, high) of the observation space sets the input scaling, where the
    config has it (a loaded checkpoint's comes with its weights)."""
    cls = ParallelQNetwork if hp.network == "parallel" else QNetwork
    net = cls(n_obs, n_actions, tuple(hp.hidden), hp.activation, hp.scale_inputs)
    if net.inputs is not None and box is not None:
        net.inputs.set_box(*box)
    return net
