"""`dualarm identify` on the virtual cell: the routine through the real backend (the SSC-32 driver on a pty, the
rendered camera), its files, and the same fit again from its log."""

from __future__ import annotations

import json
import math

import pytest

from dualarm_sim import cli
from dualarm_sim.config import DEFAULT_CELL_PATH, load_config
from dualarm_sim.physics.randomization import load_preset

pytestmark = [pytest.mark.physics, pytest.mark.render, pytest.mark.slow]

TASKS = 60  # the prediction's tasks, compared and deployed


def test_identify_on_a_virtual_cell_then_from_its_log_gives_the_same_fit(tmp_path, capsys):
    live = tmp_path / "live"
    # 16 poses: at the published 1.1 deg repeatability 6 left a base's zero 2 deg off; 16 leave it a quarter.
    argv = ["identify", "--virtual", "--preset", "wide", "--seed", "2", "--poses", "16", "--time-scale", "20"]
    assert cli.main([*argv, "--out", str(live), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert {"left.servo_zero_deg.shoulder", "humerus_mm", "right.base_x_mm"} <= set(report["fitted"])
    truth, fitted = report["truth"], report["fitted"]
    for key in ("left.servo_zero_deg.base", "right.servo_zero_deg.base"):
        assert abs(fitted[key] - truth[key]) < 1.0, (key, fitted[key], truth[key])
    assert report["cell_time_s"] < 600.0
    again = tmp_path / "again"
    assert cli.main(["identify", "--from-log", str(live / "identify.jsonl"), "--out", str(again), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["fitted"] == report["fitted"]
    assert (again / "cell.toml").read_text() == (live / "cell.toml").read_text()  # the camera's too
    identified = load_config(live / "cell.toml")
    assert identified.physics.servo.calibration_offset.left != (0.0,) * 5
    load_preset(live / "preset.toml")


def test_the_identified_preset_predicts_the_deploy_on_a_held_out_cell(tmp_path, capsys):
    # A cell of another seed than the routine was written on: identified, then its files predict how a
    # camera-guided deploy fares on it. Measured on the anchored wide (100 tasks each, the hysteresis parted as
    # the datasheet's dead band and lash): seed 1's cell 76 % predicted against 77 % deployed, seed 4's (this
    # one) 84 % against 75 %, its drawn dead band (15 us) well above the datasheet's 8 (docs/results.md
    # section 12).
    out = tmp_path / "id"
    identify = ["identify", "--virtual", "--preset", "wide", "--seed", "4", "--time-scale", "20", "--out", str(out)]
    assert cli.main([*identify, "--json"]) == 0
    capsys.readouterr()
    tasks = ["--policy", "planner", "--episodes", str(TASKS), "--seed", "4", "--closed-loop", "--json"]
    believed = ["--config", str(out / "cell.toml")]
    assert (
        cli.main(
            [
                "compare",
                *tasks,
                *believed,
                "--preset",
                str(out / "preset.toml"),
                "--workers",
                "1",
                "--out",
                str(tmp_path / "c"),
            ]
        )
        == 0
    )
    predicted = json.loads(capsys.readouterr().out)["physics_wide"]["success_rate"]
    truth = ["--virtual", "--true-cell", str(DEFAULT_CELL_PATH), "--preset", "wide", "--time-scale", "20"]
    keep_going = ["--keep-going"]  # a block knocked over is that task's failure, as compare scores it
    assert cli.main(["deploy", *tasks, *believed, *truth, *keep_going, "--log", str(tmp_path / "d.jsonl")]) == 0
    deployed = json.loads(capsys.readouterr().out)["success_rate"]
    # The target's 5 points, and the two rates' own noise: at about 70 % a rate over 60 tasks has a standard
    # error of 6 points (two files that differ by 0.006 deg predicted 50 % and 75 % on 20 tasks).
    noise = math.sqrt(predicted * (1 - predicted) / TASKS + deployed * (1 - deployed) / TASKS)
    assert abs(predicted - deployed) <= 0.05 + 2.5 * noise, (predicted, deployed)
