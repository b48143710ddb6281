"""A goal card or a block the camera does not see: the simulator stops the episode (a vision fault, counted
as a failure) where deploy stops the run on the virtual cell, as on the real one; neither falls back on
the task's truth, and architecture a's final arm is the card's as seen."""

from __future__ import annotations

import json

import pytest

from dualarm_sim.envs.core import PolicyTerms
from dualarm_sim.experiments.evaluation import EvalSettings, evaluate
from dualarm_sim.task.planner import PlannerPolicy
from hardware.deploy.log import DeployLog
from hardware.deploy.rig import visible_tasks
from hardware.deploy.run import run_deploy
from hardware.deploy.session import session
from hardware.deploy.settings import DeployError, DeploySettings, Loop

pytestmark = [pytest.mark.physics, pytest.mark.render]

VIRTUAL = DeploySettings(virtual=True, time_scale=8.0, seed=0)  # the other deploy tests' pace: load-proof


def _deployed(cell, path, arch, hidden):
    """A virtual deploy of one task read off the goal card, as `dualarm deploy --virtual` runs it, where from
    its start `hidden()` has the person put the card or the block out of view (the rig picked the task
    where both are seen): (the task, its final arms, the error that stopped it, its log's records)."""
    with session(cell, VIRTUAL) as (hardware, camera, rig):
        tasks, final_arms, _ = visible_tasks(rig, arch, 0, 1, None)
        hidden()
        with pytest.raises(DeployError) as caught:
            run_deploy(
                cell,
                PlannerPolicy,
                arch,
                PolicyTerms(),
                tasks,
                final_arms,
                hardware=hardware,
                camera=camera,
                log=DeployLog(path),
                rig=rig,
                loop=Loop(read_goal=True),
            )
    return tasks, final_arms, caught.value, [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.parametrize(
    "what, arch, message",
    [
        ("card", "b", "the goal card is not in view"),
        ("card", "a", "the goal card is not in view"),  # the final arm is the card's: none without it
        ("block", "b", "no block in the frame"),
    ],
    ids=["card not seen", "card not seen, arch a", "block not seen"],
)
def test_a_card_or_block_not_seen_stops_the_simulated_episode_as_it_stops_the_virtual_deploy(
    cell, tmp_path, hide, what, arch, message
):
    tasks, final_arms, error, records = _deployed(cell, tmp_path / "deploy.jsonl", arch, lambda: hide(what))
    assert message in str(error) and "the arms were parked" in str(error)
    assert not any(r["event"] == "move" for r in records)  # no move made on the task's truth
    settings = EvalSettings(env="physics")
    simulated = evaluate(PlannerPolicy, arch, tasks, final_arms, cell, settings).episodes[0]
    assert (simulated.outcome, simulated.moves, getattr(simulated, "vision_fault", False)) == ("nf", 0, True)


def test_the_virtual_person_moves_on_from_a_goal_card_the_camera_cannot_read(cell, monkeypatch):
    """The rig lays each task's card and reads it, as a person glances at the camera's view: a card the rays
    reach but perception cannot read (here every card laid beyond the table's centre line lands off the table)
    is passed over, where the rays alone would have kept it."""
    from dualarm_sim.physics.simulation import PhysicsCell
    from dualarm_sim.task.workspace import workspace_for

    goals = workspace_for(cell).points
    with session(cell, VIRTUAL) as (_, _, rig):
        kept, _, _ = visible_tasks(rig, "b", 0, 6, None)
        assert any(goals[g][1] > 0 for g in kept.goal)  # the seed's tasks do go beyond the centre line
        lay = PhysicsCell.place_goal
        monkeypatch.setattr(
            PhysicsCell, "place_goal", lambda self, xy, yaw=0.0: lay(self, xy if xy[1] <= 0 else (5.0, 5.0), yaw)
        )
        readable, _, skipped = visible_tasks(rig, "b", 0, 6, None)
    assert all(goals[g][1] <= 0 for g in readable.goal) and skipped > 0


def test_the_evaluation_plays_only_tasks_whose_start_and_goal_the_camera_sees(cell, cell_file):
    """A camera that sees less of M' (an identified one, 18 mm off and 2 deg narrower, lost 8 % of it; here
    hung 0.62 m up, 17 %): eval and
    compare play the tasks a person can lay out before it, as deploy's virtual person does, not the tasks
    beyond it as vision faults; the shipped cell's camera sees all of M', and its task set is unchanged."""
    from dualarm_sim.config import load_config
    from dualarm_sim.envs.tasks import evaluation_tasks, evaluation_tasks_in_view, task_points_in_view
    from dualarm_sim.experiments.evaluation import run_tasks
    from dualarm_sim.task.workspace import workspace_for

    shifted = load_config(cell_file(position="position = [0.0, 0.0, 0.62]"))
    ws = workspace_for(shifted)
    in_view = task_points_in_view(ws, shifted)
    assert 0.3 < in_view.mean() < 0.95
    tasks, _ = evaluation_tasks_in_view(ws, "b", 2, 40, in_view)
    assert len(tasks) == 40 and in_view[tasks.start].all() and in_view[tasks.goal].all()
    played = run_tasks(PlannerPolicy, "b", shifted, 2, 4, EvalSettings(env="physics"))  # 2 of its first 4: beyond
    assert not any(e.vision_fault for e in played.episodes), [e.outcome for e in played.episodes]

    full = workspace_for(cell)
    assert task_points_in_view(full, cell).all()
    kept, _ = evaluation_tasks_in_view(full, "b", 3, 40, task_points_in_view(full, cell))
    drawn, _ = evaluation_tasks(full, "b", 3, 40)
    assert all((getattr(kept, f) == getattr(drawn, f)).all() for f in ("start", "theta", "goal", "goal_theta"))
