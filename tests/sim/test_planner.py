"""The planner is exact: it matches brute-force enumeration, and as a policy it always succeeds."""

import numpy as np
import pytest

from dualarm_sim.envs import HandoverAEnv, HandoverBEnv
from dualarm_sim.envs.tasks import evaluation_tasks
from dualarm_sim.experiments.evaluation import EvalSettings, evaluate
from dualarm_sim.task import dynamics
from dualarm_sim.task.dynamics import Rules
from dualarm_sim.task.kinematics import angle_error, wrap
from dualarm_sim.task.planner import Planner, PlannerPolicy
from dualarm_sim.task.workspace import workspace_for


def _expand(ws, rules, step, pos, theta, arm, goal, goal_x):
    """Every state one executed non-final move away (all 2M actions, same-arm repeats included)."""
    n_move = 2 * len(ws.mutual)
    actions = np.tile(np.arange(n_move), len(pos))
    rep = lambda v: np.repeat(v, n_move)  # noqa: E731
    tr = step(
        ws, rules, rep(pos), rep(theta), rep(arm), np.full(len(actions), goal), np.full(len(actions), goal_x), actions
    )
    keep = tr.moved & ~tr.terminated
    return tr.pos[keep], tr.theta[keep], tr.arm[keep]


def brute_force_b(ws, rules, start, theta, goal, goal_theta, max_moves):
    """(fewest moves, smallest final error at that count) by enumerating every action sequence."""
    m = len(ws.mutual)
    pos, th, arm = np.array([start]), np.array([theta]), np.array([dynamics.NO_ARM])
    for depth in range(1, max_moves + 1):
        errors = []
        for final in (2 * m, 2 * m + 1):
            n = len(pos)
            tr = dynamics.step_b(ws, rules, pos, th, arm, np.full(n, goal), np.full(n, goal_theta), np.full(n, final))
            errors.extend(angle_error(tr.theta, goal_theta, rules.period)[tr.outcome == dynamics.CR])
        if errors:
            return depth, min(errors)
        pos, th, arm = _expand(ws, rules, dynamics.step_b, pos, th, arm, goal, goal_theta)
    return None


def brute_force_a(ws, rules, final_arm, start, theta, goal, goal_rel, max_moves):
    def step(ws_, rules_, *args):
        return dynamics.step_a(ws_, rules_, final_arm, *args)

    pos, th, arm = np.array([start]), np.array([theta]), np.array([dynamics.NO_ARM])
    for depth in range(1, max_moves + 1):
        ready = dynamics.final_ready(ws, rules, final_arm, pos, th, goal_rel)
        if ready.any():
            return depth, float(np.min(angle_error(th[ready] - ws.phi[final_arm, pos[ready]], goal_rel)))
        pos, th, arm = _expand(ws, rules, step, pos, th, arm, goal, goal_rel)
    return None


@pytest.fixture(scope="module")
def coarse(coarse_cell):
    ws = workspace_for(coarse_cell)
    assert 8 <= len(ws.mutual) <= 40  # small enough to enumerate, large enough to be interesting
    return ws, Rules.from_config(coarse_cell)


def _same(plan, brute):
    if brute is None:
        return plan is None
    return plan is not None and plan.n_moves == brute[0] and plan.error == pytest.approx(brute[1], abs=1e-9)


def test_planner_equals_brute_force_for_architecture_b(coarse):
    ws, rules = coarse
    planner = Planner(ws, rules, max_moves=3)
    tasks, _ = evaluation_tasks(ws, "b", seed=7, n=60)
    found = set()
    for i in range(len(tasks)):
        args = int(tasks.start[i]), float(tasks.theta[i]), int(tasks.goal[i]), float(tasks.goal_theta[i])
        plan, brute = planner.solve_b(*args), brute_force_b(ws, rules, *args, max_moves=3)
        assert _same(plan, brute), (i, plan, brute)
        found.add(brute[0] if brute else None)
    assert {2, 3, None} <= found  # the sample exercised several plan lengths and "no plan"


