"""The kinematic env's stochastic mode: noisy placements off the grid, picks where the block lies."""

import dataclasses

import numpy as np
import pytest

from dualarm_sim.config import load_config
from dualarm_sim.envs.batched import BatchedHandoverEnv
from dualarm_sim.envs.core import HandoverCore
from dualarm_sim.envs.handover import HandoverAEnv, HandoverBEnv
from dualarm_sim.envs.tasks import Tasks
from dualarm_sim.errors import ConfigError
from dualarm_sim.task.dynamics import CRWA, feasible_actions, final_ready
from dualarm_sim.task.kinematics import base_yaw, wrap
from dualarm_sim.task.noise import NoiseProfile, Placement, PlacementPerArm, Sensor, draw, load_noise_profile
from dualarm_sim.task.planner import PlannerPolicy
from dualarm_sim.task.workspace import pickable, reach_map, workspace_for


def profile(position_mm=0.0, yaw_deg=0.0, per_turn=0.0, sensor_mm=0.0, sensor_deg=0.0, miss=0.0) -> NoiseProfile:
    arm = Placement(position_mm, yaw_deg, per_turn, miss)
    return NoiseProfile(PlacementPerArm(arm, arm), Sensor(sensor_mm, sensor_deg), name="test")


def seen_exactly(core, pos, theta, offset=None):
    """What the camera measures of blocks at grid points `pos` (off them by `offset`), for a profile with no
    sensor noise: the truth, whatever the draw."""
    assert core.noise.sensor == Sensor()  # noise-free
    offset = np.zeros((*np.shape(pos), 2)) if offset is None else offset
    return core.measure(pos, theta, offset, draw(np.random.default_rng(0), None if np.ndim(pos) == 0 else len(pos)))


def run(env, seed, policy_seed=0, steps=12):
    """A random feasible hand-over walk: the observations, rewards, outcomes and true states it went through."""
    rng = np.random.default_rng(policy_seed)
    m = len(env.workspace.mutual)
    obs, info = env.reset(seed=seed)
    trace = [(obs, 0.0, "", env.state)]
    for _ in range(steps):
        action = int(rng.choice(np.flatnonzero(info["action_mask"][: 2 * m])))
        obs, reward, terminated, truncated, info = env.step(action)
        trace.append((obs, reward, info["outcome"], env.state))
        if terminated or truncated:
            break
    return trace


@pytest.mark.parametrize("env_class", [HandoverAEnv, HandoverBEnv])
def test_zero_noise_profile_reproduces_the_deterministic_env(env_class):
    for seed in range(10):
        exact, noisy = (
            run(env_class(encoding="relative"), seed),
            run(env_class(encoding="relative", noise=profile()), seed),
        )
        assert len(exact) == len(noisy)
        for (o1, r1, out1, s1), (o2, r2, out2, s2) in zip(exact, noisy, strict=True):
            assert np.allclose(o1, o2, atol=1e-6) and r1 == r2 and out1 == out2
            assert (s1.pos, s1.arm) == (s2.pos, s2.arm) and s1.theta == pytest.approx(s2.theta, abs=1e-12)
            assert s2.offset == (0.0, 0.0)


def test_placements_land_near_the_grid_point_with_the_profiles_spread():
    env = HandoverBEnv(noise=profile(position_mm=2.0))
    offsets = np.array([s.offset for seed in range(40) for *_, s in run(env, seed)[1:] if s.arm >= 0])
    assert len(offsets) > 200
    assert np.std(offsets * 1e3, axis=0) == pytest.approx([2.0, 2.0], rel=0.15)
    assert np.abs(np.mean(offsets * 1e3, axis=0)).max() < 0.4


