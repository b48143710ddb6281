"""Greedy decisions of a trained Q-network in numpy: its forward pass at batch 1, weights copied once.

torch trains the networks; a decision runs here instead. At batch 1 torch's fixed cost per call
(operator dispatch and tensor wrapping, layer by layer) was more than the matrix-vector products
themselves: a shipped arch_b network took 46 µs in torch and 18 in numpy, most of that reading its
1 MB of float32 weights. A masked decision reads less of them: the output layer's rows of the feasible
actions alone, copied once for each mask (the envs' masks are one of 16: which arms reach the block and
the goal), so the infeasible half of arch_b's 392 Q-values is never computed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.special import expit
from torch import Tensor, nn

from training.networks import ACTIVATIONS, InputBox, ParallelQNetwork, QNetwork

# In place on a float32 vector; keyed by the names of networks.ACTIVATIONS.
_NUMPY_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "relu": lambda h: np.maximum(h, 0.0, out=h),
    "sigmoid": lambda h: expit(h, out=h),  # torch's sigmoid without exp's overflow for large -h
    "tanh": lambda h: np.tanh(h, out=h),
}
_ACTIVATION_NAMES = {cls: name for name, cls in ACTIVATIONS.items()}


@dataclass(frozen=True, eq=False)
class Dense:
    """One nn.Linear (weight (out, in), C-contiguous float32) and the activation after it, if any."""

    weight: np.ndarray
    bias: np.ndarray
    activation: str | None = None
    _activate: Callable[[np.ndarray], np.ndarray] | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_activate", None if self.activation is None else _NUMPY_ACTIVATIONS[self.activation])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = self.weight @ x
        h += self.bias
        if self._activate is not None:
            self._activate(h)
        return h


@dataclass(frozen=True, eq=False)
class NumpyQNetwork:
    """A QNetwork or ParallelQNetwork as stacks of Dense layers; the Q-values are the stacks' outputs
    side by side (ParallelQNetwork: the hand-over moves, then the two final moves)."""

    stacks: tuple[tuple[Dense, ...], ...]
    _hidden: tuple[tuple[Dense, ...], ...] = field(init=False, repr=False)
    outputs: tuple[Dense, ...] = field(init=False, repr=False)  # each stack's output layer

    def __post_init__(self) -> None:
        # Each decision walks these; slicing the stacks anew was a measurable part of one.
        object.__setattr__(self, "_hidden", tuple(stack[:-1] for stack in self.stacks))
        object.__setattr__(self, "outputs", tuple(stack[-1] for stack in self.stacks))

    @classmethod
    def of(cls, net: nn.Module) -> NumpyQNetwork:
        """The network's current weights, copied; TypeError for a module this forward pass does not know."""
        if isinstance(net, QNetwork):
            return cls((_scaled(_dense_layers(net.body), net.inputs),))
        if isinstance(net, ParallelQNetwork):
            return cls((_scaled(_dense_layers(net.moves), net.inputs), _scaled(_dense_layers(net.finals), net.inputs)))
        raise TypeError(f"no numpy forward pass for a {type(net).__name__} (known: QNetwork, ParallelQNetwork)")

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q of every action for one observation (d,), float32."""
        return self.q_of(self.features(obs), self.outputs)

    def features(self, obs: np.ndarray) -> tuple[np.ndarray, ...]:
        """Each stack's last hidden layer for one observation (d,): what its output layer reads."""
        x = np.asarray(obs, dtype=np.float32)
        outs = []
        for hidden in self._hidden:
            h = x
            for layer in hidden:
                h = layer(h)
            outs.append(h)
        return tuple(outs)

    @staticmethod
    def q_of(features: tuple[np.ndarray, ...], outputs: tuple[Dense, ...]) -> np.ndarray:
        """The stacks' outputs side by side, each output layer of `outputs` on its stack's features."""
        if len(outputs) == 1:
            return outputs[0](features[0])
        return np.concatenate([layer(h) for layer, h in zip(outputs, features, strict=True)])

    @property
    def n_actions(self) -> int:
        return sum(len(out.bias) for out in self.outputs)

    def restricted(self, actions: np.ndarray) -> tuple[Dense, ...]:
        """Each stack's output layer with the rows of `actions` (ascending indices into all Q-values) alone."""
        layers, start = [], 0
        for out in self.outputs:
            rows = actions[(actions >= start) & (actions < start + len(out.bias))] - start
            layers.append(Dense(np.ascontiguousarray(out.weight[rows]), out.bias[rows].copy(), out.activation))
            start += len(out.bias)
        return tuple(layers)


def _dense_layers(body: nn.Sequential) -> tuple[Dense, ...]:
    layers: list[Dense] = []
    for module in body:
        if isinstance(module, nn.Linear):
            layers.append(Dense(_array(module.weight), _array(module.bias)))
        elif type(module) in _ACTIVATION_NAMES and layers and layers[-1].activation is None:
            layers[-1] = Dense(layers[-1].weight, layers[-1].bias, _ACTIVATION_NAMES[type(module)])
        else:
            raise TypeError(
                f"no numpy forward pass for a {type(module).__name__} here (known: Linear layers, "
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

    q: NumpyQNetwork
    masking: bool
    # mask bytes -> (the feasible actions, the output layers restricted to them); bounded by _MASKS_KEPT
    _by_mask: dict[bytes, tuple[np.ndarray, tuple[Dense, ...]]] = field(default_factory=dict, init=False, repr=False)

    def __call__(self, obs: np.ndarray, info: dict | None = None) -> int:
        if not self.masking or info is None:
            return int(self.q.q_values(obs).argmax())
        mask = np.asarray(info["action_mask"], dtype=bool)
        feasible, outputs = self._restricted(mask)
        if not len(feasible):
            return int(self.q.q_values(obs).argmax())
        # Of the feasible Q-values, in ascending action order: the first highest is torch's argmax too.
        return int(feasible[self.q.q_of(self.q.features(obs), outputs).argmax()])

    def _restricted(self, mask: np.ndarray) -> tuple[np.ndarray, tuple[Dense, ...]]:
        key = mask.tobytes()
        kept = self._by_mask.get(key)
        if kept is None:
            if mask.shape != (self.q.n_actions,):
                raise ValueError(f"action mask of shape {mask.shape} for a network of {self.q.n_actions} actions")
            feasible = np.flatnonzero(mask)
            kept = (feasible, self.q.restricted(feasible))
            if len(self._by_mask) >= _MASKS_KEPT:
                del self._by_mask[next(iter(self._by_mask))]  # the oldest
            self._by_mask[key] = kept
        return kept


# The envs' masks are one of 16; a caller with masks of its own keeps at most this many output layers.
_MASKS_KEPT = 32
