"""`dualarm plan --json` and `dualarm eval --json` print the figures they printed before the command package.

tests/sim/cli_golden.json holds the commands and what they printed, recorded on fixed small seeds before
cli.py was split into dualarm_sim/commands/ (issue 18, item 1); a refactoring of the commands must keep them.
Timings and file paths are the machine's and are left out.
"""

import json
import math
from pathlib import Path

import pytest

from dualarm_sim.cli import main

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = json.loads((Path(__file__).with_name("cli_golden.json")).read_text())["cases"]
VOLATILE = {"latency_ms", "decision_latency_us", "wall_s_per_move", "files"}


def without_timings(value):
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


@pytest.mark.parametrize("case", sorted(GOLDEN))
def test_plan_and_eval_print_the_recorded_figures_for_the_same_seeds(case, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)  # the cases name the shipped checkpoints by their path in the checkout
    argv = GOLDEN[case]["argv"]
    out = ["--out", str(tmp_path)] if argv[0] == "eval" else []
    assert main([*argv, *out, "--json"]) == 0
    printed = without_timings(json.loads(capsys.readouterr().out))
    assert same(printed, GOLDEN[case]["expected"]), (printed, GOLDEN[case]["expected"])


def same(a, b) -> bool:
    """Equal, floats to the last few bits (a sum taken in another order may round differently)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        return (
            isinstance(a, int | float)
            and isinstance(b, int | float)
            and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
        )
    return type(a) is type(b) and a == b
