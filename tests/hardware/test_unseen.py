"""A goal card or a block the camera does not see: the simulator stops the episode (a vision fault, counted
as a failure) where deploy stops the run on the virtual cell, as on the real one; neither falls back on
the task's truth, and architecture a's final arm is the card's as seen."""

from __future__ import annotations

import json

import pytest

from dualarm_sim.experiments.evaluation import EvalSettings, evaluate
from dualarm_sim.task.planner import PlannerPolicy
from hardware.deploy.log import DeployLog
from hardware.deploy.rig import visible_tasks
from hardware.deploy.run import run_deploy
from hardware.deploy.session import session
from hardware.deploy.settings import DeployError, DeploySettings, Loop

pytestmark = [pytest.mark.physics, pytest.mark.render]

VIRTUAL = DeploySettings(virtual=True, time_scale=8.0, seed=0)  # the other deploy tests' pace: load-proof


def _deployed(cell, path, arch):
    """A virtual deploy of one task read off the goal card, as `dualarm deploy --virtual` runs it: (the task,
    its final arms, the error that stopped it, its log's records)."""
    with session(cell, VIRTUAL) as (hardware, camera, rig):
        tasks, final_arms, _ = visible_tasks(rig, arch, 0, 1, None)
        with pytest.raises(DeployError) as caught:
            run_deploy(
                cell,
                PlannerPolicy,
                arch,
                "raw",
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
    hide(what)
    tasks, final_arms, error, records = _deployed(cell, tmp_path / "deploy.jsonl", arch)
    assert message in str(error) and "the arms were parked" in str(error)
    assert not any(r["event"] == "move" for r in records)  # no move made on the task's truth
    settings = EvalSettings(env="physics")
    simulated = evaluate(PlannerPolicy, arch, tasks, final_arms, cell, settings).episodes[0]
    assert (simulated.outcome, simulated.moves, getattr(simulated, "vision_fault", False)) == ("nf", 0, True)
