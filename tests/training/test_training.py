"""Training runs end to end: hindsight episodes obey the rules, checkpoints round-trip, seeds repeat."""

import dataclasses
import json
import multiprocessing

import numpy as np
import pytest
import torch

from dualarm_sim.config import ARMS, load_config
from dualarm_sim.envs.batched import BatchedHandoverEnv
from dualarm_sim.envs.core import HandoverCore
from dualarm_sim.envs.handover import HandoverAEnv, HandoverBEnv
from dualarm_sim.envs.tasks import Tasks
from dualarm_sim.errors import ConfigError, DualarmError
from dualarm_sim.task.noise import NoiseProfile, Placement, PlacementPerArm, Sensor
from training.arms import side_by_side, train_arms
from training.dqn import Agent
from training.episodes import EpisodeCollector, Step
from training.hyperparams import load_hyperparams
from training.policy import CheckpointError, DQNPolicy, decision_inputs, save_checkpoint
from training.replay import ReplayBuffer
from training.train import History, metadata, train_network
from training.train import stages as training_stages


@pytest.mark.parametrize("arch", ["a", "b"])
def test_hindsight_episodes_end_in_success_and_replay_identically_in_the_env(arch):
    core = HandoverCore.build(None, arch, "raw", final_robot="right")
    env = HandoverAEnv("right") if arch == "a" else HandoverBEnv()
    ws, m = core.ws, len(core.ws.mutual)
    collector = EpisodeCollector(
        core,
        1,
        ReplayBuffer(100, core.encoder.size, core.n_actions, True, 0),
        gamma=1.0,
        n_step=1,
        her=1.0,
        masking=True,
        seed=0,
    )
    rng = np.random.default_rng(3)
    checked = 0
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        start, goal = env.state, (env.state.goal, env.state.goal_theta, env.state.goal_rel)
        episode, done = [], False
        while not done:
            action = int(rng.choice(np.flatnonzero(info["action_mask"][: 2 * m])))
            before = env.state
            nxt, r, te, tr, info = env.step(action)
            episode.append(
                Step(obs, action, r, nxt, info["action_mask"], before.pos, before.theta, before.arm, info["moved"])
            )
            obs, done = nxt, te or tr
        relabelled = collector.hindsight(episode, goal)
        if relabelled is None:
            continue
        steps, terminated, (g, g_theta, g_rel) = relabelled
        assert terminated and steps[-1].reward == (10.0 if arch == "b" else 0.0)
        if arch == "a":
            g_theta = g_rel + ws.phi[1, g]  # the goal yaw whose theta_g^rel is the relabelled one
        task = Tasks(np.array([start.pos]), np.array([start.theta]), np.array([g]), np.array([g_theta]))
        obs, info = env.reset(options={"task": task})
        for step in steps:
            assert np.allclose(obs, step.obs, atol=1e-5)
            obs, r, te, tr, info = env.step(step.action)
            assert r == pytest.approx(step.reward) and np.allclose(obs, step.next_obs, atol=1e-5)
        assert te and info["outcome"] == "cr"
        checked += 1
    assert checked >= 20


def test_hindsight_in_the_stochastic_mode_aims_where_the_move_was_sent_and_meets_its_noise():
    """A relabelled final move succeeds only when its own recorded yaw error is within the tolerance.

    Relabelling to where the noise put the block would make every such move a success, and teach the
    policy that a final move several degrees off the goal still earns the success reward."""
    wobbly = NoiseProfile(PlacementPerArm(Placement(yaw_std_deg=5.0), Placement(yaw_std_deg=5.0)), Sensor())
    n = 64
    env = BatchedHandoverEnv("b", n, encoding="relative", noise=wobbly)
    rules, m = env.core.rules, len(env.workspace.mutual)
    collector = EpisodeCollector(
        env.core,
        n,
        ReplayBuffer(1000, env.core.encoder.size, env.core.n_actions, True, 0),
        gamma=1.0,
        n_step=1,
        her=0.0,
        masking=True,
        seed=0,
    )
    _collect(env, collector, 6, lambda row, rng: rng.choice(np.flatnonzero(row[: 2 * m])))
    hits = misses = 0
    for i, episode in enumerate(collector._episodes):
        result = collector.hindsight(episode, collector._goals[i])
        if result is None:
            continue
        steps, terminated, goal = result
        assert terminated and all(s.offset is not None and s.draw is not None for s in steps)
        error = np.radians(5.0) * abs(float(steps[-1].draw.place_yaw))  # the final move's own yaw error
        if error <= rules.tolerance:
            assert steps[-1].reward == 10.0
            hits += 1
        else:
            assert steps[-1].reward == pytest.approx(-rules.orientation_cost * error, rel=1e-4)
            misses += 1
    # sigma = the tolerance: about 32 % of placements land outside it
    assert hits + misses >= 48 and 0.15 <= misses / (hits + misses) <= 0.5