def test_planner_equals_brute_force_for_architecture_a(coarse):
    ws, rules = coarse
    planner = Planner(ws, rules, max_moves=3)
    tasks, finals = evaluation_tasks(ws, "a", seed=8, n=60)
    found = set()
    for i in range(len(tasks)):
        f, g = int(finals[i]), int(tasks.goal[i])
        goal_rel = float(wrap(tasks.goal_theta[i] - ws.phi[f, g]))
        start, theta = int(tasks.start[i]), float(tasks.theta[i])
        plan = planner.solve_a(start, theta, f, goal_rel, g)
        brute = brute_force_a(ws, rules, f, start, theta, g, goal_rel, max_moves=3)
        assert _same(plan, brute), (i, plan, brute)
        found.add(brute[0] if brute else None)
    assert {2, 3, None} <= found


def test_plans_replayed_in_the_env_reach_the_goal_with_the_claimed_error():
    env = HandoverBEnv()
    ws = env.workspace
    planner = Planner(ws, env.core.rules)
    slot = {int(p): i for i, p in enumerate(ws.mutual)}
    m = len(ws.mutual)
    for seed in range(30):
        env.reset(seed=seed)
        s = env.state
        plan = planner.solve_b(s.pos, s.theta, s.goal, s.goal_theta)
        for k, (arm, dest) in enumerate(plan.moves):
            final = k == plan.n_moves - 1
            _, reward, terminated, _, info = env.step(2 * m + arm if final else arm * m + slot[dest])
            assert terminated == final
        assert info["outcome"] == "cr" and info["moves"] == plan.n_moves
        assert info["orientation_error"] == pytest.approx(plan.error, abs=1e-9)


@pytest.mark.parametrize("arch", ["a", "b"])
def test_planner_as_a_policy_solves_every_task(cell, arch):
    tasks, finals = evaluation_tasks(workspace_for(cell), arch, seed=2024, n=200)
    summary = evaluate(PlannerPolicy, arch, tasks, finals, cell).summary()
    assert summary["success_rate"] == 1.0
    assert summary["outcomes"]["cr"] == 200
    # Never more moves than the cap, and some tasks need several hand-overs.
    assert max(int(k) for k in summary["moves_histogram"]) <= 6
    assert summary["mean_moves"] > 2


def test_planner_policy_works_with_the_features_encoding():
    env = HandoverAEnv(final_robot="right", encoding="features")
    policy = PlannerPolicy(env)
    obs, _ = env.reset(seed=5)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        done = terminated or truncated
    assert info["outcome"] == "cr"


def test_a_planner_with_a_margin_keeps_its_final_yaw_inside_it_and_succeeds_more_in_a_noisy_cell(cell):
    import functools
    import math

    from dualarm_sim.task.noise import NoiseProfile, Placement, PlacementPerArm, Sensor

    env = HandoverBEnv()
    margin = math.radians(3.0)
    plain, careful = PlannerPolicy(env), PlannerPolicy(env, margin=margin)
    tol = env.core.rules.tolerance
    longer = 0
    for seed in range(40):
        env.reset(seed=seed)
        short, kept = plain.plan(), careful.plan()
        assert kept.error <= tol - margin or kept.n_moves == short.n_moves and kept.error <= tol
        assert kept.n_moves >= short.n_moves
        longer += kept.n_moves > short.n_moves
    assert longer >= 1  # the margin costs moves on some tasks
    # A cell whose placements turn the block by 2 deg (1 sigma): the margin is what the noise takes.
    arm = Placement(position_std_mm=1.0, yaw_std_deg=2.0)
    noise = NoiseProfile(PlacementPerArm(arm, arm), Sensor(0.5, 0.5), "test")
    tasks, finals = evaluation_tasks(workspace_for(cell), "b", seed=3, n=300)
    rates = [
        evaluate(factory, "b", tasks, finals, cell, EvalSettings(noise=noise), seed=3).summary()["success_rate"]
        for factory in (PlannerPolicy, functools.partial(PlannerPolicy, margin=margin))
    ]
    assert rates[1] > rates[0] + 0.03, rates
    with pytest.raises(ValueError, match="margin must lie in"):
        PlannerPolicy(env, margin=tol)
