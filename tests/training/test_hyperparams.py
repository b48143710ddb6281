"""`train --steps N --refine-steps M`: one rule for the task stage and the refining stage."""

import dataclasses

import pytest

from dualarm_sim.errors import ConfigError, DualarmError
from training.hyperparams import load_hyperparams

IMPROVED_B = load_hyperparams("improved_b")  # 320,000 task steps, then 180,000 refining
NO_REFINE = dataclasses.replace(IMPROVED_B, steps=1_000, refine_steps=0)


@pytest.mark.parametrize(
    "hp, steps, refine_steps, task, refine",
    [
        (IMPROVED_B, None, None, 320_000, 180_000),  # neither: the config's
        (IMPROVED_B, 10_000, None, 6_400, 3_600),  # the budget split 320 : 180
        (IMPROVED_B, 1_001, None, 641, 360),  # 360.36 rounded
        (IMPROVED_B, 1, None, 1, 0),  # the task stage keeps at least one step
        (IMPROVED_B, 10_000, 2_500, 7_500, 2_500),  # M fixes the refining share, the task stage gets the rest
        (IMPROVED_B, 10_000, 0, 10_000, 0),
        (IMPROVED_B, None, 100_000, 400_000, 100_000),  # M alone: a share of the config's budget
        (NO_REFINE, 5_000, None, 5_000, 0),  # no refining stage stays none
        (NO_REFINE, 5_000, 1_000, 4_000, 1_000),
    ],
)
def test_steps_are_the_budget_after_pretraining_and_refine_steps_its_refining_share(
    hp, steps, refine_steps, task, refine
):
    planned = hp.with_steps(steps, refine_steps)
    assert (planned.steps, planned.refine_steps) == (task, refine)
    assert planned.pretrain_head_steps == hp.pretrain_head_steps  # pretraining is outside the budget
    assert dataclasses.replace(planned, steps=hp.steps, refine_steps=hp.refine_steps) == hp


@pytest.mark.parametrize(
    "steps, refine_steps, flag",
    [
        (0, None, "--steps"),
        (-5, None, "--steps"),
        (1_000, -1, "--refine-steps"),
        (1_000, 1_001, "--refine-steps"),  # more than the budget
        (1_000, 1_000, "--refine-steps"),  # all of it: no task stage left
        (None, 500_000, "--refine-steps"),  # all of the config's budget
    ],
)
def test_impossible_step_counts_are_refused_naming_the_flag(steps, refine_steps, flag):
    with pytest.raises(DualarmError, match=flag):
        IMPROVED_B.with_steps(steps, refine_steps)


def test_an_ablation_changes_the_fields_it_names_and_checks_them_as_a_config_file_would():
    from training.ablation import changed

    hp = changed(load_hyperparams("paper_a"), ["scale_inputs=true", "refused_reward=-25", "hidden=[32, 16]"])
    assert (hp.scale_inputs, hp.refused_reward, hp.hidden, hp.name) == (True, -25.0, (32, 16), "paper_a")
    with pytest.raises(ConfigError, match="gamma"):
        changed(hp, ["gamma=2"])
    with pytest.raises(ConfigError, match="no_such_field"):
        changed(hp, ["no_such_field=1"])


def test_a_bad_ablation_is_a_one_line_error_naming_it(capsys):
    from training.ablation import main

    with pytest.raises(SystemExit) as stop:
        main(["paper_a", "encoding=relative"])  # an unquoted TOML string
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "'encoding=relative': the value is not TOML" in err and "Traceback" not in err
