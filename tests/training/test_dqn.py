"""The DQN pieces: the loss uses the target network, masking is honoured, a tiny task is learned."""

import dataclasses

import numpy as np
import pytest
import torch

from dualarm_sim.errors import ConfigError
from training.dqn import Agent, epsilon
from training.episodes import n_step_transitions
from training.hyperparams import HyperParams, load_hyperparams


def tiny(**changes) -> HyperParams:
    base = HyperParams(
        arch="b", hidden=(32,), activation="relu", batch_size=32, target_update=50, learning_rate=1e-2, gamma=0.9
    )
    return dataclasses.replace(base, **changes)


def test_loss_bootstraps_from_the_target_network_not_the_online_one():
    torch.manual_seed(0)
    agent = Agent(tiny(), n_obs=3, n_actions=4, device=torch.device("cpu"))
    with torch.no_grad():  # make the two networks disagree
        for p in agent.target.parameters():
            p.add_(torch.randn_like(p))
    batch = {
        "obs": torch.randn(8, 3),
        "action": torch.randint(0, 4, (8,)),
        "ret": torch.randn(8),
        "next_obs": torch.randn(8, 3),
        "discount": torch.full((8,), 0.9),
    }
    q = agent.q(batch["obs"]).gather(1, batch["action"][:, None]).squeeze(1)
    expected = ((batch["ret"] + 0.9 * agent.target(batch["next_obs"]).max(1).values - q) ** 2).mean()
    wrong = ((batch["ret"] + 0.9 * agent.q(batch["next_obs"]).max(1).values - q) ** 2).mean()
    assert agent.loss(batch).item() == pytest.approx(expected.item(), rel=1e-6)
    assert abs(expected.item() - wrong.item()) > 1e-3  # the test can tell the two apart


def test_double_dqn_and_masking_change_the_target_as_documented():
    torch.manual_seed(1)
    agent = Agent(tiny(double_dqn=True, masking=True), n_obs=3, n_actions=4, device=torch.device("cpu"))
    with torch.no_grad():
        for p in agent.target.parameters():
            p.add_(torch.randn_like(p))
    next_mask = torch.tensor([[True, False, True, False]] * 8)
    batch = {
        "obs": torch.randn(8, 3),
        "action": torch.zeros(8, dtype=torch.long),
        "ret": torch.zeros(8),
        "next_obs": torch.randn(8, 3),
        "discount": torch.ones(8),
        "next_mask": next_mask,
    }
    online = agent.q(batch["next_obs"]).masked_fill(~next_mask, -torch.inf)
    best = online.argmax(1, keepdim=True)
    value = agent.target(batch["next_obs"]).gather(1, best).squeeze(1)
    q = agent.q(batch["obs"])[:, 0]
    assert agent.loss(batch).item() == pytest.approx(((value - q) ** 2).mean().item(), rel=1e-6)


@pytest.mark.parametrize("eps", [0.0, 1.0, 0.3])
def test_with_masking_no_choice_is_ever_infeasible(eps):
    agent = Agent(tiny(masking=True), n_obs=5, n_actions=20, device=torch.device("cpu"))
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(2000, 5)).astype(np.float32)
    mask = rng.random((2000, 20)) < 0.2
    mask[np.arange(2000), rng.integers(0, 20, 2000)] = True  # at least one feasible action each
    actions = agent.act(obs, mask, eps, rng)
    assert mask[np.arange(2000), actions].all()


def test_epsilon_decays_exponentially_to_its_floor():
    hp = tiny(eps_start=1.0, eps_end=0.05, eps_decay=0.1)
    assert epsilon(hp, 0, 1000) == pytest.approx(1.0)
    assert epsilon(hp, 100, 1000) == pytest.approx(0.05 + 0.95 / np.e)
    assert epsilon(hp, 1000, 1000) == pytest.approx(0.05, abs=1e-4)


def test_agent_learns_a_small_chain_to_its_known_optimum():
    """States 0..4 on a line, actions left/right, -1 a step, state 4 ends the episode: Q* is known."""
    torch.manual_seed(0)
    n, gamma = 5, 0.9
    agent = Agent(tiny(gamma=gamma), n_obs=n, n_actions=2, device=torch.device("cpu"))
    eye = torch.eye(n)
    s = torch.arange(n - 1).repeat_interleave(2)
    a = torch.tensor([0, 1] * (n - 1))
    s_next = torch.where(a == 1, s + 1, torch.clamp(s - 1, min=0))
    done = s_next == n - 1
    batch = {
        "obs": eye[s],
        "action": a,
        "ret": -torch.ones(len(s)),
        "next_obs": eye[s_next],
        "discount": torch.where(done, 0.0, gamma),
    }
    for _ in range(1500):
        agent.update(batch)
    # Q*(s, right) = -(1 - gamma^k) / (1 - gamma) with k = steps left to the end.
    k = (n - 1 - torch.arange(n - 1)).float()
    q_right = -(1 - gamma**k) / (1 - gamma)
    q = agent.q(eye[: n - 1]).detach()
    assert torch.allclose(q[:, 1], q_right, atol=0.05)
    assert (q.argmax(1) == 1).all()


def test_n_step_returns_match_a_hand_computation():
    returns, boot, discount = n_step_transitions(np.array([-1.0, -1.0, 10.0]), True, 2, 0.5)
    assert returns == pytest.approx([-1.5, 4.0, 10.0])
    assert boot.tolist() == [1, 2, 2]
    assert discount == pytest.approx([0.25, 0.0, 0.0])
    returns, boot, discount = n_step_transitions(np.array([-1.0, -1.0]), False, 3, 0.5)  # truncated
    assert returns == pytest.approx([-1.5, -1.0]) and discount == pytest.approx([0.25, 0.5])


def test_shipped_configs_load_and_a_bad_one_names_the_field(tmp_path):
    for name in ("paper_a", "paper_b", "paper_b_nopretrain", "improved_a", "improved_b"):
        assert load_hyperparams(name).name == name
    assert load_hyperparams("paper_b").network == "parallel"
    bad = tmp_path / "bad.toml"
    bad.write_text('arch = "b"\nlearning_rat = 0.001\n')
    with pytest.raises(ConfigError, match="unknown key 'learning_rat'"):
        load_hyperparams(bad)
    bad.write_text('arch = "c"\n')
    with pytest.raises(ConfigError, match="'arch' must be one of a, b"):
        load_hyperparams(bad)
