import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dualarm_sim  # noqa: F401  (registers the envs)
from dualarm_sim.envs import BatchedHandoverEnv, HandoverAEnv, HandoverBEnv, Tasks
from dualarm_sim.envs.tasks import only_region
from dualarm_sim.task.kinematics import wrap


def one_task(start, theta, goal, goal_theta) -> Tasks:
    return Tasks(np.array([start]), np.array([theta]), np.array([goal]), np.array([goal_theta]))


@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        ("dualarm/HandoverA-v0", {"final_robot": "left"}),
        ("dualarm/HandoverA-v0", {"final_robot": "right", "encoding": "features"}),
        ("dualarm/HandoverB-v0", {}),
        ("dualarm/HandoverB-v0", {"encoding": "features"}),
        ("dualarm/HandoverB-v0", {"encoding": "relative"}),
    ],
)
def test_registered_envs_pass_the_gymnasium_checker(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    # Its render check would make every declared mode, "human" too, which needs a display
    # (test_env_conventions checks "rgb_array").
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert info["action_mask"].shape == (env.action_space.n,)


def test_action_spaces_follow_the_paper(cell):
    b = HandoverBEnv()
    m = len(b.workspace.mutual)
    assert b.action_space.n == 2 * m + 2
    assert HandoverAEnv().action_space.n == 2 * m
    assert b.observation_space.shape == (7,) and HandoverAEnv().observation_space.shape == (5,)


@pytest.fixture(scope="module")
def env_b():
    return HandoverBEnv()


def test_b_final_move_at_the_right_yaw_earns_10(env_b):
    ws, m = env_b.workspace, len(env_b.workspace.mutual)
    s, g = ws.mutual[3], ws.mutual[40]
    theta = 0.4
    goal_theta = wrap(theta + ws.phi[0, g] - ws.phi[0, s])  # exactly what a left final move gives
    env_b.reset(options={"task": one_task(s, theta, g, goal_theta)})
    obs, reward, terminated, truncated, info = env_b.step(2 * m)  # final move, left arm
    assert (reward, terminated, truncated, info["outcome"], info["moves"]) == (10.0, True, False, "cr", 1)
    assert info["is_success"] is True
    assert info["orientation_error"] == pytest.approx(0, abs=1e-12)
    assert obs[0:2] == pytest.approx(ws.points[g], abs=1e-6)


def test_b_final_move_at_the_wrong_yaw_costs_c_times_the_error(env_b):
    ws, m = env_b.workspace, len(env_b.workspace.mutual)
    s, g = ws.mutual[3], ws.mutual[40]
    goal_theta = wrap(0.4 + ws.phi[1, g] - ws.phi[1, s] + math.radians(30))
    env_b.reset(options={"task": one_task(s, 0.4, g, goal_theta)})
    _, reward, terminated, _, info = env_b.step(2 * m + 1)  # final move, right arm
    assert info["outcome"] == "crwa" and terminated and info["is_success"] is False
    assert reward == pytest.approx(-5.0 * math.radians(30))
    assert info["orientation_error"] == pytest.approx(math.radians(30))


def test_b_final_move_by_an_arm_that_cannot_reach_the_goal_costs_25(env_b):
    ws, m = env_b.workspace, len(env_b.workspace.mutual)
    g = only_region(ws, 1)[0]  # only the right arm reaches it
    env_b.reset(options={"task": one_task(ws.mutual[0], 0.0, g, 0.0)})
    _, reward, terminated, _, info = env_b.step(2 * m)  # the left arm tries
    assert (reward, terminated, info["outcome"], info["moves"], info["moved"]) == (-25.0, True, "wr", 0, False)
    assert info["is_success"] is False


def test_b_handover_costs_1_and_turns_the_block_as_the_kinematics_say(env_b):
    ws = env_b.workspace
    s = only_region(ws, 0)[5]
    env_b.reset(options={"task": one_task(s, 1.0, ws.mutual[0], 0.0)})
    obs, reward, terminated, truncated, info = env_b.step(7)  # left to the 8th hand-over point
    p = ws.mutual[7]
    assert (reward, terminated, truncated, info["outcome"], info["moves"]) == (-1.0, False, False, "", 1)
    assert obs[2] == pytest.approx(wrap(1.0 + ws.phi[0, p] - ws.phi[0, s]), abs=1e-6)
    assert obs[6] == -1.0  # b: left moved it


def test_b_picking_where_the_arm_cannot_reach_costs_25_and_moves_nothing(env_b):
    ws, m = env_b.workspace, len(env_b.workspace.mutual)
    s = only_region(ws, 0)[5]
    obs0, info0 = env_b.reset(options={"task": one_task(s, 1.0, ws.mutual[0], 0.0)})
    assert not info0["action_mask"][m]  # the mask knows the right arm cannot pick here
    obs, reward, terminated, _, info = env_b.step(m)
    assert (reward, terminated, info["moved"], info["moves"]) == (-25.0, False, False, 0)
    assert np.array_equal(obs, obs0)


@pytest.mark.parametrize("arch", ["a", "b"])
def test_episodes_are_capped_at_25_steps(arch):
    env = HandoverAEnv() if arch == "a" else HandoverBEnv()
    ws = env.workspace
    # Shuttle the block between two hand-over points with the left arm: never final, never ready.
    goal = only_region(ws, 0)[0]
    env.reset(options={"task": one_task(ws.mutual[0], 0.0, goal, 2.5)})
    for step in range(1, 26):
        rel_ready = False
        if arch == "a":
            s = env.state
            rel_ready = abs(wrap(s.theta - ws.phi[0, s.pos] - s.goal_rel)) <= env.core.rules.tolerance
        assert not rel_ready
        _, _, terminated, truncated, info = env.step(step % 2)
        assert not terminated
        assert truncated == (step == 25)
    assert (info["outcome"], info["moves"], info["is_success"]) == ("nf", 25, False)
    with pytest.raises(RuntimeError):
        env.step(0)


def test_a_rule_makes_the_final_move_when_the_relative_yaw_matches():
    env = HandoverAEnv(final_robot="left")
    ws = env.workspace
    s, g, p = ws.mutual[10], only_region(ws, 0)[3], ws.mutual[50]
    goal_theta = 0.7
    goal_rel = wrap(goal_theta - ws.phi[0, g])
    # A start whose yaw relative to the left arm already matches: the first step is the final move.
    env.reset(options={"task": one_task(s, wrap(goal_rel + ws.phi[0, s]), g, goal_theta)})
    obs, reward, terminated, _, info = env.step(0)
    assert (reward, terminated, info["outcome"], info["moves"], info["is_success"]) == (0.0, True, "cr", 1, True)
    assert obs[:2] == pytest.approx(ws.points[g], abs=1e-6)
    assert obs[2] == pytest.approx(goal_theta, abs=1e-6)
    # Needing one hand-over first: the right arm carries it to p, after which the left matches.
    theta = wrap(goal_rel + ws.phi[0, p] - ws.phi[1, p] + ws.phi[1, s])
    env.reset(options={"task": one_task(s, theta, g, goal_theta)})
    m = len(ws.mutual)
    _, r1, t1, _, info1 = env.step(m + 50)  # right arm to p
    _, r2, t2, _, info = env.step(0)  # whatever the policy says, the rule makes the final move
    assert (r1, t1, r2, t2, info["outcome"], info["moves"]) == (-1.0, False, 0.0, True, "cr", 2)
    assert (info1["is_success"], info["is_success"]) == (False, True)


def test_a_rule_with_a_margin_makes_the_final_move_only_that_far_inside_the_tolerance():
    margin = math.radians(2.5)
    env = HandoverAEnv(final_robot="left", final_margin=margin)
    ws, tolerance = env.workspace, env.core.rules.tolerance
    s, g, p = ws.mutual[10], only_region(ws, 0)[3], ws.mutual[50]
    goal_theta = 0.7
    goal_rel = wrap(goal_theta - ws.phi[0, g])
    m = len(ws.mutual)
    for off, final in ((math.radians(3.5), False), (math.radians(2.0), True)):
        assert off < tolerance  # the margin-free rule would make the final move from every one of these
        env.reset(options={"task": one_task(s, wrap(goal_rel + ws.phi[0, s] + off), g, goal_theta)})
        _, reward, terminated, _, info = env.step(m + 50)  # the right arm to p, unless the rule moves first
        assert (terminated, info["moves"]) == (final, 1)
        assert info["outcome"] == ("cr" if final else "")
        if not final:  # the policy's own hand-over was made instead
            assert env.state.pos == p and reward == -1.0
    with pytest.raises(ValueError, match="inside the cell's orientation tolerance"):
        HandoverAEnv(final_margin=tolerance)
    with pytest.raises(ValueError, match="architecture a's rule"):
        BatchedHandoverEnv("b", 2, final_margin=margin)


def test_a_goals_lie_only_in_the_final_arms_exclusive_space():
    for arm, name in ((0, "left"), (1, "right")):
        env = HandoverAEnv(final_robot=name)
        ws = env.workspace
        for seed in range(50):
            env.reset(seed=seed)
            g = env.state.goal
            assert ws.reach[arm, g] and not ws.reach[1 - arm, g]


@pytest.mark.parametrize(
    "arch, encoding", [("a", "raw"), ("b", "raw"), ("b", "features"), ("a", "relative"), ("b", "relative")]
)
def test_single_and_batched_envs_agree_transition_by_transition(arch, encoding):
    n = 48
    batched = BatchedHandoverEnv(arch, n, encoding=encoding, final_robot="right")
    singles = [
        HandoverAEnv("right", encoding=encoding) if arch == "a" else HandoverBEnv(encoding=encoding) for _ in range(n)
    ]
    obs, infos = batched.reset(seed=11)
    for i, env in enumerate(singles):
        o, info = env.reset(options={"task": batched.tasks[i]})
        assert np.array_equal(o, obs[i]) and np.array_equal(info["action_mask"], infos["action_mask"][i])
    rng = np.random.default_rng(5)
    finished = 0
    for _ in range(80):
        # Half feasible choices, half anything: infeasible requests must agree too.
        masks = infos["action_mask"]
        feasible = np.array([rng.choice(np.flatnonzero(mk)) if mk.any() else 0 for mk in masks])
        actions = np.where(rng.random(n) < 0.5, feasible, rng.integers(0, batched.single_action_space.n, n))
        obs, rew, term, trunc, infos = batched.step(actions)
        for i, env in enumerate(singles):
            o, r, te, tr, info = env.step(int(actions[i]))
            assert np.array_equal(o, infos["final_obs"][i])
            assert (r, te, tr) == (rew[i], term[i], trunc[i])
            assert info["outcome"] == ("", "cr", "crwa", "wr", "nf")[infos["outcome"][i]]
            assert info["moves"] == infos["moves"][i] and info["moved"] == infos["moved"][i]
            assert info["orientation_error"] == infos["orientation_error"][i]
            if te or tr:
                finished += 1
                o, info = env.reset(options={"task": batched.tasks[i]})
                assert np.array_equal(o, obs[i])
            else:
                assert np.array_equal(o, obs[i])
                assert np.array_equal(info["action_mask"], infos["action_mask"][i])
    assert finished > 20  # the comparison went through many autoresets


def test_same_seed_gives_the_same_tasks():
    a, b = HandoverBEnv(), HandoverBEnv()
    assert np.array_equal(a.reset(seed=42)[0], b.reset(seed=42)[0])
    assert not np.array_equal(a.reset(seed=42)[0], a.reset(seed=43)[0])


def test_relative_encoding_carries_the_turn_still_needed():
    from dualarm_sim.envs.relative_encoding import TURN_BINS

    env = HandoverAEnv(final_robot="left", encoding="relative")
    ws = env.workspace
    s, g = ws.mutual[10], only_region(ws, 0)[3]
    goal_rel = wrap(0.7 - ws.phi[0, g])
    needed = 0.5  # radians still to turn, seen from the left arm
    obs, _ = env.reset(options={"task": one_task(s, wrap(goal_rel - needed + ws.phi[0, s]), g, 0.7)})
    sin_l, cos_l = obs[7], obs[8]  # after x, y, theta (2), theta_g^rel (2), b
    assert (sin_l, cos_l) == pytest.approx((math.sin(needed), math.cos(needed)), abs=1e-5)
    bumps_left = obs[13 : 13 + TURN_BINS]
    assert np.argmax(bumps_left) == round(needed / (2 * math.pi) * TURN_BINS) % TURN_BINS
