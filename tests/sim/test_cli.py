"""The CLI as a user drives it: subprocesses, JSON on stdout, one-line errors."""

import json
import os
import subprocess
import sys

import pytest
from cli_process import dualarm

from dualarm_sim.config import DEFAULT_CELL_PATH


def test_workspace_json_gives_the_four_sizes_and_writes_the_picture(tmp_path):
    proc = dualarm("workspace", "--json", "--out", "ws.png", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)  # stdout holds exactly one JSON object
    assert out["union"] == out["left"] + out["right"] - out["mutual"] > 0
    png = tmp_path / "ws.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_workspace_follows_another_cell(tmp_path):
    nominal = json.loads(dualarm("workspace", "--json", cwd=tmp_path).stdout)
    path = tmp_path / "closer.toml"
    path.write_text(DEFAULT_CELL_PATH.read_text().replace("x = -0.21", "x = -0.18").replace("x = 0.21", "x = 0.18"))
    moved = json.loads(dualarm("workspace", "--json", "--config", str(path), cwd=tmp_path).stdout)
    assert moved["mutual"] > nominal["mutual"]  # bases closer together share more of the table


@pytest.mark.parametrize("arch", ["a", "b"])
def test_plan_episodes_json_reports_success_moves_and_latency(tmp_path, arch):
    proc = dualarm("plan", "--episodes", "40", "--seed", "3", "--arch", arch, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["episodes"] == 40 and out["success_rate"] == 1.0
    assert sum(out["moves_histogram"].values()) == 40
    assert 1 <= out["mean_moves"] <= 6
    assert 0 < out["latency_ms"]["p50"] <= out["latency_ms"]["p99"]


def test_plan_single_query_prints_the_moves(tmp_path):
    proc = dualarm("plan", "--start", "0,100,0", "--goal", "-150,-150,90", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["found"] and out["n_moves"] == len(out["moves"])
    assert out["moves"][-1]["to_mm"] == [-150.0, -150.0]
    assert abs(((out["moves"][-1]["yaw_deg"] - 90 + 180) % 360) - 180) <= 5.0


def test_plan_to_an_unreachable_goal_is_a_one_line_error(tmp_path):
    proc = dualarm("plan", "--start", "0,100,0", "--goal", "0,900,0", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--goal (0, 900) mm is not a point of M'" in proc.stderr


def test_bench_json_has_the_documented_keys(tmp_path):
    proc = dualarm("bench", "--quick", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out) >= {"env_step_us", "batched_steps_per_s", "planner_p50_ms", "planner_p99_ms"}
    assert set(out) >= {"sensing_rendered_to_model", "sensing_rendered_to_model_cpu", "camera_calibration_s"}
    # Every figure is a positive number; a figure per config is a table of them.
    figures = [v for v in out.values() if not isinstance(v, dict)]
    figures += [x for v in out.values() if isinstance(v, dict) for x in v.values()]
    assert figures and all(v > 0 for v in figures)


@pytest.mark.physics
def test_compare_reports_the_four_envs_and_records_the_randomized_physics(tmp_path):
    proc = dualarm(
        "compare",
        "--policy",
        "planner",
        "--episodes",
        "3",
        "--seed",
        "2",
        "--workers",
        "2",
        "--json",
        "--perturb",
        "0.5",
        "--out",
        "cmp",
        "--record",
        "wide.rrd",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for env in ("kinematic", "kinematic_randomized", "physics_nominal", "physics_wide", "physics_perturbed"):
        assert {"success_rate", "mean_moves", "orientation_error_deg", "outcomes"} <= set(out[env])
        assert sum(out[env]["outcomes"].values()) == 3
    assert out["kinematic"]["success_rate"] == 1.0  # the planner is exact in its own model
    # Closed loop: moved blocks and changed goals cost moves, not the task.
    assert out["physics_perturbed"]["success_rate"] == 1.0
    assert out["physics_perturbed"]["mean_moves"] > out["physics_nominal"]["mean_moves"]
    assert (tmp_path / "cmp" / "compare.png").stat().st_size > 10_000
    verify = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(tmp_path / "wide.rrd")], capture_output=True, text=True
    )
    assert verify.returncode == 0, verify.stderr


def test_sweep_shows_success_falling_with_the_servo_calibration_error(tmp_path):
    proc = dualarm(
        "sweep",
        "--policy",
        "planner",
        "--param",
        "servo.calibration_offset_deg",
        "--values",
        "0",
        "3",
        "--episodes",
        "2",
        "--seed",
        "0",
        "--workers",
        "2",
        "--json",
        "--out",
        "sw",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert [p["value"] for p in out["points"]] == [0.0, 3.0] and out["unit"] == "deg"
    zero, three = out["points"]
    assert zero["success_rate"] == 1.0 and three["success_rate"] < 1.0  # every servo 3 deg off misses grasps
    assert (tmp_path / "sw" / "sweep.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    "param, value, message",
    [
        ("servo.nonesuch", "1", "unknown parameter 'servo.nonesuch'"),
        ("contact.finger_friction", "-1", "outside what is physical"),
    ],
)
def test_sweep_of_a_bad_parameter_or_value_is_a_one_line_error(tmp_path, param, value, message):
    proc = dualarm("sweep", "--policy", "planner", "--param", param, "--values", value, "--episodes", "1", cwd=tmp_path)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr


def test_closed_loop_in_the_kinematic_env_is_a_one_line_error(tmp_path):
    proc = dualarm("eval", "--policy", "planner", "--episodes", "2", "--closed-loop", cwd=tmp_path)
    assert proc.returncode == 2 and "--env physics" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "policy, margin, message",
    [("random", "2", "--margin is the planner's"), ("planner", "5", "inside the cell's orientation tolerance")],
)
def test_a_margin_for_another_policy_or_past_the_tolerance_is_a_one_line_error(tmp_path, policy, margin, message):
    proc = dualarm("eval", "--policy", policy, "--margin", margin, "--episodes", "2", cwd=tmp_path)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr


def test_compare_with_a_bad_preset_is_a_one_line_error(tmp_path):
    proc = dualarm("compare", "--policy", "planner", "--episodes", "2", "--preset", "nonesuch", cwd=tmp_path)
    assert proc.returncode == 2 and "nonesuch" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.physics
def test_demo_on_tiny_counts_measures_and_writes_what_it_says(tmp_path):
    proc = dualarm(
        "demo",
        "--episodes",
        "20",
        "--physics-moves",
        "2",
        "--physics-episodes",
        "1",
        "--compare-episodes",
        "1",
        "--vision-poses",
        "2",
        "--identify-poses",
        "3",
        "--out",
        "d",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads((tmp_path / "d" / "demo.json").read_text())
    assert out["workspace"]["mutual"] > 0 and all(s["success_rate"] == 1.0 for s in out["planner"])
    for loop in ("open loop", "closed loop"):
        assert set(out["compare"][f"arch_b, {loop}"]) >= {"kinematic", "physics_wide", "physics_perturbed"}
    # Every shipped policy, plain and randomized, noise-free and on the noise the randomized ones trained for.
    robust = out["robust"]["runs"]
    assert set(robust) == {"arch_a", "arch_a_randomized", "arch_b", "arch_b_randomized"}
    assert out["robust"]["noise"] == "wide_closed_loop"
    assert all(run["clean"]["episodes"] == run["noise"]["episodes"] == 20 for run in robust.values())
    assert any(run["noise"]["success_rate"] < run["clean"]["success_rate"] for run in robust.values())
    # The virtual camera was mounted 12, -8, 15 mm off; the demo's calibration finds it.
    assert out["camera"]["found_mm"] == pytest.approx(out["camera"]["offset_mm"], abs=1.5)
    assert (tmp_path / "d" / "camera.toml").is_file() and (tmp_path / "d" / "workspace.png").is_file()
    assert out["vision"]["poses"] == 2 and (tmp_path / "d" / "vision_check.png").is_file()
    # The bring-up: every doctor check passes on the virtual cell, and identify fits it and scores the fit. How
    # well it fits is tests/sim/test_identification.py's: 3 poses of servos at the published 1.1 deg repeatability
    # leave zeros 2-3 deg off.
    bring_up = out["bring_up"]
    assert bring_up["doctor"]["ok"] and bring_up["doctor"]["passed"] == bring_up["doctor"]["checks"]
    found = bring_up["identify"]
    assert found["poses"] == 3 and 0.0 < found["servo_zero_error_deg_max"] < 10.0 and 0.0 < found["cell_time_s"] < 60.0
    assert (tmp_path / "d" / "identify" / "cell.toml").is_file()
    assert "dualarm demo: what was measured and written" in proc.stdout


@pytest.mark.render
def test_a_rendering_command_runs_on_a_machine_without_a_display_or_mujoco_gl(tmp_path):
    # What a user on a headless server types: no DISPLAY, MUJOCO_GL unset (GLFW, mujoco's default, fails there).
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    argv = ["vision-check", "--preset", "wide", "--poses", "1", "--json", "--out", "vc.png"]
    proc = dualarm(*argv, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["poses"] == 1 and (tmp_path / "vc.png").is_file()
