"""The cell env decides on what the camera sees, never on the truth: a block or goal card not seen stops the
episode (the real cell's VisionError), and what the camera cannot see never reaches the controller."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm_sim.envs.physics import HandoverPhysicsBEnv
from dualarm_sim.envs.tasks import Tasks
from dualarm_sim.experiments.evaluation import EvalSettings, evaluate
from dualarm_sim.perception.block import VisionError
from dualarm_sim.task.planner import PlannerPolicy
from dualarm_sim.task.workspace import workspace_for

pytestmark = pytest.mark.physics


def task(ws, start_xy, theta, goal_xy, goal_theta) -> Tasks:
    start, goal = (int(np.argmin(np.linalg.norm(ws.points - xy, axis=1))) for xy in (start_xy, goal_xy))
    return Tasks(np.array([start]), np.array([theta]), np.array([goal]), np.array([goal_theta]))


class Recorder:
    """The controller's side of an episode: everything it was handed (each observation and action mask, the
    goal it believes, the block as it measured it, the grid point it plans from), and the planner's choice."""

    def __init__(self, env):
        self.env, self.planner, self.handed = env, PlannerPolicy(env), []

    def __call__(self, obs, info):
        xy, yaw, _ = self.env.measured()
        self.handed.append(  # plain lists: a NaN that leaked in compares unequal
            (obs.tolist(), info["action_mask"].tolist(), self.env.believed_goal(), [*xy, yaw], self.env.state.pos)
        )
        return self.planner(obs, info)


def handed(env, tasks) -> tuple[list, str, bool]:
    """(what the controller was handed, the outcome, whether a vision fault stopped it) of one episode."""
    recorders = []

    def make(e):
        recorders.append(Recorder(e))
        return recorders[-1]

    episode = evaluate(make, "b", tasks, None, envs=[env], settings=EvalSettings(env="physics")).episodes[0]
    return recorders[0].handed, episode.outcome, getattr(episode, "vision_fault", False)


START, GOAL = ((-0.05, 0.05), 0.3), ((0.05, -0.1), 1.0)  # (xy m, yaw rad) of the block, of the goal
FAR = ((0.2, -0.2), math.nan), ((-0.2, 0.2), math.nan)  # the poison: far away, a NaN yaw


@pytest.mark.parametrize(
    "what, poisoned",
    [("card", (*START, *FAR[1])), ("block", (*FAR[0], *GOAL))],
    ids=["card not seen", "block not seen"],
)
def test_what_the_camera_cannot_see_never_reaches_the_controller(cell, hide, what, poisoned):
    """Two tasks whose truth differs only where the camera cannot see (the second's poisoned there: far
    away, a NaN yaw) hand the controller the same, nothing: the episode stops as the real cell's run does."""
    hide(what)
    env = HandoverPhysicsBEnv(config=cell)
    ws = workspace_for(cell)
    one = handed(env, task(ws, *START, *GOAL))
    poisoned = handed(env, task(ws, *poisoned))
    assert one[0] == poisoned[0] == []  # not one decision made on the task's truth
    assert one[1:] == poisoned[1:] == ("nf", True)  # a vision fault, counted as a failure


@pytest.mark.parametrize(
    "what, message", [("card", "goal card is not in view"), ("block", "outside the camera's image")]
)
def test_a_goal_card_or_a_block_not_seen_stops_the_episode_with_a_vision_error(cell, hide, what, message):
    env = HandoverPhysicsBEnv(config=cell)
    hide(what)
    with pytest.raises(VisionError, match=message):
        env.reset(seed=0, options={"task": task(workspace_for(cell), *START, *GOAL)})
    with pytest.raises(RuntimeError, match="call reset"):  # the stopped episode takes no more steps
        env.step(0)
    assert env.senses.errors["block"] == ([] if what == "card" else [None])  # the card is read first


def test_a_goal_moved_by_hand_where_the_camera_cannot_see_it_leaves_the_goal_last_read(cell, hide):
    """After a perturbation the controller learns of it only by looking: a card moved out of sight leaves it
    the goal it read, not the new truth; a block moved by hand is seen where it lies."""
    env = HandoverPhysicsBEnv(config=cell, perturb=1.0)
    ws = workspace_for(cell)
    obs, info = env.reset(seed=0, options={"task": task(ws, *START, *GOAL)})
    read = env.believed_goal()
    assert read[0] == env.state.goal  # the card was seen where it was laid
    hide("card")  # from now on the card lies where the camera cannot see it
    planner, changed = PlannerPolicy(env), set()
    for _ in range(6):
        obs, _, terminated, truncated, info = env.step(planner(obs, info))
        if terminated or truncated:
            break
        changed.add(info["perturbed"])
        assert env.believed_goal() == read  # the card it last read, however the truth moved
        if info["perturbed"] == "block":
            truth = env.cell.true_block()
            assert np.linalg.norm(env.measured()[0] - truth[0]) < 3e-3  # seen where the hand put it
    assert changed == {"block", "goal"} and env.state.goal != read[0]  # the true goal moved, unseen
