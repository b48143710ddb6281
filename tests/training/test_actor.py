"""The compiled actor decides as the torch network it copies: the same Q-values, the same greedy actions."""

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from dualarm_sim.config import ASSETS_DIR
from dualarm_sim.envs.core import HandoverCore
from dualarm_sim.envs.handover import HandoverAEnv, HandoverBEnv
from training.actor import CompiledQNetwork, GreedyActor
from training.hyperparams import CONFIG_DIR, load_hyperparams
from training.networks import ACTIVATIONS, build_network
from training.policy import DQNPolicy, greedy_actor, save_checkpoint

CONFIGS = sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))
CHECKPOINTS = sorted(p.parent for p in (ASSETS_DIR.parent / "checkpoints").glob("*/policy.json"))  # the shipped ones
# Two float32 sums of the same products, in another order, differ by a few ulps; where torch's best two
# actions are closer than that, either is its answer.
NEAR_TIE = 1e-5


def torch_greedy(net: nn.Module, masking: bool, obs: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The torch policy's rule, a batch at once: (its Q-values, those its argmax picks from)."""
    with torch.inference_mode():
        q = net(torch.as_tensor(obs)).numpy().astype(np.float64)
    if not masking:
        return q, q
    counted = mask | ~mask.any(1, keepdims=True)  # with none feasible, every action counts
    return q, np.where(counted, q, -np.inf)


def assert_same_decisions(net: nn.Module, masking: bool, obs: np.ndarray, mask: np.ndarray) -> None:
    act = greedy_actor(net, masking)
    assert isinstance(act, GreedyActor)
    q_torch, chosen = torch_greedy(net, masking, obs, mask)
    q_compiled = np.array([act.q.q_values(o) for o in obs])
    assert q_compiled.dtype == np.float32
    np.testing.assert_allclose(q_compiled, q_torch, rtol=1e-5, atol=1e-5)
    actions = np.array([act(o, {"action_mask": m}) for o, m in zip(obs, mask, strict=True)])
    top2 = np.sort(chosen, 1)[:, -2:]
    clear = top2[:, 1] - top2[:, 0] > NEAR_TIE
    assert clear.mean() > 0.99  # nearly every case is a clear one
    assert np.array_equal(actions[clear], chosen.argmax(1)[clear])


def random_inputs(rng, n: int, n_obs: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    """(observations, masks): masks with feasible shares from none (every action then counts) to all."""
    obs = rng.uniform(-1.5, 1.5, (n, n_obs)).astype(np.float32)
    return obs, rng.random((n, n_actions)) < rng.uniform(-0.1, 1.0, (n, 1))


def env_observations(hp, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(observations, masks) along random episodes of the config's env."""
    env = HandoverAEnv("left", encoding=hp.encoding) if hp.arch == "a" else HandoverBEnv(encoding=hp.encoding)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    seen, masks = [], []
    while len(seen) < n:
        seen.append(obs)
        masks.append(info["action_mask"])
        feasible = np.flatnonzero(info["action_mask"])
        action = int(rng.choice(feasible)) if feasible.size else 0
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            obs, info = env.reset()
    return np.array(seen), np.array(masks)


@pytest.mark.parametrize("name", CONFIGS)
def test_the_network_of_every_config_decides_compiled_as_in_torch(name):
    hp = load_hyperparams(name)
    core = HandoverCore.build(None, hp.arch, hp.encoding)
    torch.manual_seed(0)
    net = build_network(hp, core.encoder.size, core.n_actions).eval()
    seen = env_observations(hp, 200, seed=0)
    drawn = random_inputs(np.random.default_rng(0), 300, core.encoder.size, core.n_actions)
    obs, masks = (np.concatenate(pair) for pair in zip(seen, drawn, strict=True))
    for masking in (True, False):
        assert_same_decisions(net, masking, obs, masks)


@pytest.mark.parametrize("activation", sorted(ACTIVATIONS))
@pytest.mark.parametrize("network", ["mlp", "parallel"])
def test_every_network_and_activation_decides_compiled_as_in_torch(network, activation):
    hp = dataclasses.replace(load_hyperparams("improved_b"), network=network, activation=activation, hidden=(48, 32))
    torch.manual_seed(1)
    net = build_network(hp, 20, 12).eval()
    assert_same_decisions(net, True, *random_inputs(np.random.default_rng(1), 500, 20, 12))


@pytest.mark.parametrize("folder", CHECKPOINTS, ids=lambda p: p.name)
def test_the_shipped_checkpoints_decide_compiled_as_in_torch(folder, cell):
    policy = DQNPolicy(folder, cell)
    obs, masks = env_observations(policy.hp, 300, seed=1)
    for net in policy.networks.values():
        assert_same_decisions(net, policy.hp.masking, obs, masks)


def test_equal_q_values_go_to_the_first_feasible_action_and_no_feasible_one_to_the_first_action():
    hp = load_hyperparams("improved_b")
    net = build_network(hp, 9, 6)
    with torch.no_grad():
        net.body[-1].weight.zero_()
        net.body[-1].bias.copy_(torch.tensor([0.0, 1.0, 1.0, 0.5, 1.0, 1.0]))
    act = greedy_actor(net, masking=True)
    obs = np.ones(9, dtype=np.float32)
    assert act(obs, {"action_mask": np.array([True, False, True, True, True, False])}) == 2
    best_masked = {"action_mask": np.array([True, False, False, True, False, False])}
    assert act(obs, best_masked) == 3
    assert greedy_actor(net, masking=False)(obs, best_masked) == 1
    assert act(obs, {"action_mask": np.zeros(6, bool)}) == 1
    assert act(obs) == 1


def test_the_actor_copies_the_weights_once():
    hp = load_hyperparams("improved_b")
    net = build_network(hp, 9, 6)
    obs = np.ones(9, dtype=np.float32)
    act = greedy_actor(net, masking=False)
    before = act.q.q_values(obs).copy()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(1.0)  # training goes on
    assert np.array_equal(act.q.q_values(obs), before)


def test_a_module_the_compiled_forward_pass_does_not_know_is_refused_by_name():
    with pytest.raises(TypeError, match="Linear"):
        CompiledQNetwork.of(nn.Linear(3, 2))
    hp = load_hyperparams("improved_b")
    net = build_network(hp, 9, 6)
    net.body[1] = nn.GELU()
    with pytest.raises(TypeError, match="GELU"):
        CompiledQNetwork.of(net)


@pytest.mark.parametrize("arch", ["a", "b"])
def test_relative_observations_hold_no_float32_subnormals(arch):
    # A subnormal input makes every multiply by it some 100 times slower: a forward pass five times as long.
    hp = load_hyperparams(f"improved_{arch}")
    obs, _ = env_observations(hp, 200, seed=2)
    assert not np.any((obs != 0) & (np.abs(obs) < np.finfo(np.float32).tiny))


@pytest.mark.parametrize("network", ["mlp", "parallel"])
def test_a_network_that_scales_its_inputs_decides_compiled_as_in_torch_and_keeps_its_box(network, tmp_path, cell):
    hp = dataclasses.replace(load_hyperparams("paper_b"), network=network, hidden=(32, 16), scale_inputs=True)
    core = HandoverCore.build(None, "b", hp.encoding)
    space = core.encoder.space()
    torch.manual_seed(2)
    net = build_network(hp, core.encoder.size, core.n_actions, (space.low, space.high)).eval()
    with torch.no_grad():
        corners = net.inputs(torch.as_tensor(np.stack([space.low, space.high])))
    np.testing.assert_allclose(corners.numpy(), [[-1.0] * space.shape[0], [1.0] * space.shape[0]], atol=1e-6)
    obs, masks = env_observations(hp, 300, seed=2)
    assert_same_decisions(net, False, obs, masks)
    nets = {"policy": net}
    save_checkpoint(
        tmp_path,
        nets,
        {
            "arch": "b",
            "hyperparams": dataclasses.asdict(hp),
            "cell_hash": cell.hash,
            "networks": ["policy"],
            "n_obs": core.encoder.size,
            "n_actions": core.n_actions,
        },
    )
    loaded = DQNPolicy(tmp_path, cell).networks["policy"]
    assert torch.equal(loaded.inputs.centre, net.inputs.centre) and torch.equal(loaded.inputs.radius, net.inputs.radius)
    assert_same_decisions(loaded, False, obs, masks)


def test_a_mask_reused_and_changed_in_place_decides_by_what_it_holds_now():
    hp = load_hyperparams("improved_b")
    torch.manual_seed(3)
    net = build_network(hp, 9, 6).eval()
    act = greedy_actor(net, masking=True)
    obs = np.linspace(-1, 1, 9, dtype=np.float32)
    q = act.q.q_values(obs)
    mask = np.zeros(6, bool)
    info = {"action_mask": mask}
    for feasible in ([0], [4, 5], [1, 2, 3], [], [0, 5], [4, 5]):
        mask[:] = False
        mask[feasible] = True
        expected = feasible[int(np.argmax(q[feasible]))] if feasible else int(q.argmax())
        assert act(obs, info) == expected
    assert act(obs, {"action_mask": [1, 0, 0, 0, 0, 0]}) == 0  # a list of 0/1 is a mask too


def test_a_mask_that_does_not_fit_the_network_is_refused():
    hp = load_hyperparams("improved_b")
    act = greedy_actor(build_network(hp, 9, 6), masking=True)
    with pytest.raises(ValueError, match="6 actions"):
        act(np.ones(9, dtype=np.float32), {"action_mask": np.ones(7, bool)})