def test_the_next_pick_happens_where_the_block_really_lies():
    """Without yaw noise, a move from an off-grid block turns it by phi(dst) - phi(where it lies)."""
    env = HandoverBEnv(noise=profile(position_mm=4.0), max_steps=100)
    ws, m = env.workspace, len(env.workspace.mutual)
    env.reset(seed=5)
    turned_differently = 0
    for k in range(30):
        before = env.state
        arm = k % 2
        if not env.core.site(before.pos, np.array(before.offset)).reach[arm]:
            continue
        slot = (7 * k) % m
        env.step(arm * m + slot)
        after = env.state
        lies = ws.points[before.pos] + np.array(before.offset)
        expected = wrap(before.theta + ws.phi[arm, ws.mutual[slot]] - base_yaw(ws.base_xy[arm], lies))
        assert after.theta == pytest.approx(expected, abs=1e-9)
        on_grid = wrap(before.theta + ws.phi[arm, ws.mutual[slot]] - ws.phi[arm, before.pos])
        turned_differently += abs(wrap(after.theta - on_grid)) > 1e-4
    assert turned_differently >= 10  # the offsets matter: the grid point's yaw would be wrong


def test_yaw_error_grows_with_the_base_rotation_as_the_profile_says():
    core = HandoverCore.build(None, "b", noise=profile(yaw_deg=1.0, per_turn=0.5))
    ws, m = core.ws, len(core.ws.mutual)
    rng = np.random.default_rng(0)
    n = 4000
    pos = ws.mutual[rng.integers(0, m, n)]
    slot = rng.integers(0, m, n)
    action = slot  # the left arm
    theta = rng.uniform(-np.pi, np.pi, n)
    d = draw(rng, n)
    tr, _ = core.step(
        pos, theta, np.full(n, -1), pos, theta, np.zeros(n), action, np.zeros((n, 2)), d, seen_exactly(core, pos, theta)
    )
    turn = wrap(ws.phi[0, ws.mutual[slot]] - ws.phi[0, pos])
    error = wrap(tr.theta - theta - turn)
    expected_std = np.radians(1.0) + 0.5 * np.abs(turn)
    assert np.std(error / expected_std) == pytest.approx(1.0, rel=0.05)


def test_a_share_of_placements_has_the_yaw_tails_wider_spread():
    tail = Placement(0.0, 1.0, 0.0, 0.0, yaw_tail_probability=0.1, yaw_tail_std_deg=20.0)
    core = HandoverCore.build(None, "b", noise=NoiseProfile(PlacementPerArm(tail, tail), Sensor(), "tail"))
    ws, m = core.ws, len(core.ws.mutual)
    rng = np.random.default_rng(1)
    n = 6000
    pos, slot = ws.mutual[rng.integers(0, m, n)], rng.integers(0, m, n)
    theta = rng.uniform(-np.pi, np.pi, n)
    d = draw(rng, n)
    tr, _ = core.step(
        pos, theta, np.full(n, -1), pos, theta, np.zeros(n), slot, np.zeros((n, 2)), d, seen_exactly(core, pos, theta)
    )
    error = np.degrees(wrap(tr.theta - theta - wrap(ws.phi[0, ws.mutual[slot]] - ws.phi[0, pos])))
    in_tail = d.tail < 0.1
    assert in_tail.mean() == pytest.approx(0.1, abs=0.015)
    assert np.std(error[in_tail]) == pytest.approx(20.0, rel=0.1)
    assert np.std(error[~in_tail]) == pytest.approx(1.0, rel=0.05)
    assert np.mean(np.abs(error) > 5.0) == pytest.approx(0.1 * 0.8, abs=0.015)  # a normal alone: 1e-6


