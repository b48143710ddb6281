"""Domain randomization: presets, variations from seeds, each group changing the physics, the fitted noise."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from dualarm_sim.envs.physics import HandoverPhysicsBEnv
from dualarm_sim.envs.tasks import evaluation_tasks
from dualarm_sim.errors import ConfigError
from dualarm_sim.experiments.evaluation import EvalSettings, evaluate, evaluate_parallel
from dualarm_sim.perception.eye import OBSERVATION_FRAMES
from dualarm_sim.physics import simulation
from dualarm_sim.physics.check import check_move
from dualarm_sim.physics.randomization import PARAMETERS, Preset, apply_to_model, load_preset, true_config
from dualarm_sim.physics.simulation import PhysicsCell, randomized_cell
from dualarm_sim.sensing.noise_fit import (
    MoveErrors,
    fit_profile,
    held_out_check,
    held_out_misses,
    held_out_samples,
    sample_errors,
)
from dualarm_sim.task.noise import NoiseProfile, Placement, PlacementPerArm, Sensor
from dualarm_sim.task.planner import PlannerPolicy
from dualarm_sim.task.workspace import workspace_for

PICK, PLACE = np.array([-0.04, 0.04]), np.array([0.02, -0.01])


def variation(**fixed) -> Preset:
    """A preset that fixes the named parameters (dots written as double underscores)."""
    from dualarm_sim.physics.randomization import Distribution

    return Preset("test", {k.replace("__", "."): Distribution("fixed", value=v) for k, v in fixed.items()})


def test_the_same_seed_gives_the_same_variation_and_another_seed_another_within_range():
    wide = load_preset("wide")
    a, b = wide.draw(np.random.default_rng(5)), wide.draw(np.random.default_rng(5))
    c = wide.draw(np.random.default_rng(6))
    assert a == b and a != c
    for seed in range(30):
        v = wide.draw(np.random.default_rng(seed))
        for name, dist in wide.distributions.items():
            lo, hi = dist.support
            assert all(lo <= x <= hi for x in v[name]), name
            assert len(v[name]) == PARAMETERS[name].count


@pytest.mark.physics
def test_the_same_seed_gives_the_same_randomized_episode():
    def episode(seed):
        env = HandoverPhysicsBEnv(randomize="nominal")
        policy = PlannerPolicy(env)
        obs, info = env.reset(seed=seed)
        trace = [obs]
        for _ in range(2):
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            trace.append(obs)
            if terminated or truncated:
                break
        return np.array(trace), info["variation"]

    (t1, v1), (t2, v2), (_, v3) = episode(4), episode(4), episode(5)
    assert np.array_equal(t1, t2) and v1 == v2
    assert v1 != v3


@pytest.mark.physics
def test_a_base_calibration_offset_shifts_the_placed_pose_by_the_expected_amount(cell):
    offset_deg = 2.0
    v = variation(servo__calibration_offset_deg=0.0).draw(np.random.default_rng(0))
    values = dict(v.values)
    values["servo.calibration_offset_deg"] = (offset_deg,) + (0.0,) * 9  # the left base servo only
    shifted = type(v)("test", values)
    exact = check_move(PhysicsCell(cell), 0, PICK, PLACE, 0.0)
    off = check_move(PhysicsCell(cell, truth=true_config(cell, shifted)), 0, PICK, PLACE, 0.0)
    # The whole arm turns by the offset: the block is put down rotated about the left base by that much.
    base = np.array([cell.bases.left.x, cell.bases.left.y])
    angle = math.atan2(*(off.result.after.xy - base)[::-1]) - math.atan2(*(exact.result.after.xy - base)[::-1])
    assert math.degrees(angle) == pytest.approx(offset_deg, abs=0.3)


@pytest.mark.physics
def test_each_group_changes_the_physics(cell):
    """Servos, geometry, contact: each moves the placed block or breaks the grasp; appearance changes colours.

    Through the env's path: the nominal model compiled once, recomposed only where the MJCF must change."""
    nominal = PhysicsCell(cell)
    exact = check_move(nominal, 0, PICK, PLACE, 0.0).result
    rng = np.random.default_rng(0)
    cases = {
        "servos": variation(servo__deadband_us=40.0),
        "servo calibration": variation(servo__calibration_offset_deg=2.0),
        "servo strength": variation(servo__torque_scale=0.3),
        "geometry": variation(geometry__base_offset_mm=4.0),
        "contact": variation(contact__finger_friction=0.002, contact__toothpick_friction=0.002),
    }
    for group, preset in cases.items():
        v = preset.draw(rng)
        r = check_move(randomized_cell(cell, v, nominal.scene), 0, PICK, PLACE, 0.0).result
        moved = np.linalg.norm(r.after.xy - exact.after.xy)
        assert moved > 1e-3 or not r.lifted, group
    v = variation(appearance__block_rgb=0.3, appearance__table_rgb=0.05).draw(rng)
    sim = PhysicsCell(cell)
    before = sim.model.geom_rgba[sim.scene.block_geom].copy()
    apply_to_model(sim.model, sim.data, sim.scene, v)
    assert np.all(sim.model.geom_rgba[sim.scene.block_geom, :3] >= np.minimum(before[:3] + 0.3, 1.0) - 1e-6)
    table = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    material = sim.model.mat_rgba[sim.model.geom_matid[table], :3]  # the table's own colour, shifted
    assert np.allclose(sim.model.geom_rgba[table, :3], np.minimum(material + 0.05, 1.0))


