"""`dualarm train` and `dualarm eval` as a user runs them."""

import json
import shutil
from contextlib import contextmanager

import pytest
from cli_process import dualarm

from dualarm_sim.config import ASSETS_DIR

CHECKPOINTS = ASSETS_DIR.parent / "checkpoints"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "tiny"
    proc = dualarm(
        "train",
        "--arch",
        "a",
        "--steps",
        "600",
        "--refine-steps",
        "0",
        "--eval-episodes",
        "20",
        "--out",
        str(out),
        "--json",
        cwd=out.parent,
    )
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout)


def test_train_writes_checkpoint_metadata_log_and_curves(trained):
    out, result = trained
    for name in ("policy.pt", "policy.json", "log.csv", "curves.png"):
        assert (out / name).is_file(), name
    meta = json.loads((out / "policy.json").read_text())
    assert {"arch", "hyperparams", "cell_hash", "seed", "steps", "wall_time_s", "commit", "evaluation"} <= set(meta)
    assert meta["networks"] == ["left", "right"]  # architecture a: one network per final arm
    assert meta["evaluation"]["episodes"] == 20 == result["evaluation"]["episodes"]
    assert result["stages"] == {"train": 600}  # each network's; --refine-steps 0: no refining stage


def contents(folder):
    return {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_training_into_a_folder_that_holds_a_run_is_refused_and_leaves_it_as_it_was(trained, tmp_path):
    out, _ = trained
    before = contents(out)
    proc = dualarm(
        "train",
        "--arch",
        "a",
        "--steps",
        "600",
        "--refine-steps",
        "0",
        "--eval-episodes",
        "20",
        "--out",
        str(out),
        "--json",
        cwd=tmp_path,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "--force" in proc.stderr
    assert contents(out) == before


def test_train_force_replaces_the_old_run_with_the_new_one_and_splits_steps_as_the_config(trained, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(trained[0], out)
    (out / "notes.txt").write_text("of the old run")
    proc = dualarm(
        "train",
        "--arch",
        "a",
        "--steps",
        "800",
        "--seed",
        "3",
        "--eval-episodes",
        "5",
        "--out",
        str(out),
        "--force",
        "--json",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["stages"] == {"train": 514, "refine": 286}  # improved_a's 45,000 : 25,000
    assert json.loads((out / "policy.json").read_text())["seed"] == 3 and not (out / "notes.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no partial or old folder left beside it


def test_a_run_stopped_midway_leaves_the_old_run_untouched_and_keeps_its_partial_folder(
    trained, tmp_path, monkeypatch, capsys
):
    from dualarm_sim import cli
    from dualarm_sim.commands import progress

    out = tmp_path / "run"
    shutil.copytree(trained[0], out)
    with open(out / "log.csv", "a") as log:  # a longer run's log, more than the header a new run starts with
        log.write("10000,train,left,0.5,-3.0,6.0,0.4,0.1,2500\n")
    before = contents(out)

    @contextmanager
    def interrupted(total, label, quiet=False):
        def tick(completed=None, live=""):
            if completed is not None and completed >= 320:
                raise KeyboardInterrupt  # Ctrl-C halfway through the first network

        yield tick

    monkeypatch.setattr(progress, "bar", interrupted)
    assert (
        cli.main(
            [
                "train",
                "--arch",
                "a",
                "--steps",
                "600",
                "--refine-steps",
                "0",
                "--eval-episodes",
                "2",
                "--out",
                str(out),
                "--force",
                "--json",
            ]
        )
        == 130
    )
    assert contents(out) == before
    (partial,) = tmp_path.glob(".run.*.partial")
    assert (partial / "log.csv").is_file() and str(partial) in capsys.readouterr().err


def test_eval_of_a_checkpoint_reports_the_documented_keys(trained, tmp_path):
    out, _ = trained
    proc = dualarm(
        "eval",
        "--policy",
        str(out / "policy.pt"),
        "--episodes",
        "15",
        "--seed",
        "4",
        "--json",
        "--out",
        str(tmp_path),
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res["episodes"] == 15 and set(res["outcomes"]) == {"cr", "crwa", "wr", "nf"}
    assert sum(res["outcomes"].values()) == 15
    assert set(res["orientation_error_deg"]) == {"mean", "std"} and res["decision_latency_us"] > 0
    assert (tmp_path / "eval_moves.png").is_file() and (tmp_path / "eval_outcomes.png").is_file()


def test_eval_uses_the_same_tasks_for_every_policy(tmp_path):
    planner = json.loads(
        dualarm(
            "eval",
            "--policy",
            "planner",
            "--episodes",
            "30",
            "--seed",
            "9",
            "--json",
            "--out",
            str(tmp_path),
            cwd=tmp_path,
        ).stdout
    )
    random = json.loads(
        dualarm(
            "eval",
            "--policy",
            "random",
            "--episodes",
            "30",
            "--seed",
            "9",
            "--json",
            "--out",
            str(tmp_path),
            cwd=tmp_path,
        ).stdout
    )
    assert planner["success_rate"] == 1.0
    assert random["planner_mean_moves"] == planner["mean_moves"]  # the optimum on the same tasks
    assert random["success_rate"] < 0.5


def test_eval_randomize_runs_the_stochastic_mode_and_says_so(tmp_path):
    # (train --randomize: tests/training/test_robust_training.py)
    runs = [
        dualarm(
            "eval",
            "--policy",
            "planner",
            "--episodes",
            "40",
            "--seed",
            "2",
            "--randomize",
            "--json",
            "--out",
            str(tmp_path),
            cwd=tmp_path,
        )
        for _ in range(2)
    ]
    exact = dualarm(
        "eval", "--policy", "planner", "--episodes", "40", "--seed", "2", "--json", "--out", str(tmp_path), cwd=tmp_path
    )
    noisy, again, plain = (json.loads(p.stdout) for p in (*runs, exact))
    assert noisy["noise"] == "wide_fitted" and plain["noise"] is None
    assert noisy["orientation_error_deg"] == again["orientation_error_deg"]  # the seed fixes the noise too
    assert noisy["orientation_error_deg"]["mean"] != plain["orientation_error_deg"]["mean"]


def test_a_bad_noise_profile_is_a_one_line_error(tmp_path):
    proc = dualarm(
        "eval",
        "--policy",
        "planner",
        "--episodes",
        "5",
        "--noise",
        str(tmp_path / "none.toml"),
        "--out",
        str(tmp_path),
        cwd=tmp_path,
    )
    assert proc.returncode == 2 and "none.toml" in proc.stderr and "Traceback" not in proc.stderr


def test_eval_of_a_missing_checkpoint_is_a_one_line_error(tmp_path):
    proc = dualarm("eval", "--policy", str(tmp_path / "nothing"), "--episodes", "5", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "no such checkpoint file" in proc.stderr
    (tmp_path / "empty").mkdir()
    proc = dualarm("eval", "--policy", str(tmp_path / "empty"), "--episodes", "5", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "policy.pt: not found" in proc.stderr


def test_shipped_arch_b_policy_keeps_its_recorded_success_on_unseen_tasks(tmp_path):
    recorded = json.loads((CHECKPOINTS / "arch_b" / "policy.json").read_text())["evaluation"]["success_rate"]
    proc = dualarm(
        "eval",
        "--policy",
        str(CHECKPOINTS / "arch_b"),
        "--episodes",
        "300",
        "--seed",
        "31337",
        "--json",
        "--out",
        str(tmp_path),
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert abs(json.loads(proc.stdout)["success_rate"] - recorded) <= 0.02


def test_train_init_starts_from_the_checkpoints_weights_and_refuses_another_architecture(trained, tmp_path):
    import torch

    out, _ = trained
    # 16 steps, fewer than learning_starts, and no refining stage: no update happens, so the weights
    # are the checkpoint's.
    proc = dualarm(
        "train",
        "--arch",
        "a",
        "--init",
        str(out),
        "--steps",
        "16",
        "--refine-steps",
        "0",
        "--eval-episodes",
        "2",
        "--out",
        "tuned",
        "--json",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    before = torch.load(out / "policy.pt", weights_only=True)
    after = torch.load(tmp_path / "tuned" / "policy.pt", weights_only=True)
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)
    assert json.loads((tmp_path / "tuned" / "policy.json").read_text())["init"]["checkpoint"] == str(out)
    bad = dualarm("train", "--arch", "b", "--init", str(out), "--steps", "16", cwd=tmp_path)
    assert bad.returncode == 2 and "architecture a" in bad.stderr and "Traceback" not in bad.stderr