def test_a_missed_move_leaves_the_block_where_it_lay_as_often_as_the_profile_says():
    core = HandoverCore.build(None, "b", noise=profile(position_mm=3.0, yaw_deg=1.0, miss=0.3))
    ws, m = core.ws, len(core.ws.mutual)
    rng = np.random.default_rng(0)
    n = 4000
    pos = ws.mutual[rng.integers(0, m, n)]
    slot = (np.searchsorted(ws.mutual, pos) + 1 + rng.integers(0, m - 1, n)) % m  # another point
    theta, offset = rng.uniform(-np.pi, np.pi, n), rng.normal(0, 2e-3, (n, 2))
    seen = seen_exactly(core, pos, theta, offset)
    tr, new_offset = core.step(pos, theta, np.full(n, -1), pos, theta, np.zeros(n), slot, offset, draw(rng, n), seen)
    moved = tr.moved
    assert moved.mean() > 0.9  # a few blocks lie just out of the left arm's reach
    stayed = (tr.pos == pos) & (tr.theta == theta) & (new_offset == offset).all(axis=1)
    assert stayed[moved].mean() == pytest.approx(0.3, abs=0.03)
    carried = moved & ~stayed
    assert (tr.pos[carried] != pos[carried]).all() and (new_offset[carried] != offset[carried]).all()
    # A missed final move (b: the final action) leaves the block off the goal: crwa, the worst reward.
    final = np.full(n, 2 * m)
    goal = ws.mutual[(np.searchsorted(ws.mutual, pos) + 1) % m]
    tr, _ = core.step(pos, theta, np.full(n, -1), goal, theta, np.zeros(n), final, offset, draw(rng, n), seen)
    feasible = tr.moved
    missed = feasible & (tr.pos == pos)
    assert missed.sum() > 100 and (tr.outcome[missed] == CRWA).all()
    assert (tr.reward[missed] < tr.reward[feasible & ~missed].min()).all()