@pytest.mark.physics
@pytest.mark.parametrize("height_mm", [-3.0, 2.5])
def test_a_table_raised_or_lowered_is_where_the_block_stands_and_the_camera_sees_it(cell, height_mm):
    true_cell = randomized_cell(cell, variation(geometry__table_height_mm=height_mm).draw(np.random.default_rng(0)))
    true_cell.reset(PICK, 0.3)
    block_z = true_cell.data.qpos[true_cell.scene.block_qpos + 2]
    assert abs(block_z - 1e-3 * height_mm) < 0.2e-3  # it rests on the table as it really is
    table = mujoco.mj_name2id(true_cell.model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    assert abs(true_cell.data.geom_xpos[table][2] - 1e-3 * height_mm) < 1e-9  # what contacts and the camera use


@pytest.mark.physics
def test_an_observation_averages_the_cameras_frames_of_the_settled_block(cell):
    """Unfitted, the sensing model takes the preset's sensing noise as one frame's; the policy sees the mean of
    OBSERVATION_FRAMES of them."""
    per_frame = 4.0  # mm and deg
    env = HandoverPhysicsBEnv(
        config=cell, randomize=variation(sensing__position_noise_mm=per_frame, sensing__yaw_noise_deg=per_frame)
    )
    xy_err, yaw_err = [], []
    for seed in range(60):
        env.reset(seed=seed)
        xy, yaw, _ = env.measured()
        truth = env.cell.block_pose()
        xy_err.append(1e3 * (xy - truth.xy))
        yaw_err.append(math.degrees(float(np.angle(np.exp(1j * (yaw - truth.yaw))))))
    expected = per_frame / math.sqrt(OBSERVATION_FRAMES)
    # 120 (and 60) draws: their standard deviation lies within 25 % of sigma, far from one frame's.
    assert np.std(xy_err) == pytest.approx(expected, rel=0.25)
    assert np.std(yaw_err) == pytest.approx(expected, rel=0.3)


def test_bad_presets_are_clear_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    cases = {
        '[servo.deadband]\ndist = "fixed"\nvalue = 1\n': "unknown parameter 'servo.deadband'",
        '[servo.deadband_us]\ndist = "uniform"\nlow = 5\nhigh = 1\n': "low 5 is above high 1",
        '[servo.deadband_us]\ndist = "normal"\nmean = 4\nstd = 2\n': r"outside what is physical",
        '[contact.finger_friction]\ndist = "uniform"\nlow = -0.1\nhigh = 1\n': r"\[-0.1, 1\] mu, outside",
        '[servo.deadband_us]\ndist = "gauss"\n': "dist must be fixed, uniform or normal",
        '[servo.deadband_us]\ndist = "normal"\nmean = 4\nstd = -1\nlow = 0\nhigh = 9\n': "std must not be negative",
        '[servo.deadband_us]\ndist = "normal"\nmean = 4\nstd = [1, 2]\nlow = 0\nhigh = 9\n': "a number or 1 finite",
        '[servo.calibration_offset_deg]\ndist = "uniform"\nlow = [0, 1]\nhigh = 2\n': "must be a finite number",
    }
    for text, message in cases.items():
        bad.write_text(text)
        with pytest.raises(ConfigError, match=message):
            load_preset(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_preset(tmp_path / "none_such")
    assert load_preset("none").distributions == {}


def test_a_normal_may_give_each_value_its_own_spread(tmp_path):
    # An identified cell's zeros: the bases' known to a tenth of a degree, the wrists' to a half.
    spreads = [0.1, 0.3, 0.15, 0.45, 0.3, 0.1, 0.3, 0.15, 0.45, 0.3]
    path = tmp_path / "identified.toml"
    path.write_text(
        '[servo.calibration_offset_deg]\ndist = "normal"\nmean = 0.0\n'
        f"std = {spreads}\nlow = {[-3 * s for s in spreads]}\nhigh = {[3 * s for s in spreads]}\n"
    )
    preset, rng = load_preset(path), np.random.default_rng(0)
    zeros = np.array([preset.draw(rng).values["servo.calibration_offset_deg"] for _ in range(4000)])
    np.testing.assert_allclose(zeros.std(axis=0), spreads, rtol=0.06)
    assert np.all(np.abs(zeros) <= 3 * np.array(spreads) + 1e-12)


def _synthetic(profile: NoiseProfile, n: int, seed: int) -> MoveErrors:
    rng = np.random.default_rng(seed)
    arm = rng.integers(0, 2, n)
    turn = rng.uniform(-1.2, 1.2, n)
    pos, yaw = sample_errors(profile, arm, turn, rng)
    placed = rng.random(n) >= profile.miss_probability(arm)
    return MoveErrors(arm, turn, pos, yaw, placed)


def test_the_fitted_profile_reproduces_a_known_synthetic_noise():
    truth = NoiseProfile(
        PlacementPerArm(Placement(2.0, 1.0, 0.03, 0.05, 0.05, 10.0), Placement(4.0, 0.5, 0.08, 0.2, 0.03, 14.0)),
        Sensor(0.0, 0.0),
        "truth",
    )
    fitted = fit_profile(_synthetic(truth, 6000, 0), load_preset("none"), "fitted")
    for side in ("left", "right"):
        t, f = getattr(truth.placement, side), getattr(fitted.placement, side)
        assert f.position_std_mm == pytest.approx(t.position_std_mm, rel=0.05)
        assert f.yaw_std_deg == pytest.approx(t.yaw_std_deg, rel=0.15, abs=0.1)
        assert f.yaw_std_per_turn == pytest.approx(t.yaw_std_per_turn, abs=0.01)
        assert f.miss_probability == pytest.approx(t.miss_probability, abs=0.025)
        assert f.yaw_tail_probability == pytest.approx(t.yaw_tail_probability, abs=0.015)
        assert f.yaw_tail_std_deg == pytest.approx(t.yaw_tail_std_deg, rel=0.2)
    held = _synthetic(truth, 400, 1)
    misses = held_out_misses(fitted, held)
    assert misses["physics"] == pytest.approx(misses["model"], abs=0.04)
    good = held_out_check(held_out_samples(fitted, held, 2))
    wrong = NoiseProfile(PlacementPerArm(Placement(8.0, 4.0, 0.0), Placement(8.0, 4.0, 0.0)), Sensor(0, 0), "x")
    bad = held_out_check(held_out_samples(wrong, held, 2))
    for key in good:
        assert good[key]["ks_statistic"] < 0.1 < bad[key]["ks_statistic"]


@pytest.mark.physics
def test_a_process_pool_gives_the_same_episodes_as_one_process(cell):
    tasks, _ = evaluation_tasks(workspace_for(cell), "b", 3, 4)
    physics = EvalSettings("physics", randomize=load_preset("nominal"))
    one = evaluate(PlannerPolicy, "b", tasks, None, cell, physics, seed=3)
    two = evaluate_parallel(PlannerPolicy, "b", tasks, None, cell, dataclasses.replace(physics, workers=2), seed=3)
    assert [e.outcome for e in one.episodes] == [e.outcome for e in two.episodes]
    assert [e.orientation_error for e in one.episodes] == [e.orientation_error for e in two.episodes]


@pytest.mark.physics
def test_ray_gives_the_same_episodes_as_the_local_pool(cell):
    """`--ray`: the same chunks, seeded the same, on a local Ray instance (two CPUs)."""
    ray = pytest.importorskip("ray")
    tasks, _ = evaluation_tasks(workspace_for(cell), "b", 3, 4)
    physics = EvalSettings("physics", randomize=load_preset("nominal"))
    local = evaluate_parallel(PlannerPolicy, "b", tasks, None, cell, dataclasses.replace(physics, workers=2), seed=3)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        on_ray = evaluate_parallel(
            PlannerPolicy, "b", tasks, None, cell, dataclasses.replace(physics, ray="auto"), seed=3
        )
    finally:
        ray.shutdown()
    assert [(e.outcome, e.moves, e.orientation_error) for e in on_ray.episodes] == [
        (e.outcome, e.moves, e.orientation_error) for e in local.episodes
    ]


@pytest.mark.physics
def test_a_move_that_diverges_is_retried_at_smaller_steps_and_else_counts_as_unstable_nf(cell, monkeypatch):
    """MuJoCo's state blown up halfway through each move at the cell's own timestep, as a diverging step
    leaves it (no cell in the parameters' physical ranges diverges since the model's constants follow
    its randomized fields; a feather block at 2 ms did before)."""
    tasks, _ = evaluation_tasks(workspace_for(cell), "b", 0, 2)
    move = PhysicsCell._pick_and_place

    def diverging_at_the_cells_timestep(self, *args):
        start = self.data.time

        def blow_up(data):
            if self.model.opt.timestep == cell.physics.timestep and data.time - start > 1.0:
                data.qvel[:] = 1e6

        self.on_step = blow_up
        try:
            return move(self, *args)
        finally:
            self.on_step = None

    monkeypatch.setattr(PhysicsCell, "_pick_and_place", diverging_at_the_cells_timestep)

    def run():
        # A randomized run: the nominal cell's divergence is a bug.
        return evaluate(PlannerPolicy, "b", tasks, None, cell, EvalSettings("physics", randomize=load_preset("none")))

    assert [e.outcome for e in run().episodes] == ["cr", "cr"]  # the diverging moves were rerun at 1 ms or less
    monkeypatch.setattr(simulation, "MIN_TIMESTEP", cell.physics.timestep)  # no smaller step to retry at
    result = run()
    assert [e.outcome for e in result.episodes] == ["nf", "nf"] and all(e.unstable for e in result.episodes)
    assert result.summary()["unstable_episodes"] == 2 and result.summary()["success_rate"] == 0.0
