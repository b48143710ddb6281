"""Architecture a's final-move margin is part of its policy: the checkpoint carries it, and the evaluation and
the deploy loop play by it."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from dualarm_sim.config import CHECKPOINTS_DIR, load_config
from dualarm_sim.experiments.evaluation import run_tasks
from dualarm_sim.experiments.policies import resolve
from hardware.deploy.log import DeployLog
from hardware.deploy.rig import visible_tasks
from hardware.deploy.run import run_deploy
from hardware.deploy.session import session
from hardware.deploy.settings import DeploySettings
from training.policy import DQNPolicy

MARGIN_DEG = 2.5


@pytest.fixture(scope="module")
def cell():
    return load_config()


@pytest.fixture(scope="module")
def with_margin(tmp_path_factory):
    """The shipped arch_a, its policy.json saying it was trained with a 2.5-degree margin."""
    out = tmp_path_factory.mktemp("arch_a_margin")
    for name in ("policy.pt", "policy.json"):
        shutil.copy(CHECKPOINTS_DIR / "arch_a" / name, out / name)
    meta = json.loads((out / "policy.json").read_text())
    meta["hyperparams"]["final_margin_deg"] = MARGIN_DEG
    (out / "policy.json").write_text(json.dumps(meta))
    return out


def _final_errors_deg(spec, cell):
    choice = resolve(str(spec), cell, load_checkpoint=DQNPolicy)
    episodes = run_tasks(choice.make, "a", cell, 5, 300, terms=choice.terms).episodes
    return np.degrees([e.orientation_error for e in episodes if e.outcome == "cr"])


def test_a_checkpoints_margin_governs_its_evaluation(with_margin, cell):
    tolerance = math.degrees(cell.task.orientation_tolerance)
    plain = _final_errors_deg(CHECKPOINTS_DIR / "arch_a", cell)
    assert np.any(plain > tolerance - MARGIN_DEG)  # without the margin, final moves land near epsilon's edge
    kept = _final_errors_deg(with_margin, cell)
    assert len(kept) > 150 and kept.max() <= tolerance - MARGIN_DEG + 1e-6


def test_the_deploy_loop_builds_its_envs_with_the_checkpoints_margin(with_margin, cell, tmp_path):
    choice = resolve(str(with_margin), cell, load_checkpoint=DQNPolicy)
    margins = []
    with session(cell, DeploySettings(virtual=True, time_scale=8.0, seed=0)) as (hardware, camera, rig):
        tasks, final_arms, _ = visible_tasks(rig, "a", 0, 1, None)
        run_deploy(
            cell,
            choice.make,
            "a",
            choice.terms,
            tasks,
            final_arms,
            hardware=hardware,
            camera=camera,
            log=DeployLog(tmp_path / "deploy.jsonl"),
            rig=rig,
            on_step=lambda env, *_: margins.append(env.unwrapped.core.rules.final_margin),
        )
    assert margins and margins == pytest.approx([math.radians(MARGIN_DEG)] * len(margins))


def test_eval_says_which_margin_the_policy_played_by_and_refuses_another(with_margin, capsys, tmp_path):
    from dualarm_sim import cli

    out = str(tmp_path / "ev")
    assert cli.main(["eval", "--policy", str(with_margin), "--episodes", "5", "--json", "--out", out]) == 0
    assert json.loads(capsys.readouterr().out)["final_margin_deg"] == MARGIN_DEG
    assert cli.main(["eval", "--policy", str(with_margin), "--episodes", "5", "--margin", "1"]) == 2
    assert "keeps the margin it was trained with" in capsys.readouterr().err
