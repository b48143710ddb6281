"""`dualarm train --randomize`: the robust recipe, and that what it makes beats plain training on its own noise."""

import json

import pytest
from cli_process import dualarm

from dualarm_sim.config import CHECKPOINTS_DIR, load_config
from dualarm_sim.experiments.evaluation import EvalSettings, run_tasks
from dualarm_sim.task.noise import load_noise_profile

CHECKPOINTS = CHECKPOINTS_DIR
HELD_OUT = 4242  # a task seed no training run or shipped figure drew from


def success(checkpoint, cell, noise, episodes=1000):
    from training.policy import DQNPolicy

    policy = DQNPolicy(checkpoint, cell)
    settings = EvalSettings(noise=None if noise is None else load_noise_profile(noise))
    return run_tasks(policy.for_env, policy.arch, cell, HELD_OUT, episodes, settings, terms=policy.terms).summary()[
        "success_rate"
    ]


def test_train_randomize_fine_tunes_its_own_plain_policy_on_the_deploy_modes_noise(tmp_path):
    proc = dualarm(
        "train",
        "--arch",
        "b",
        "--randomize",
        "--deploy",
        "open-loop",
        "--steps",
        "64",
        "--refine-steps",
        "0",
        "--eval-episodes",
        "2",
        "--out",
        "rob",
        "--json",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    plain = json.loads((tmp_path / "rob-plain" / "policy.json").read_text())
    tuned = json.loads((tmp_path / "rob" / "policy.json").read_text())
    assert plain["noise"] is None and plain["hyperparams"]["name"] == "improved_b"
    assert tuned["noise"]["name"] == "wide_fitted" and tuned["hyperparams"]["name"] == "finetune_robust"
    assert tuned["init"]["checkpoint"] == "rob-plain"
    report = json.loads(proc.stdout)
    assert report["plain"]["out"] == "rob-plain" and report["steps"] == 128


@pytest.mark.physics
def test_a_cell_identified_then_its_noise_fitted_trains_a_policy_for_that_cell_and_noise(tmp_path):
    # What a user with a real cell runs (README, "a real cell"): identify it, fit the kinematic noise to
    # physics on the identified files, train on that noise. Tiny counts: the chain, not the fit's quality.
    steps = [
        ["identify", "--virtual", "--preset", "wide", "--seed", "2", "--poses", "3", "--time-scale", "20"],
        ["fit-noise", "--config", "id/cell.toml", "--preset", "id/preset.toml", "--moves", "20", "--closed-loop"],
        ["train", "--cell", "id/cell.toml", "--arch", "b", "--randomize", "--noise", "id/noise.toml"],
    ]
    outs = (["--out", "id"], ["--out", "id/noise.toml"], ["--steps", "64", "--eval-episodes", "2", "--out", "rob"])
    for argv, out in zip(steps, outs, strict=True):
        proc = dualarm(*argv, *out, "--json", cwd=tmp_path)
        assert proc.returncode == 0, (argv[0], proc.stderr)
    identified = load_config(tmp_path / "id" / "cell.toml")
    tuned = json.loads((tmp_path / "rob" / "policy.json").read_text())
    assert tuned["cell_hash"] == identified.hash != load_config().hash
    assert tuned["noise"]["hash"] == load_noise_profile(tmp_path / "id" / "noise.toml").hash
    played = dualarm(
        "eval",
        "--cell",
        "id/cell.toml",
        "--policy",
        "rob",
        "--noise",
        "id/noise.toml",
        "--episodes",
        "3",
        "--json",
        cwd=tmp_path,
    )
    assert played.returncode == 0 and json.loads(played.stdout)["episodes"] == 3, played.stderr


def test_train_deploy_mode_picks_the_noise_the_policy_will_meet():
    from dualarm_sim.commands import build_parser
    from dualarm_sim.commands.train import DEPLOY_NOISE

    parser = build_parser()
    assert parser.parse_args(["train", "--arch", "b", "--randomize"]).deploy == "closed-loop"
    assert DEPLOY_NOISE == {"closed-loop": "wide_closed_loop", "open-loop": "wide_fitted"}
    assert parser.parse_args(["train", "--arch", "b", "--randomize", "--deploy", "open-loop"]).deploy == "open-loop"


@pytest.mark.parametrize("arch", ["a", "b"])
def test_the_shipped_robust_policy_beats_plain_training_on_its_own_noise_and_keeps_the_clean_cell(arch, cell):
    # arch_<arch>_randomized is what `dualarm train --arch <arch> --randomize` makes (its policy.json's noise:
    # the camera-guided profile); arch_<arch> is the plain policy. Measured on 1000 held-out tasks, that
    # noise: b 71.5 % against 66.8 %, a 74.2 % against 70.0 %; a randomized run no better than plain
    # training fails here.
    robust, plain = CHECKPOINTS / f"arch_{arch}_randomized", CHECKPOINTS / f"arch_{arch}"
    noise = json.loads((robust / "policy.json").read_text())["noise"]["name"]
    assert success(robust, cell, noise) >= success(plain, cell, noise) + 0.03
    assert success(robust, cell, None, episodes=500) >= 0.99


@pytest.mark.slow
@pytest.mark.parametrize("arch", ["a", "b"])
def test_the_recipe_beats_plain_training_on_its_noise_for_a_fresh_seed(arch, tmp_path, cell):
    proc = dualarm("train", "--arch", arch, "--randomize", "--seed", "7", "--out", "rob", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    # Against its own first stage: the same seed's plain training, which the noise did not touch. On 3000
    # tasks a paired difference's standard error is about 0.9 points (1.6 on 1000), so the 3 asked are more
    # than three of them. Measured: b 74.5 % against 70.0 %, a 77.2 % against 70.6 % (docs/results.md 4).
    assert (
        success(tmp_path / "rob", cell, "wide_closed_loop", episodes=3000)
        >= success(tmp_path / "rob-plain", cell, "wide_closed_loop", episodes=3000) + 0.03
    )
    assert success(tmp_path / "rob", cell, None) >= 0.99
