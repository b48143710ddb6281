"""Greedy decisions of a trained Q-network at batch 1: its forward pass as one compiled call, weights copied once.

torch trains the networks; a decision runs here instead. At batch 1 the fixed cost of each call was
most of a decision: torch's operator dispatch and tensor wrapping layer by layer (a shipped arch_b
network took 46 µs), then numpy's microsecond per call, a few calls a layer (18 µs). Here the whole
pass, the mask and the argmax are one call of a numba-compiled loop.

The loop also skips what is zero. Each layer adds up the weight rows of its nonzero inputs, so it
reads only those rows of its weights, stored input-major. Of arch_b's inputs, three in four are the
bumps' zero tails; ReLU leaves 60 % and 74 % of its two hidden layers' units at 0. The sums run in another
order than torch's, so a Q-value can differ from torch's in its last bits, and where two actions are
that close either may be chosen (the tests hold both to that).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from torch import Tensor, nn

from training.networks import ACTIVATIONS, InputBox, ParallelQNetwork, QNetwork

# The kernel's codes for what follows a layer; keyed by the names of networks.ACTIVATIONS.
_ACTIVATION_CODES = {None: 0, "relu": 1, "sigmoid": 2, "tanh": 3}
_ACTIVATION_NAMES = {cls: name for name, cls in ACTIVATIONS.items()}
# The columns of CompiledQNetwork.layout, one row per layer, stack after stack:
# weight offset, bias offset, inputs, outputs, activation code, 1 if it reads the observation,
# and the offset of its Q-values if it is a stack's output layer (-1 if hidden).
_W, _B, _IN, _OUT, _ACT, _FIRST, _Q = range(7)


@dataclass(frozen=True, eq=False)
class Dense:
    """One nn.Linear (weight (out, in) float32, as torch keeps it) and the activation after it, if any."""

    weight: np.ndarray
    bias: np.ndarray
    activation: str | None = None


@dataclass(frozen=True, eq=False)
class CompiledQNetwork:
    """A QNetwork or ParallelQNetwork as stacks of Dense layers, packed for the compiled pass; the
    Q-values are the stacks' outputs side by side (ParallelQNetwork: the hand-over moves, then the two
    final moves)."""

    stacks: tuple[tuple[Dense, ...], ...]
    params: np.ndarray = field(init=False, repr=False)  # every layer's weight (input-major) and bias, float32
    layout: np.ndarray = field(init=False, repr=False)  # (layers, 7) int64: where each layer is, see _W.._Q

    def __post_init__(self) -> None:
        chunks: list[np.ndarray] = []
        rows, size, q_offset = [], 0, 0
        for stack in self.stacks:
            for depth, layer in enumerate(stack):
                n_out, n_in = layer.weight.shape
                output = depth == len(stack) - 1
                rows.append(
                    [size, size + n_in * n_out, n_in, n_out, _ACTIVATION_CODES[layer.activation], depth == 0]
                    + [q_offset if output else -1]
                )
                chunks += [layer.weight.T.ravel(), layer.bias]
                size += n_in * n_out + n_out
                q_offset += n_out if output else 0
        object.__setattr__(self, "params", np.ascontiguousarray(np.concatenate(chunks), dtype=np.float32))
        object.__setattr__(self, "layout", np.array(rows, dtype=np.int64))

    @classmethod
    def of(cls, net: nn.Module) -> CompiledQNetwork:
        """The network's current weights, copied; TypeError for a module this forward pass does not know."""
        if isinstance(net, QNetwork):
            return cls((_scaled(_dense_layers(net.body), net.inputs),))
        if isinstance(net, ParallelQNetwork):
            return cls((_scaled(_dense_layers(net.moves), net.inputs), _scaled(_dense_layers(net.finals), net.inputs)))
        raise TypeError(f"no compiled forward pass for a {type(net).__name__} (known: QNetwork, ParallelQNetwork)")

    @property
    def n_actions(self) -> int:
        return sum(len(stack[-1].bias) for stack in self.stacks)

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q of every action for one observation (d,), float32."""
        return _q_values(self._input(obs), self.params, self.layout, self.n_actions)

    def best(self, obs: np.ndarray, mask: np.ndarray) -> int:
        """The first action of highest Q among those `mask` (bool, one per action) holds; of all of them
        if it holds none."""
        return int(_best(self._input(obs), self.params, self.layout, mask))

    def _input(self, obs: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(obs, dtype=np.float32)
        if x.shape != (self.layout[0, _IN],):
            raise ValueError(f"observation of shape {x.shape} for a network of {self.layout[0, _IN]} inputs")
        return x


@njit(cache=True, fastmath={"contract"})  # multiply-adds fused: a quarter faster, one rounding each
def _q_values(x: np.ndarray, params: np.ndarray, layout: np.ndarray, n_actions: int) -> np.ndarray:
    q = np.empty(n_actions, np.float32)
    h = x
    for layer in layout:
        n_in, n_out = layer[_IN], layer[_OUT]
        weight = params[layer[_W] : layer[_W] + n_in * n_out].reshape((n_in, n_out))
        source = x if layer[_FIRST] else h
        out = params[layer[_B] : layer[_B] + n_out].copy()
        for i in range(n_in):
            v = source[i]
            if v != 0.0:  # the row of an input at 0 adds nothing
                row = weight[i]
                for j in range(n_out):
                    out[j] += v * row[j]
        _activate(out, layer[_ACT])
        if layer[_Q] >= 0:
            q[layer[_Q] : layer[_Q] + n_out] = out
        else:
            h = out
    return q


@njit(cache=True)
def _activate(h: np.ndarray, code: int) -> None:
    if code == 1:
        for j in range(len(h)):
            if h[j] < 0.0:
                h[j] = 0.0
    elif code == 2:
        for j in range(len(h)):
            h[j] = 1.0 / (1.0 + math.exp(-h[j]))  # exp overflows to inf for large -h: 1/inf is 0, as torch's
    elif code == 3:
        for j in range(len(h)):
            h[j] = math.tanh(h[j])


@njit(cache=True)
def _best(x: np.ndarray, params: np.ndarray, layout: np.ndarray, mask: np.ndarray) -> int:
    q = _q_values(x, params, layout, len(mask))
    counted = mask.any()  # with none feasible, every action counts
    best = -1
    for a in range(len(q)):
        if (mask[a] or not counted) and (best < 0 or q[a] > q[best]):  # strictly higher: the first one wins
            best = a
    return best


def _dense_layers(body: nn.Sequential) -> tuple[Dense, ...]:
    layers: list[Dense] = []
    for module in body:
        if isinstance(module, nn.Linear):
            layers.append(Dense(_array(module.weight), _array(module.bias)))
        elif type(module) in _ACTIVATION_NAMES and layers and layers[-1].activation is None:
            layers[-1] = Dense(layers[-1].weight, layers[-1].bias, _ACTIVATION_NAMES[type(module)])
        else:
            raise TypeError(
                f"no compiled forward pass for a {type(module).__name__} here (known: Linear layers, "
                f"each followed by one of {', '.join(ACTIVATIONS)} or by the next)"
            )
    return tuple(layers)


def _scaled(stack: tuple[Dense, ...], inputs: InputBox | None) -> tuple[Dense, ...]:
    """The stack with the input scaling folded into its first layer: W (x - c) / r + b = (W / r) x + b - (W / r) c."""
    if inputs is None:
        return stack
    first = stack[0]
    centre, radius = (_array(t).astype(np.float64) for t in (inputs.centre, inputs.radius))
    weight = first.weight / radius
    bias = first.bias - weight @ centre
    return (Dense(weight.astype(np.float32), bias.astype(np.float32), first.activation), *stack[1:])


def _array(param: Tensor) -> np.ndarray:
    return np.array(param.detach().cpu().numpy(), dtype=np.float32, order="C")  # a copy: training goes on


@dataclass(frozen=True, eq=False)
class GreedyActor:
    """obs, info -> the action of highest Q (among the feasible ones when trained with masking).

    The rule of the torch policy it replaces: infeasible actions count as -inf unless none is
    feasible, and of equal Q values the first action wins (argmax)."""

    q: CompiledQNetwork
    masking: bool
    _every: np.ndarray = field(init=False, repr=False)  # the mask of a policy that does not mask

    def __post_init__(self) -> None:
        object.__setattr__(self, "_every", np.ones(self.q.n_actions, dtype=bool))

    def __call__(self, obs: np.ndarray, info: dict | None = None) -> int:
        if not self.masking or info is None:
            return self.q.best(obs, self._every)
        mask = np.ascontiguousarray(info["action_mask"], dtype=bool)
        if mask.shape != self._every.shape:
            raise ValueError(f"action mask of shape {mask.shape} for a network of {self.q.n_actions} actions")
        return self.q.best(obs, mask)