def _collect(env: BatchedHandoverEnv, collector: EpisodeCollector, steps: int, choose) -> None:
    """Step `env` `steps` times from seed 0 with the actions `choose(action mask row, rng)` picks, recording
    every step in `collector` as training does."""
    obs, infos = env.reset(seed=0)
    collector.begin(np.ones(env.num_envs, bool), *env.goal_arrays())
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = np.array([choose(row, rng) for row in infos["action_mask"]])
        states, seen = env.state_arrays(), env.seen_draw
        obs, rewards, terminated, truncated, infos = env.step(actions)
        collector.record(
            obs,
            actions,
            rewards,
            infos["final_obs"],
            infos["final_action_mask"],
            terminated,
            truncated,
            infos["moved"],
            states,
            (seen, env.last_draw),
        )
        collector.begin(terminated | truncated, *env.goal_arrays())


def _short_run(cell, seed):
    hp = dataclasses.replace(
        load_hyperparams("improved_a"), steps=1_200, refine_steps=0, learning_starts=200, num_envs=8
    )
    history = History()
    agent = train_network(hp, cell, seed, torch.device("cpu"), history, "left")
    return hp, agent, history


def test_the_same_seed_gives_the_same_training_curve(cell):
    _, a1, h1 = _short_run(cell, 5)
    _, a2, h2 = _short_run(cell, 5)
    _, _, h3 = _short_run(cell, 6)
    assert h1.returns == h2.returns and [r["loss"] for r in h1.rows] == [r["loss"] for r in h2.rows]
    assert h1.returns != h3.returns
    for p1, p2 in zip(a1.q.parameters(), a2.q.parameters(), strict=True):
        assert torch.equal(p1, p2)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, cell):
    hp, agent, _ = _short_run(cell, 1)
    out = tmp_path_factory.mktemp("ckpt")
    nets = {"left": agent.q, "right": agent.q}
    env = HandoverAEnv(encoding=hp.encoding)
    save_checkpoint(
        out, nets, metadata(hp, cell, 1, nets, 1.0, env.observation_space.shape[0], int(env.action_space.n), {})
    )
    return out, agent


def test_checkpoint_round_trip_reproduces_the_actions(checkpoint, cell):
    out, agent = checkpoint
    policy = DQNPolicy(out / "policy.pt", cell)
    env = HandoverAEnv("left", **policy.terms.env_options())
    act = policy.for_env(env)
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        q = agent.q(torch.as_tensor(obs)[None])[0].masked_fill(~torch.as_tensor(info["action_mask"]), -torch.inf)
        assert act(obs, info) == int(q.argmax())
    state = torch.load(out / "policy.pt", weights_only=True)  # a plain state_dict
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    assert json.loads((out / "policy.json").read_text())["cell_hash"] == cell.hash


def test_a_policy_decides_without_torch_and_leaves_its_threads(checkpoint, cell):
    out, _ = checkpoint
    default = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        policy = DQNPolicy(out, cell)
        env = HandoverAEnv("left", **policy.terms.env_options())
        act = policy.for_env(env)
        act(*env.reset(seed=0))
        assert torch.get_num_threads() == 2  # a process that decides and then trains keeps its threads
    finally:
        torch.set_num_threads(default)


@pytest.mark.parametrize("arch, noise", [("a", None), ("b", None), ("b", "wide_closed_loop")])
def test_a_timed_decision_starts_from_the_observation_and_mask_the_env_gave(arch, noise):
    env = (
        HandoverAEnv("right", encoding="relative", noise=noise)
        if arch == "a"
        else HandoverBEnv(encoding="relative", noise=noise)
    )
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    for _ in range(60):
        again, again_info = decision_inputs(env)
        assert np.array_equal(again, obs) and np.array_equal(again_info["action_mask"], info["action_mask"])
        obs, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            obs, info = env.reset()


