"""Perception against the truth on rendered frames of randomized, calibrated cells (`dualarm vision-check`)."""

from __future__ import annotations

import json

import pytest

from dualarm_sim.cli import main
from dualarm_sim.experiments.vision_check import POSES_PER_CELL, vision_check
from dualarm_sim.physics.randomization import load_preset

pytestmark = [pytest.mark.physics, pytest.mark.render]


def test_the_block_the_grippers_and_the_goal_are_measured_within_the_targets_over_wide_cells(cell):
    errors = vision_check(cell, load_preset("wide"), 2 * POSES_PER_CELL, seed=3)
    block, gripper, goal = (errors[k].summary() for k in ("block", "gripper", "goal"))
    assert block["seen"] >= 8 and gripper["seen"] >= 20 and goal["seen"] >= 8
    assert block["position_mm"]["median"] <= 1.5 and block["position_mm"]["p95"] <= 4.0
    assert block["yaw_deg"]["median"] <= 0.7 and block["yaw_deg"]["p95"] <= 2.0
    assert gripper["position_mm"]["median"] <= 2.0 and gripper["position_mm"]["p95"] <= 5.0
    assert goal["position_mm"]["median"] <= 1.5 and goal["yaw_deg"]["median"] <= 0.7


def test_vision_check_json_has_the_documented_keys(tmp_path, capsys):
    assert main(["vision-check", "--poses", "3", "--seed", "0", "--out", str(tmp_path / "v.png"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"block", "gripper", "goal", "poses", "preset", "seed"} <= set(out)
    for name in ("block", "gripper", "goal"):
        assert {"position_mm", "yaw_deg", "refused_rate"} <= set(out[name])
    assert out["poses"] == 3 and out["preset"] == "wide" and (tmp_path / "v.png").is_file()
