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
    in_view = task_points_in_view(shifted, ws.points)
    assert 0.3 < in_view.mean() < 0.95
    tasks, _ = evaluation_tasks_in_view(ws, "b", 2, 40, in_view)
    assert len(tasks) == 40 and in_view[tasks.start].all() and in_view[tasks.goal].all()
    played = run_tasks(PlannerPolicy, "b", shifted, 2, 4, EvalSettings(env="physics"))  # 2 of its first 4: beyond
    assert not any(e.vision_fault for e in played.episodes), [e.outcome for e in played.episodes]

    full = workspace_for(cell)
    assert task_points_in_view(cell, full.points).all()
    kept, _ = evaluation_tasks_in_view(full, "b", 3, 40, task_points_in_view(cell, full.points))
    drawn, _ = evaluation_tasks(full, "b", 3, 40)
    assert all((getattr(kept, f) == getattr(drawn, f)).all() for f in ("start", "theta", "goal", "goal_theta"))


def test_a_randomized_episode_lays_its_task_where_the_drawn_camera_sees_it(cell, tmp_path):
    """A person lays out only tasks before the camera (deploy's rig does, on its one drawn cell). A physics
    episode of a preset draws a camera of its own, and one drawn off misses M''s edge: the episode's cell is
    the first draw whose camera sees the task's start and goal whole, so no episode starts with a block or a
    goal card the camera cannot see (the old draw stopped most of these at their first look)."""
    import numpy as np

    from dualarm_sim.envs.physics import HandoverPhysicsBEnv
    from dualarm_sim.envs.tasks import Tasks, task_points_in_view
    from dualarm_sim.physics.randomization import load_preset, true_config
    from dualarm_sim.task.workspace import workspace_for

    path = tmp_path / "loose_camera.toml"
    path.write_text('[geometry.camera_offset_mm]\ndist = "normal"\nmean = 0.0\nstd = 40\nlow = -100\nhigh = 100\n')
    preset, ws = load_preset(path), workspace_for(cell)
    drawn = [true_config(cell, preset.draw(np.random.default_rng(i))) for i in range(60)]
    seen = np.mean([task_points_in_view(truth, ws.points) for truth in drawn], axis=0)
    edge, centre = int(np.argmin(seen)), int(np.argmax(seen))
    assert seen[edge] < 0.6 and seen[centre] == 1.0  # most draws' cameras miss the edge point
    task = Tasks(*(np.array([v]) for v in (edge, 0.3, centre, -0.5)))
    env = HandoverPhysicsBEnv(config=cell, randomize=preset)
    try:
        for seed in range(6):
            env.reset(seed=seed, options={"task": task})  # a block or card not seen is a VisionError here
            assert task_points_in_view(env.cell.truth, ws.points[[edge, centre]]).all()
    finally:
        env.close()


def test_a_task_no_drawn_camera_sees_is_the_vision_fault_that_cell_makes(cell, tmp_path):
    """A sweep's camera held 100 mm off (x, y and z) never sees some of M': a task there is laid as drawn, and
    its episode stops at the first look, as it would on that cell, rather than drawing cells forever."""
    import numpy as np

    from dualarm_sim.envs.physics import HandoverPhysicsBEnv
    from dualarm_sim.envs.tasks import Tasks, task_points_in_view
    from dualarm_sim.perception.block import VisionError
    from dualarm_sim.physics.randomization import load_preset, true_config
    from dualarm_sim.task.workspace import workspace_for

    preset, ws = load_preset("wide").with_fixed("geometry.camera_offset_mm", 100.0), workspace_for(cell)
    seen = task_points_in_view(true_config(cell, preset.draw(np.random.default_rng(0))), ws.points)
    unseen, centre = int(np.flatnonzero(~seen)[0]), int(np.flatnonzero(seen)[0])
    env = HandoverPhysicsBEnv(config=cell, randomize=preset)
    try:
        with pytest.raises(VisionError):
            env.reset(seed=0, options={"task": Tasks(*(np.array([v]) for v in (unseen, 0.0, centre, 0.0)))})
    finally:
        env.close()