@pytest.mark.parametrize("residual_deg", [0.0, 3.5, -6.0])
def test_a_final_moves_averaged_reward_is_the_mean_of_the_rewards_the_env_draws_for_it(residual_deg):
    """Of a final move commanded `residual_deg` off the goal yaw, under turn-dependent noise, a tail and misses."""
    arm_noise = Placement(1.5, 2.0, 0.02, 0.05, yaw_tail_probability=0.1, yaw_tail_std_deg=8.0)
    core = HandoverCore.build(
        None, "b", noise=NoiseProfile(PlacementPerArm(arm_noise, arm_noise), Sensor()), orientation_cost=60.0
    )
    ws, m = core.ws, len(core.ws.mutual)
    pos, goal, arm = int(ws.mutual[0]), int(ws.mutual[m // 2]), 1
    offset = np.array([1e-3, -2e-3])
    turn = wrap(ws.phi[arm, goal] - core.site(pos, offset).phi[arm])
    goal_theta = 0.3
    theta = float(wrap(goal_theta - turn + np.radians(residual_deg)))  # the move lands residual_deg off
    seen = seen_exactly(core, pos, theta, offset)
    expected = core.expected_final_reward(pos, theta, goal, goal_theta, 2 * m + arm, offset, seen)
    n = 200_000
    tr, _ = core.step(
        np.full(n, pos),
        np.full(n, theta),
        np.full(n, -1),
        np.full(n, goal),
        np.full(n, goal_theta),
        np.zeros(n),
        np.full(n, 2 * m + arm),
        np.tile(offset, (n, 1)),
        draw(np.random.default_rng(0), n),
        seen_exactly(core, np.full(n, pos), np.full(n, theta), np.tile(offset, (n, 1))),
    )
    assert tr.moved.all() and expected == pytest.approx(tr.reward.mean(), abs=4 * tr.reward.std() / np.sqrt(n))
    turned = theta + np.radians(2.0)
    assert expected != core.expected_final_reward(
        pos, turned, goal, goal_theta, 2 * m + arm, offset, seen_exactly(core, pos, turned, offset)
    )


def test_the_observation_is_a_noisy_measurement_of_the_true_pose():
    env = HandoverBEnv(noise=profile(sensor_mm=3.0, sensor_deg=2.0))  # raw encoding: (x, y, theta, ...)
    seen = []
    for seed in range(300):
        obs, info = env.reset(seed=seed)
        s = env.state
        truth = env.workspace.points[s.pos]
        seen.append([*(obs[:2] - truth) * 1e3, np.degrees(wrap(obs[2] - s.theta))])
        assert np.array_equal(info["block_xy"], truth)  # the true pose is in info, not the noise
    assert np.std(seen, axis=0) == pytest.approx([3.0, 3.0, 2.0], rel=0.15)


def test_same_seed_gives_the_same_noisy_episode_and_another_seed_another():
    make = lambda: HandoverBEnv(noise="nominal")  # noqa: E731
    a, b, c = run(make(), 3), run(make(), 3), run(make(), 4)
    assert all(np.array_equal(x[0], y[0]) and x[3] == y[3] for x, y in zip(a, b, strict=True))
    assert a[1][3] != c[1][3]


def test_batched_stochastic_env_keeps_off_grid_blocks_and_reports_the_draw():
    env = BatchedHandoverEnv("b", 64, noise="nominal")
    obs, infos = env.reset(seed=0)
    m = len(env.workspace.mutual)
    rng = np.random.default_rng(0)
    for _ in range(5):
        actions = np.array([rng.choice(np.flatnonzero(row[: 2 * m])) for row in infos["action_mask"]])
        obs, _, _, _, infos = env.step(actions)
    pos, theta, arm, offset = env.state_arrays()
    moved = arm >= 0
    assert moved.sum() > 30 and np.all(np.abs(offset[moved]) < 0.015) and np.any(offset[moved] != 0)
    assert env.last_draw.place_xy.shape == (64, 2)


def test_a_calm_share_of_batched_tasks_steps_exactly_as_the_noise_free_env_and_the_rest_meet_the_noise():
    n = 64
    exact = BatchedHandoverEnv("b", n, encoding="relative")
    mixed = BatchedHandoverEnv("b", n, encoding="relative", noise="wide_closed_loop", calm_share=0.5)
    _, infos_exact = exact.reset(seed=0)
    _, infos_mixed = mixed.reset(seed=0, options={"tasks": exact.tasks})
    m = len(exact.workspace.mutual)
    calm = mixed._calm.copy()  # the tasks drawn calm, as long as their first episode lasts
    assert 16 < calm.sum() < 48  # about half
    rng = np.random.default_rng(0)
    for _ in range(6):  # random hand-overs, each feasible where its env stands
        masks = np.where(calm[:, None], infos_exact["action_mask"], infos_mixed["action_mask"])
        actions = np.array([rng.choice(np.flatnonzero(row[: 2 * m])) for row in masks])
        obs_exact, r_exact, term, trunc, infos_exact = exact.step(actions)
        obs_mixed, r_mixed, *_, infos_mixed = mixed.step(actions)
        calm &= ~(term | trunc)
        assert np.array_equal(obs_exact[calm], obs_mixed[calm]) and np.array_equal(r_exact[calm], r_mixed[calm])
    _, _, arm, offset = mixed.state_arrays()
    moved = arm >= 0
    assert calm.sum() > 10 and np.all(offset[calm & moved] == 0.0) and np.any(offset[~mixed._calm & moved] != 0.0)
    with pytest.raises(ValueError, match="calm_share"):
        BatchedHandoverEnv("b", 4, noise="wide_closed_loop", calm_share=1.5)


def test_reach_map_agrees_with_the_exact_test_except_at_the_edge():
    cell = load_config()
    ws, rm = workspace_for(cell), reach_map(cell)
    assert np.array_equal(rm(ws.points), ws.reach)
    rng = np.random.default_rng(1)
    xy = ws.points[rng.integers(0, ws.size, 2000)] + rng.normal(0, 0.003, (2000, 2))
    exact = np.stack([pickable(cell, arm, xy) for arm in (0, 1)])
    assert (rm(xy) != exact).mean() < 0.01
    assert not rm(np.array([5.0, 5.0])).any()  # off the map: nobody reaches


def test_planner_still_succeeds_mostly_under_nominal_noise():
    env = HandoverBEnv(noise="nominal")
    policy = PlannerPolicy(env)
    outcomes = []
    for seed in range(60):
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            done = terminated or truncated
        outcomes.append(info["outcome"])
    rate = outcomes.count("cr") / len(outcomes)
    assert 0.8 <= rate < 1.0  # noise costs a few episodes, not most of them


def test_nominal_profile_loads_and_a_bad_profile_names_the_file_and_field(tmp_path):
    nominal = load_noise_profile("nominal")
    assert nominal.name == "nominal" and nominal.placement.left.position_std_mm > 0
    assert load_noise_profile().name == "wide_fitted"  # the default: fitted to the wide physics
    bad = tmp_path / "bad.toml"
    bad.write_text("[placement.left]\nposition_std_mm = -1\n[placement.right]\n[sensor]\n")
    with pytest.raises(ConfigError, match=r"bad.toml.*placement.left.position_std_mm"):
        load_noise_profile(bad)
    bad.write_text("[placement.left]\nposition_sd_mm = 1\n[placement.right]\n[sensor]\n")
    with pytest.raises(ConfigError, match=r"unknown key 'position_sd_mm'"):
        load_noise_profile(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_noise_profile(tmp_path / "missing.toml")
    assert dataclasses.replace(nominal, name="x").hash == nominal.hash  # the numbers, not the name


def random_walks(env, episodes):
    """Every step of random feasible walks from `episodes` resets: (the true state, the measurement the step
    was decided on, its action mask, whether it ended the episode)."""
    for episode in range(episodes):
        _, info = env.reset(seed=episode)
        rng, done = np.random.default_rng(episode), False
        while not done:
            state, seen, mask = env.state, env.measured(), info["action_mask"]
            _, _, terminated, truncated, info = env.step(int(rng.choice(np.flatnonzero(mask))))
            yield state, seen, mask, terminated
            done = terminated or truncated


def test_architecture_as_rule_makes_the_final_move_on_the_yaw_the_camera_saw():
    # Only the camera errs, 6 deg SD in yaw. Where the camera and the truth disagree on whether the final
    # move would succeed, the rule goes by the camera: on the physics and the real cell it knows no more.
    env = HandoverAEnv(noise=profile(sensor_deg=6.0), max_steps=40)
    c = env.core
    disagreed = 0
    for s, (_, yaw, site), _, terminated in random_walks(env, 150):
        seen_ready = bool(final_ready(c.ws, c.rules, c.final_arm, s.pos, yaw, s.goal_rel, site))
        true_site = c.site(s.pos, np.array(s.offset))
        true_ready = bool(final_ready(c.ws, c.rules, c.final_arm, s.pos, s.theta, s.goal_rel, true_site))
        assert terminated == seen_ready
        disagreed += seen_ready != true_ready
    assert disagreed >= 10


def test_the_action_mask_is_the_moves_from_where_the_camera_saw_the_block():
    env = HandoverBEnv(noise=profile(position_mm=6.0, sensor_mm=8.0), max_steps=30)
    ws, core = env.workspace, env.core
    differs = 0
    for s, (_, _, site), mask, _ in random_walks(env, 60):
        assert np.array_equal(mask, feasible_actions(ws, "b", s.pos, s.goal, site))
        differs += not np.array_equal(
            mask, feasible_actions(ws, "b", s.pos, s.goal, core.site(s.pos, np.array(s.offset)))
        )
    assert differs >= 5


@pytest.mark.parametrize("batched", [False, True])
def test_a_start_seen_out_of_every_arms_reach_is_looked_at_again(batched):
    # Point 6 of M' lies at its edge: the 0.7 mm sensor noise of wide_closed_loop sees it out of reach about
    # 45 % of the time. Every start the env hands over has a move to make, and is still seen with the noise.
    ws = workspace_for(load_config())
    n, edge = 400, 6
    tasks = Tasks(np.full(n, edge), np.zeros(n), np.full(n, ws.mutual[0]), np.zeros(n))
    if batched:
        env = BatchedHandoverEnv("b", n, noise="wide_closed_loop")
        obs, infos = env.reset(seed=0, options={"tasks": tasks})
        masks, xy = infos["action_mask"], obs[:, :2]
    else:
        env = HandoverBEnv(noise="wide_closed_loop")
        looks = [env.reset(seed=i, options={"task": tasks[i : i + 1]}) for i in range(n)]
        masks, xy = np.array([info["action_mask"] for _, info in looks]), np.array([o[:2] for o, _ in looks])
    assert masks.any(axis=1).all()
    assert 0.4e-3 < np.std(xy - ws.points[edge], axis=0).mean() < 1.0e-3
