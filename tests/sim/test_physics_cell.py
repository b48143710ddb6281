"""The physics cell run open loop: servos, pick-and-place by contact, the physics envs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dualarm_sim.envs.physics import HandoverPhysicsAEnv, HandoverPhysicsBEnv
from dualarm_sim.envs.tasks import Tasks, evaluation_tasks
from dualarm_sim.experiments.evaluation import EvalSettings, evaluate
from dualarm_sim.physics.check import check_move, grasp_succeeded
from dualarm_sim.physics.randomization import load_preset
from dualarm_sim.physics.servo import ArmServos
from dualarm_sim.physics.simulation import PhysicsCell, PhysicsError
from dualarm_sim.task import moves
from dualarm_sim.task.kinematics import base_yaw, wrap
from dualarm_sim.task.planner import PlannerPolicy
from dualarm_sim.task.workspace import reach_map, workspace_for

pytestmark = pytest.mark.physics

PICK, PLACE = np.array([-0.04, 0.04]), np.array([0.02, -0.01])  # both in M'_L, 16 degrees of base turn apart


@pytest.fixture(scope="module")
def physics(cell):
    return PhysicsCell(cell)


def with_servo(cell, **changes):
    servo = dataclasses.replace(cell.physics.servo, **changes)
    return dataclasses.replace(cell, physics=dataclasses.replace(cell.physics, servo=servo))


def test_a_nominal_move_carries_the_block_with_the_gripper_and_puts_it_down_flat(physics):
    checked = check_move(physics, 0, PICK, PLACE, yaw=0.3)
    r = checked.result
    assert r.lifted and not r.fallen and grasp_succeeded(r, physics.config.task.grid_spacing)
    turn = base_yaw(np.array([-0.21, 0.0]), PLACE) - base_yaw(np.array([-0.21, 0.0]), PICK)
    assert abs(math.degrees(turn)) > 10  # the move really turns the base
    # The block keeps its yaw relative to the gripper: it turned with the base.
    assert abs(math.degrees(checked.yaw_error)) < 1.0
    assert checked.position_error < 0.003
    assert math.degrees(r.after.tilt) < 2.0 and abs(r.after.height) < 0.001  # landed flat on the table
    assert r.slip < 0.002


def test_the_grasp_is_friction_a_slippery_toothpick_is_not_carried(cell):
    slippery = PhysicsCell(cell)
    model = slippery.copy_model()
    weak = 0.3 * model.body_mass[slippery.scene.block_body] * 9.81 / (2 * cell.physics.servo.gripper_force)
    for geom in (*slippery.scene.finger_geoms.ravel(), slippery.scene.toothpick_geom):
        model.geom_friction[geom, 0] = weak  # well below what two 4 N pads need to hold 7 g
    r = check_move(slippery, 0, PICK, PLACE, yaw=0.3).result
    assert not r.lifted
    assert not grasp_succeeded(r, cell.task.grid_spacing)
    assert np.linalg.norm(r.after.xy - PICK) < np.linalg.norm(r.after.xy - PLACE)  # left behind


def test_pulses_are_quantised_to_one_microsecond(cell):
    servos = ArmServos(cell, 0, np.zeros(5))
    us = 1.0 / servos.us_per_rad  # one microsecond of servo travel, rad (0.09 deg)
    target = np.array([(191 + 0.4) * us, 1.2, -1.0, -0.2, 0.0])  # the base 0.4 us past pulse 1500 + 191
    ramp = servos.command(target)
    assert ramp.pulses.dtype.kind == "i"
    # The reached setpoint is the nearest whole pulse's angle, not the target.
    assert ramp.pulses[0] == 1500 + 191
    assert target[0] - ramp.end[0] == pytest.approx(0.4 * us, abs=1e-9)
    assert ramp.duration == pytest.approx(np.abs(ramp.end - ramp.start).max() / cell.physics.servo.speed)


def test_deadband_stops_the_servo_short_by_half_of_it_in_physics(cell):
    """Base joint (no gravity load about z): the reached angle moves by deadband/2 towards where it came from."""

    def reached(config):
        sim = PhysicsCell(config)
        sim.reset(np.array([0.1, 0.25]), 0.0)
        park = moves.park_pose(config, 0)
        target = park + np.array([math.radians(30.0), 0, 0, 0, 0])
        sim._segment(0, moves.Segment("turn", target, config.arm.gripper_opening), "test")
        sim._run(0.5, "test")
        return sim.data.qpos[sim.scene.joint_qpos[0, 0]], target[0]

    exact, target = reached(cell)
    banded, _ = reached(with_servo(cell, deadband_us=8.0))
    us = cell.servos.travel / (cell.servos.pulse_max_us - cell.servos.pulse_min_us)
    assert abs(exact - target) < math.radians(0.1)  # the nominal servo gets there
    assert exact - banded == pytest.approx(4.0 * us, abs=math.radians(0.03))  # 4 us short, from below


def test_a_pulse_sent_again_does_not_move_a_servo_with_a_deadband_and_move_noise(cell):
    # A held joint is re-sent its pulse by every segment of a move (descend, grip, lift): a real servo's
    # controller sees no error and stays, it does not draw a new position.
    servos = ArmServos(with_servo(cell, deadband_us=8.0, move_noise=math.radians(1.0)), 0, np.zeros(5))
    rng = np.random.default_rng(0)
    for target in np.random.default_rng(1).uniform(-1.0, 1.0, (50, 5)):
        first = servos.command(target, rng).end
        again = servos.command(target, rng)
        np.testing.assert_array_equal(again.end, first)
        assert again.duration == 0.0


def test_a_reversal_smaller_than_the_lash_leaves_the_shaft_where_it_was(cell):
    # Gear play: the motor turns back through the gap before it pushes the shaft again. A shaft that jumped
    # to the far side of the play on any reversal moved the wrong way on a small correction.
    lash = math.radians(1.0)
    mid = ArmServos(cell, 0, np.zeros(5)).mid  # each joint's middle, inside its travel
    servos = ArmServos(with_servo(cell, backlash=lash), 0, mid)
    forward = servos.command(mid + 0.1).end
    np.testing.assert_allclose(forward, servos.angle_of(servos.pulse_of(mid + 0.1)) - 0.5 * lash)
    small = servos.command(mid + 0.1 - 0.6 * lash).end  # back by less than the play
    np.testing.assert_allclose(small, forward, atol=1e-12)
    large = servos.command(mid + 0.1 - 3 * lash).end  # back by more: pushed from the other side
    np.testing.assert_allclose(large, servos.angle_of(servos.pulse_of(mid + 0.1 - 3 * lash)) + 0.5 * lash)


def test_a_calibration_offset_turns_the_joint_by_that_much(cell):
    offsets = dataclasses.replace(cell.physics.servo.calibration_offset, left=(math.radians(2.0), 0, 0, 0, 0))
    servos = ArmServos(with_servo(cell, calibration_offset=offsets), 0, np.zeros(5))
    nominal = ArmServos(cell, 0, np.zeros(5))
    target = np.array([0.2, 1.0, -1.0, 0.0, 0.0])
    assert servos.command(target).end[0] - nominal.command(target).end[0] == pytest.approx(math.radians(2.0))


def test_physics_env_with_the_planner_reaches_the_goal_on_fixed_tasks(cell):
    env = HandoverPhysicsBEnv()
    tasks, _ = evaluation_tasks(workspace_for(cell), "b", 7, 4)
    policy = PlannerPolicy(env)
    for i in range(len(tasks)):
        obs, info = env.reset(seed=i, options={"task": tasks[i]})
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            done = terminated or truncated
            assert env.observation_space.contains(obs)
        assert info["outcome"] == "cr", (i, info)
        assert info["sim_time_s"] > 1.0 and 0 < info["placement_error_mm"] < 10
        assert math.degrees(info["orientation_error"]) <= 5.0


def test_physics_env_observes_the_measured_pose_off_the_grid(cell):
    env = HandoverPhysicsAEnv("left", encoding="raw")
    obs, info = env.reset(seed=3)
    m = len(env.workspace.mutual)
    action = int(np.flatnonzero(info["action_mask"][: 2 * m])[0])
    obs, _, _, _, info = env.step(action)
    s = env.state
    grid = env.workspace.points[s.pos]
    assert np.allclose(obs[:2], grid + np.array(s.offset), atol=1e-6)  # where it lies, not the grid point
    assert 0 < np.linalg.norm(s.offset) < 0.01
    assert obs[2] == pytest.approx(s.theta, abs=1e-6)
    assert info["placement_error_mm"] == pytest.approx(1e3 * np.linalg.norm(s.offset), abs=1e-6)


def test_an_unstable_simulation_raises_the_projects_error_naming_the_move(cell):
    sim = PhysicsCell(cell)
    model = sim.copy_model()
    sim.reset(PICK, 0.0)
    model.actuator_gainprm[sim.scene.joint_actuators[0], 0] *= 1e6  # absurdly stiff servos
    model.actuator_biasprm[sim.scene.joint_actuators[0], 1] *= 1e6
    model.actuator_forcerange[:] = [-1e9, 1e9]
    with pytest.raises(PhysicsError, match=r"left arm.*\(-40, 40\) -> \(20, -10\) mm"):
        sim.pick_and_place(0, PICK, PLACE)
    assert model.opt.timestep == cell.physics.timestep  # after retrying at smaller steps


def test_an_unreachable_move_is_a_clear_error(cell):
    from dualarm_sim.errors import UnreachableError

    with pytest.raises(UnreachableError, match="left arm cannot hold the toothpick at \\(400.0, 0.0"):
        moves.pick_and_place(cell, 0, PICK, np.array([0.4, 0.0]))


def test_moves_sweep_at_the_clearance_height_and_keep_the_gripper_level(cell):
    segments = moves.pick_and_place(cell, 1, PLACE, PICK)
    for seg in segments[:-1]:
        assert abs(seg.q[1] + seg.q[2] + seg.q[3]) < 1e-9  # level
    names = [s.name for s in segments]
    assert names[0] == "approach" and names[-1] == "retreat" and names.count("descend") == 2
    assert wrap(moves.park_pose(cell, 1)[0]) == pytest.approx(math.pi / 2)  # right arm parked facing -y


def test_the_closed_loop_carries_on_when_the_block_or_the_goal_is_moved_by_hand(cell):
    env = HandoverPhysicsBEnv(perturb=0.6)
    policy = PlannerPolicy(env)
    seen = set()
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            before = env.state
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            done = terminated or truncated
            if "perturbed" in info:
                seen.add(info["perturbed"])
                after = env.state
                if info["perturbed"] == "goal":
                    assert after.goal != before.goal or after.goal_theta != before.goal_theta
                else:
                    assert after.arm == -1  # seen far from where its move put it: moved by no arm
                assert env.observation_space.contains(obs)
        assert info["outcome"] == "cr", (seed, info)
    assert seen == {"block", "goal"}


def test_a_goal_at_the_edge_of_the_reach_counts_as_reached_though_the_block_lands_just_past_it(cell):
    """Bases 3 mm off: the final move puts the block at (213, 215) mm, where no arm could take it again; the
    task is done, so that is success, not the `nf` of a block nobody can move on."""
    ws = workspace_for(cell)
    goal = int(np.argmin(np.linalg.norm(ws.points - [0.21, 0.21], axis=1)))
    start = int(np.argmin(np.linalg.norm(ws.points, axis=1)))
    env = HandoverPhysicsBEnv(config=cell, randomize=load_preset("none").with_fixed("geometry.base_offset_mm", 3.0))
    planner = PlannerPolicy(env)
    obs, info = env.reset(seed=0, options={"task": Tasks(*(np.array([v]) for v in (start, 0.0, goal, 0.0)))})
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(planner(obs, info))
        done = terminated or truncated
    assert not reach_map(cell)(info["block_xy"]).any()
    assert info["outcome"] == "cr", info


def test_a_final_move_whose_block_stayed_behind_reports_no_orientation_error_at_the_goal(cell):
    # Fingers that cannot hold the toothpick: the planner's one-move tasks end with the block where it was,
    # far from the goal. That is a crwa (a final move that missed), not "at the goal with the wrong yaw".
    tasks, _ = evaluation_tasks(workspace_for(cell), "b", 7, 40)
    env = HandoverPhysicsBEnv()
    one_move = [i for i in range(len(tasks)) if _planned_moves(env, tasks[i]) == 1][:2]
    assert one_move, "no one-move task among the 40"
    picked = tasks[np.array(one_move)]
    held = evaluate(PlannerPolicy, "b", picked, None, cell, EvalSettings("physics"))
    slipping = evaluate(PlannerPolicy, "b", picked, None, with_servo(cell, gripper_force=1e-4), EvalSettings("physics"))
    assert [e.outcome for e in held.episodes] == ["cr"] * len(one_move)
    assert all(e.at_goal for e in held.episodes) and held.summary()["orientation_error_deg"]["mean"] > 0
    assert [(e.outcome, e.at_goal) for e in slipping.episodes] == [("crwa", False)] * len(one_move)
    assert slipping.summary()["orientation_error_deg"] == {"mean": 0.0, "std": 0.0}


def _planned_moves(env, task) -> int:
    env.reset(seed=0, options={"task": task})
    plan = PlannerPolicy(env).plan()
    return -1 if plan is None else plan.n_moves