def test_checkpoint_for_another_cell_is_refused_naming_both_hashes(checkpoint, cell, cell_file):
    out, _ = checkpoint
    other = load_config(cell_file(humerus="humerus = 0.100"))
    with pytest.raises(CheckpointError) as err:
        DQNPolicy(out, other)
    assert cell.hash in str(err.value) and other.hash in str(err.value)


def test_truncated_checkpoint_is_a_clear_error(checkpoint, tmp_path, cell):
    out, _ = checkpoint
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "policy.json").write_text((out / "policy.json").read_text())
    data = (out / "policy.pt").read_bytes()
    (broken / "policy.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="cannot be read as a checkpoint"):
        DQNPolicy(broken, cell)
    with pytest.raises(CheckpointError, match="not found"):
        DQNPolicy(tmp_path / "nowhere", cell)


def tiny_a(**changes):
    """improved_a cut to 800 task steps of 8 envs, learning from step 200: a run of a second or two."""
    return dataclasses.replace(load_hyperparams("improved_a"), steps=800, learning_starts=200, num_envs=8, **changes)


def test_a_refining_stage_follows_the_task_stage_with_its_own_step_size_and_exploration(cell):
    hp = tiny_a(refine_steps=800, refine_learning_rate=2e-4, refine_eps_start=0.05, refine_learning_starts=300)
    history = History()
    agent = train_network(hp, cell, 0, torch.device("cpu"), history, "left")
    stages = history.stage  # of every episode, in order
    assert (
        "train" in stages
        and "refine" in stages
        and stages.index("refine") > len(stages) - 1 - stages[::-1].index("train")
    )
    assert [g["lr"] for g in agent.optimizer.param_groups] == [2e-4]
    plan = {s.name: s for s in training_stages(hp)}
    assert plan["refine"].hp.eps_start == 0.05 and plan["train"].hp.eps_start == hp.eps_start


def test_an_annealed_step_size_falls_linearly_to_the_final_one_by_the_stages_end(cell):
    from training.train import _annealed

    hp = tiny_a(refine_steps=0, learning_rate=1e-3, final_learning_rate=1e-5)
    assert _annealed(hp, 0.5) == pytest.approx(0.505e-3) and _annealed(hp, 1.0) == pytest.approx(1e-5)
    agent = train_network(hp, cell, 0, torch.device("cpu"), History(), "left")
    (lr,) = [g["lr"] for g in agent.optimizer.param_groups]
    assert 1e-5 <= lr <= 1e-5 + (1e-3 - 1e-5) * 8 / 800 + 1e-12  # the last update's: one batch of steps short


@pytest.mark.parametrize("expected_final", [False, True])
def test_the_replay_holds_final_moves_with_drawn_or_averaged_rewards_as_configured(expected_final):
    """A drawn final reward is +10 or a miss's cost (<= 0); an averaged one lies between for a risky move."""
    wobbly = NoiseProfile(PlacementPerArm(Placement(yaw_std_deg=3.0), Placement(yaw_std_deg=3.0)), Sensor())
    n = 64
    env = BatchedHandoverEnv("b", n, encoding="relative", noise=wobbly, orientation_cost=60.0)
    replay = ReplayBuffer(10_000, env.core.encoder.size, env.core.n_actions, True, 0)
    collector = EpisodeCollector(
        env.core, n, replay, gamma=1.0, n_step=1, her=1.0, masking=True, seed=0, expected_final=expected_final
    )
    m = len(env.workspace.mutual)

    def hand_over_or_final(row, rng):  # a hand-over, or (half the time where one is feasible) a final move
        if row[2 * m :].any() and rng.random() < 0.5:
            return rng.choice(np.flatnonzero(row[2 * m :]) + 2 * m)
        return rng.choice(np.flatnonzero(row[: 2 * m]))

    _collect(env, collector, 12, hand_over_or_final)
    finals = replay.ret[: replay.size][(replay.discount[: replay.size] == 0)]
    between = (finals > 0.0) & (finals < 10.0)
    assert len(finals) > 100
    assert between.mean() > 0.1 if expected_final else not between.any()


def test_an_averaged_final_reward_for_architecture_a_is_a_config_error_saying_why(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('arch = "a"\nexpected_final_reward = true\n')
    with pytest.raises(ConfigError, match="expected_final_reward.*architecture b"):
        load_hyperparams(bad)


def test_a_final_move_margin_is_architecture_as_and_must_leave_part_of_the_tolerance(tmp_path, cell):
    from training.run import RunSettings, hyperparams

    for_b = tmp_path / "b.toml"
    for_b.write_text('arch = "b"\nfinal_margin_deg = 2.0\n')
    with pytest.raises(ConfigError, match="final_margin_deg.*architecture a's rule"):
        load_hyperparams(for_b)
    too_wide = tmp_path / "wide.toml"
    too_wide.write_text('name = "wide"\narch = "a"\nfinal_margin_deg = 5.0\n')  # the whole 5-degree tolerance
    with pytest.raises(DualarmError, match=r"wide's final_margin_deg must lie in \[0, 5\) deg"):
        hyperparams(RunSettings(arch="a", hyperparams=too_wide), cell)


def test_a_refused_request_earns_the_configured_reward_in_the_replay_architecture_a_only(tmp_path):
    core = HandoverCore.build(None, "a", "raw", final_robot="left")
    replay = ReplayBuffer(1000, core.encoder.size, core.n_actions, False, 0)
    collector = EpisodeCollector(
        core, 4, replay, gamma=1.0, n_step=1, her=0.0, masking=False, seed=0, refused_reward=-25.0
    )
    env = BatchedHandoverEnv("a", 4, final_robot="left")
    obs, infos = env.reset(seed=0)
    collector.begin(np.ones(4, bool), *env.goal_arrays())
    refused = moved = 0
    rng = np.random.default_rng(0)
    for _ in range(200):
        actions = rng.integers(0, core.n_actions, 4)
        states = env.state_arrays()
        nxt, rewards, terminated, truncated, infos = env.step(actions)
        shaped = collector.shaped(rewards, infos["moved"], terminated)
        stays = ~infos["moved"] & ~terminated
        assert np.all(shaped[stays] == -25.0) and np.all(shaped[~stays] == rewards[~stays])
        refused, moved = refused + stays.sum(), moved + (~stays).sum()
        collector.record(
            obs,
            actions,
            shaped,
            infos["final_obs"],
            infos["final_action_mask"],
            terminated,
            truncated,
            infos["moved"],
            states,
        )
        collector.begin(terminated | truncated, *env.goal_arrays())
        obs = nxt
    assert refused > 0 and moved > 100
    assert set(np.unique(replay.ret[: len(replay)])) <= {-25.0, -1.0, 0.0}
    assert (replay.ret[: len(replay)] == -25.0).sum() > 0
    b = HandoverCore.build(None, "b", "raw")
    b_collector = EpisodeCollector(
        b, 1, ReplayBuffer(10, b.encoder.size, b.n_actions, False, 0), 1.0, 1, 0.0, False, 0, refused_reward=-5.0
    )
    rewards = np.array([-25.0], np.float32)
    assert b_collector.shaped(rewards, np.array([False]), np.array([False]))[0] == -25.0  # b keeps the paper's
    path = tmp_path / "b.toml"
    path.write_text('name = "x"\narch = "b"\nrefused_reward = -5.0\n')
    with pytest.raises(ConfigError, match="refused_reward"):
        load_hyperparams(path)


def test_the_log_checks_the_greedy_policy_on_fixed_tasks_as_an_evaluation_of_it_would(cell):
    from dualarm_sim.envs.tasks import sample_tasks
    from training.train import CHECK_SEED, CHECK_TASKS, _Checks

    hp = dataclasses.replace(load_hyperparams("improved_b"), hidden=(32,))
    checks = _Checks(hp, cell, None, None)
    agent = Agent(
        hp, checks.env.single_observation_space.shape[0], checks.env.single_action_space.n, torch.device("cpu")
    )
    success, moves, clean = checks.run(agent)
    assert clean is None  # noise-free checks are not run twice
    assert checks.run(agent) == (success, moves, None)  # the same tasks each time
    tasks = sample_tasks(checks.env.core.ws, "b", np.random.default_rng(CHECK_SEED), CHECK_TASKS)
    act = DQNPolicy.in_memory(hp, {"policy": agent.q}).for_env(HandoverBEnv(encoding=hp.encoding))
    env = HandoverBEnv(encoding=hp.encoding)
    won, made = [], []
    for i in range(CHECK_TASKS):
        obs, info = env.reset(options={"task": tasks[i]})
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(act(obs, info))
            done = terminated or truncated
        won.append(info["outcome"] == "cr")
        made.append(info["moves"])
    assert success == round(float(np.mean(won)), 4) and moves == round(float(np.mean(made)), 3)


def test_every_log_row_holds_the_greedy_success_and_the_wall_time_so_far(cell):
    hp = dataclasses.replace(
        load_hyperparams("improved_a"),
        steps=20_000,
        refine_steps=0,
        learning_starts=200,
        num_envs=32,
        env_steps_per_update=32,
        hidden=(32,),
    )
    history = History()
    train_network(hp, cell, 0, torch.device("cpu"), history, "left")
    rows = history.rows
    assert [r["step"] for r in rows] == [10_016, 20_000]
    assert all(0.0 <= r["greedy_success"] <= 1.0 and 1 <= r["greedy_moves"] <= hp.max_steps for r in rows)
    assert 0 < rows[0]["wall_s"] < rows[1]["wall_s"]


def test_keep_best_ends_on_the_network_of_its_best_check_row_not_the_last(cell):
    from dualarm_sim.config import CHECKPOINTS_DIR
    from dualarm_sim.task.noise import load_noise_profile
    from training.train import _Checks

    # The shipped plain policy fine-tuned on the noise with a miss cost it never met (C = 60 against its 5)
    # loses every task between its first row and its second (then it relearns): the run must end on the
    # first row's network, with that row's checks, not on the collapsed last one.
    hp = dataclasses.replace(
        load_hyperparams("finetune_robust"), steps=20_000, keep_best=True, keep_best_clean_floor=0.5
    )
    noise = load_noise_profile("wide_closed_loop")
    history = History()
    start = DQNPolicy(CHECKPOINTS_DIR / "arch_b", cell).networks["policy"]
    agent = train_network(hp, cell, 0, torch.device("cpu"), history, noise=noise, init=start)
    rows, (kept,) = history.rows, history.kept
    assert all(r["greedy_success_clean"] is not None for r in rows)  # noisy checks are run noise-free too
    qualified = [r for r in rows if r["greedy_success_clean"] >= 0.5]
    assert kept in qualified and kept["greedy_success"] == max(r["greedy_success"] for r in qualified)
    assert kept is not rows[-1] and kept["greedy_success"] > rows[-1]["greedy_success"]
    figures = _Checks(hp, cell, None, noise).run(agent)
    assert figures == (kept["greedy_success"], kept["greedy_moves"], kept["greedy_success_clean"])


def test_the_two_arms_train_side_by_side_to_the_networks_they_reach_one_after_the_other(cell):
    cpu = torch.device("cpu")
    if not side_by_side(cpu):
        pytest.skip("one core: the arms train one after the other")
    hp = dataclasses.replace(
        load_hyperparams("improved_a"),
        steps=10_000,
        refine_steps=0,
        learning_starts=200,
        num_envs=16,
        env_steps_per_update=16,
        hidden=(32,),
    )
    history, written, ticks = History(), [], []
    networks = train_arms(hp, cell, 3, cpu, history, lambda done, *_: ticks.append(done), written.append, None, {})
    alone = History()
    for k, arm in enumerate(ARMS):
        agent = train_network(hp, cell, 3 + k, cpu, alone, arm, offset=k * hp.total_steps)
        for p1, p2 in zip(networks[arm].parameters(), agent.q.parameters(), strict=True):
            assert torch.equal(p1, p2)
    assert history.returns == alone.returns and history.moves == alone.moves

    def without_time(rows):
        return sorted(({k: v for k, v in r.items() if k != "wall_s"} for r in rows), key=lambda r: r["step"])

    # Every row reached log.csv's writer as it was made, and the history keeps them.
    assert without_time(written) == without_time(history.rows) == without_time(alone.rows)
    assert [r["step"] for r in without_time(written)] == [10_000, 20_000]
    assert ticks == sorted(ticks) and ticks[-1] == 2 * hp.total_steps


def test_one_arms_failure_side_by_side_is_the_runs_error_and_stops_the_other_arm(cell):
    cpu = torch.device("cpu")
    if not side_by_side(cpu):
        pytest.skip("one core: the arms train one after the other")
    hp = dataclasses.replace(
        load_hyperparams("improved_a"), steps=300_000, refine_steps=0, learning_starts=200, hidden=(32,)
    )
    # The right arm's starting weights do not fit: its worker fails at once, the left one would train for minutes.
    with pytest.raises(DualarmError, match="initial weights do not fit"):
        train_arms(hp, cell, 0, cpu, History(), None, lambda row: None, None, {"right": torch.nn.Linear(3, 3)})
    assert not multiprocessing.active_children()
