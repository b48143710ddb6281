import math
import subprocess
import sys

import pytest

from dualarm_sim.config import load_config
from dualarm_sim.errors import ConfigError


def test_nominal_cell_loads_with_si_units(cell):
    assert cell.bases.left.x == pytest.approx(-0.21)
    assert cell.bases.right.yaw == pytest.approx(math.pi)
    assert cell.arm.joint_limits.base == pytest.approx((-math.pi / 2, math.pi / 2))
    assert cell.task.orientation_tolerance == pytest.approx(math.radians(5))


def test_hash_changes_with_any_number_but_not_with_comments(cell_file, cell):
    same = load_config(cell_file(humerus="humerus = 0.095   # same value, new comment"))
    longer = load_config(cell_file(humerus="humerus = 0.096"))
    assert same.hash == cell.hash
    assert longer.hash != cell.hash


def test_the_printed_cards_leave_the_hash_of_shipped_checkpoints_and_caches(cell_file, cell):
    """[markers] is paper, not the kinematic world: the nominal hash is what it was before the cards existed."""
    assert cell.hash == "1b7020d779f1e2aa"
    bigger = load_config(cell_file(goal_size="goal_size = 0.060", gripper_size="gripper_size = 0.015"))
    assert bigger.markers.goal_size == 0.060 and bigger.hash == cell.hash


@pytest.mark.parametrize(
    "key, line, expect",
    [
        ("humerus", "", "missing field 'arm.humerus'"),
        ("humerus", "humerus = -0.095", "'arm.humerus' must be > 0"),
        ("humerus", 'humerus = "long"', "'arm.humerus' must be a number"),
        ("humerus", "humerus = 0.095\nelbow_length = 0.1", "unknown key 'elbow_length'"),
        ("max_steps", "max_steps = 2.5", "'task.max_steps' must be an integer"),
        ("base", "base = [90.0, -90.0]", "'arm.joint_limits_deg.base' must be [low, high]"),
        ("orientation_tolerance_deg", "orientation_tolerance_deg = 0", "'task.orientation_tolerance_deg' must be > 0"),
        ("block_symmetry_deg", "block_symmetry_deg = 100", "'task.block_symmetry_deg' must divide 360"),
        ("size", "size = [0.0318, 0.0318]", "'block.size' must have 3 entries"),
        ("gripper_size", "gripper_size = 0.18", "'markers.gripper_size' must be <= 0.03"),  # 18 mm as 0.18 m
    ],
)
def test_broken_cell_names_the_field_and_the_file(cell_file, key, line, expect):
    path = cell_file(**{key: line})
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert expect in str(err.value)
    assert str(path) in str(err.value)


def test_missing_and_malformed_files_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[arm\nhumerus = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


@pytest.mark.parametrize("command", [["workspace"], ["plan", "--episodes", "3"], ["bench", "--quick"]])
def test_cli_reports_a_broken_cell_in_one_line_with_exit_code_2(cell_file, tmp_path, command):
    path = cell_file(humerus="humerus = -0.095")
    proc = subprocess.run(
        [sys.executable, "-m", "dualarm_sim.cli", *command, "--config", str(path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "arm.humerus" in lines[0] and str(path) in lines[0]
    assert "Traceback" not in proc.stderr
