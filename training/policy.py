"""Trained policies on disk: `policy.pt` (a plain state_dict) beside `policy.json` (what made it).

A checkpoint names the cell it was trained for by the cell's content hash and
is refused for any other cell: its action indices mean hand-over points of
that cell's M'_m.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from dualarm_sim.config import ARMS, CellConfig, parse_table
from dualarm_sim.errors import ConfigError, DualarmError
from training.actor import CompiledQNetwork, GreedyActor
from training.hyperparams import HyperParams
from training.networks import build_network

if TYPE_CHECKING:
    import gymnasium as gym


class CheckpointError(DualarmError):
    """A checkpoint that is missing, damaged, or made for another cell."""


def save_checkpoint(out: Path, networks: dict[str, torch.nn.Module], metadata: dict) -> Path:
    """Write policy.pt (tensors keyed '<arm or policy>.<param>') and policy.json; returns the folder."""
    out.mkdir(parents=True, exist_ok=True)
    state = {f"{name}.{k}": v.detach().cpu() for name, net in networks.items() for k, v in net.state_dict().items()}
    torch.save(state, out / "policy.pt")
    (out / "policy.json").write_text(json.dumps(metadata, indent=2))
    return out


def _resolve(path: Path) -> tuple[Path, Path]:
    path = Path(path)
    folder = path.parent if path.suffix == ".pt" else path
    weights, meta = folder / "policy.pt", folder / "policy.json"
    for f in (weights, meta):
        if not f.is_file():
            raise CheckpointError(f"{f}: not found (a checkpoint is a folder with policy.pt and policy.json)")
    return weights, meta


@dataclass(frozen=True)
class CheckpointInfo:
    """The fields of policy.json that loading a policy relies on (the rest is a record for people)."""

    arch: str = field(metadata={"choices": ("a", "b")})
    cell_hash: str
    networks: tuple[str, ...]
    n_obs: int = field(metadata={"lo": 1})
    n_actions: int = field(metadata={"lo": 2})
    hyperparams: HyperParams = field(metadata={"table": True})


NETWORKS = {"a": ARMS, "b": ("policy",)}  # one network per final arm, or the one policy


def read_metadata(path: Path) -> tuple[dict, CheckpointInfo]:
    """policy.json as (the whole record, its checked fields); CheckpointError naming the file and the field."""
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path}: not a dualarm policy description (not JSON: {exc})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: not a dualarm policy description (a JSON {type(meta).__name__}, not an object)")
    names = {f.name for f in fields(CheckpointInfo)}
    try:
        info = parse_table({k: v for k, v in meta.items() if k in names}, CheckpointInfo, path)
    except ConfigError as exc:
        raise CheckpointError(str(exc)) from None
    if info.hyperparams.arch != info.arch:
        raise CheckpointError(f"{path}: 'arch' is {info.arch} but 'hyperparams.arch' is {info.hyperparams.arch}")
    if info.networks != NETWORKS[info.arch]:
        raise CheckpointError(
            f"{path}: 'networks' must be {list(NETWORKS[info.arch])} for architecture "
            f"{info.arch}, got {list(info.networks)}"
        )
    return meta, info


class DQNPolicy:
    """Greedy actions of a trained Q-network, as a policy for the kinematic envs."""

    def __init__(self, path: Path, config: CellConfig):
        weights, meta_path = _resolve(path)
        self.meta, info = read_metadata(meta_path)
        self.hp = info.hyperparams
        if info.cell_hash != config.hash:
            raise CheckpointError(
                f"{path}: trained for cell {info.cell_hash}, but this cell "
                f"({config.source}) is {config.hash}; retrain for this cell"
            )
        try:
            state = torch.load(weights, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises many types for a damaged file
            raise CheckpointError(f"{weights}: cannot be read as a checkpoint ({type(exc).__name__}: {exc})") from None
        networks = {}
        for name in info.networks:
            net = build_network(self.hp, info.n_obs, info.n_actions)
            part = {k[len(name) + 1 :]: v for k, v in state.items() if k.startswith(name + ".")}
            try:
                net.load_state_dict(part)
            except RuntimeError as exc:
                raise CheckpointError(
                    f"{weights}: weights do not fit the network in policy.json ({' '.join(str(exc).split())})"
                ) from None
            networks[name] = net
        self._use(self.hp, networks)

    @classmethod
    def in_memory(cls, hp: HyperParams, networks: dict[str, torch.nn.Module]) -> DQNPolicy:
        """The policy of networks just trained, without a round trip through the files."""
        policy = cls.__new__(cls)
        policy._use(hp, networks)
        return policy

    def _use(self, hp: HyperParams, networks: dict[str, torch.nn.Module]) -> None:
        self.hp, self.arch, self.terms = hp, hp.arch, hp.terms
        self.networks = {name: net.cpu().eval() for name, net in networks.items()}

    def network_for(self, env: gym.Env) -> torch.nn.Module:
        core = env.unwrapped.core
        if core.arch != self.arch:
            raise CheckpointError(f"policy is for architecture {self.arch}, the env is architecture {core.arch}")
        return self.networks[ARMS[core.final_arm] if self.arch == "a" else "policy"]

    def for_env(self, env: gym.Env) -> GreedyActor:
        """A callable obs, info -> action for one env (architecture a: the final arm's network)."""
        return greedy_actor(self.network_for(env), self.hp.masking)


def greedy_actor(net: torch.nn.Module, masking: bool) -> GreedyActor:
    """obs, info -> the action of highest Q (among the feasible ones when trained with masking).

    Every batch-1 decision is made here, one compiled call on a copy of the network's weights as they
    are now (training.actor): torch's own overhead per call was most of a decision's time."""
    return GreedyActor(CompiledQNetwork.of(net), masking)


def decision_inputs(env: gym.Env) -> tuple[np.ndarray, dict]:
    """(obs, info) of a kinematic env's current state, encoded anew from what it measured: the part
    of a decision before the network, an `info` with the action mask alone."""
    u = env.unwrapped
    s = u.state
    obs = u.core.encode(s.pos, u.measured(), s.arm, *u.believed_goal())
    return obs, {"action_mask": u.action_masks()}


def decision_latency_us(
    act: Callable[[np.ndarray, dict], int], env: gym.Env, samples: int = 500, pause_s: float = 0.0
) -> float:
    """Median wall time of one decision at batch 1 on the CPU, µs: the observation's encoding and the
    action mask (`decision_inputs`), then `act(obs, info)`.

    Each decision is of a new state, right after the env's step, as in an evaluation (the planner's
    latency is timed over new tasks too). With `pause_s` each also waits that long before it, as on a
    cell where a decision waits for a move: after a sleep the caches no longer hold the weights, and
    on a shared host the core may have run other work."""
    env.reset(seed=0)
    times = np.empty(samples)
    for i in range(samples):
        if pause_s:
            time.sleep(pause_s)  # even sleep(0) gives the core away
        t0 = time.perf_counter()
        action = act(*decision_inputs(env))
        times[i] = time.perf_counter() - t0
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return float(np.median(times) * 1e6)
