"""The Gymnasium conventions other libraries look for: registration on import, the step cap in the
spec, `action_masks()`, `info["is_success"]`, `render_mode`; and the docs' MaskablePPO example."""

import json
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.passive_env_checker import env_render_passive_checker

from dualarm_sim.envs import HandoverBEnv, Tasks
from dualarm_sim.envs.tasks import only_region
from dualarm_sim.errors import DualarmError
from dualarm_sim.task.kinematics import wrap

ROOT = Path(__file__).resolve().parents[2]
IDS = ("dualarm/HandoverA-v0", "dualarm/HandoverB-v0", "dualarm/HandoverPhysicsA-v0", "dualarm/HandoverPhysicsB-v0")
KINEMATIC_IDS = IDS[:2]
BLACK, GOAL_GREEN = (0, 0, 0), (0x1A, 0x98, 0x50)  # the top view's block and goal arrows


def one_task(start, theta, goal, goal_theta) -> Tasks:
    return Tasks(np.array([start]), np.array([theta]), np.array([goal]), np.array([goal_theta]))


def test_importing_the_package_alone_registers_every_env_with_the_cells_step_cap(cell):
    # A fresh interpreter: this one has imported the env modules, and MuJoCo, already.
    probe = (
        "import json, sys, gymnasium, dualarm_sim; "
        f"print(json.dumps([{{i: gymnasium.spec(i).max_episode_steps for i in {IDS!r}}}, "
        "[m for m in ('torch', 'serial', 'mujoco') if m in sys.modules]]))"
    )
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    caps, heavy = json.loads(out)
    assert caps == dict.fromkeys(IDS, cell.task.max_steps)
    assert heavy == []


@pytest.mark.parametrize("env_id", KINEMATIC_IDS)
def test_a_made_env_ends_a_futile_episode_once_at_its_own_cap_as_nf(env_id):
    env = gym.make(env_id)
    ws = env.unwrapped.workspace
    cap = env.spec.max_episode_steps
    assert cap == env.unwrapped.core.rules.max_steps
    # The left arm shuttles the block between two hand-over points: never final, never ready.
    env.reset(options={"task": one_task(ws.mutual[0], 0.0, only_region(ws, 0)[0], 2.5)})
    for step in range(1, cap + 1):
        _, _, terminated, truncated, info = env.step(step % 2)
        assert (terminated, truncated, info["is_success"]) == (False, step == cap, False)
    assert info["outcome"] == "nf"


@pytest.mark.parametrize(
    "env_id, kwargs",
    [("dualarm/HandoverA-v0", {}), ("dualarm/HandoverB-v0", {}), ("dualarm/HandoverB-v0", {"noise": "nominal"})],
)
def test_action_masks_and_is_success_agree_with_info_on_every_step_through_the_wrappers(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    masks = env.get_wrapper_attr("action_masks")  # what sb3-contrib calls on a wrapped env
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=0)
    assert info["is_success"] is False
    endings, ruled_out = [], 0
    for _ in range(300):
        assert np.array_equal(masks(), info["action_mask"])
        ruled_out += not info["action_mask"].all()
        feasible = np.flatnonzero(info["action_mask"])
        action = rng.choice(feasible) if rng.random() < 0.9 else rng.integers(env.action_space.n)
        _, _, terminated, truncated, info = env.step(int(action))
        assert info["is_success"] is (info["outcome"] == "cr")
        if terminated or truncated:
            endings.append(info["outcome"])
            _, info = env.reset()
    assert ruled_out > 0 and len(endings) > 5  # the masks ruled actions out, over many episodes


def test_envs_render_nothing_by_default():
    env = HandoverBEnv()
    env.reset(seed=0)
    assert env.render_mode is None and env.render() is None


def test_an_unknown_render_mode_is_refused():
    with pytest.raises(ValueError, match="render_mode 'ansi'"):
        HandoverBEnv(render_mode="ansi")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a display is an X or Wayland server on Linux")
def test_human_rendering_without_a_display_is_refused_at_construction_saying_why(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(DualarmError, match="no display"):
        gym.make("dualarm/HandoverB-v0", render_mode="human")


def _mean_column(frame: np.ndarray, rgb) -> float:
    """Where, across the picture, the pixels of one arrow's colour lie on average."""
    near = np.all(np.abs(frame.astype(int) - rgb) < 40, axis=-1)
    return float(np.nonzero(near)[1].mean())


def test_the_top_view_draws_the_block_and_the_goal_where_they_lie():
    env = HandoverBEnv(render_mode="rgb_array")
    ws = env.workspace
    x = ws.points[:, 0]
    west, east, middle = int(x.argmin()), int(x.argmax()), int(ws.mutual[len(ws.mutual) // 2])

    def frame(start, goal):
        env.reset(options={"task": one_task(start, 0.0, goal, 0.0)})
        return env.render()

    # +x is rightwards in the picture: the other pixels of that colour stay, so the mean moves with the arrow.
    assert _mean_column(frame(east, middle), BLACK) > _mean_column(frame(west, middle), BLACK)
    assert _mean_column(frame(middle, east), GOAL_GREEN) > _mean_column(frame(middle, west), GOAL_GREEN)


@pytest.mark.physics
@pytest.mark.render
def test_physics_envs_render_the_top_camera_with_the_goal_card_at_the_goal_pose():
    env = gym.make("dualarm/HandoverPhysicsB-v0", render_mode="rgb_array")
    env.reset(seed=2)
    u = env.unwrapped
    frame = env_render_passive_checker(u)
    camera = u.core.cell.camera
    assert frame.shape == (camera.height, camera.width, 3) and frame.dtype == np.uint8
    xy, yaw = u.cell.goal_pose()
    assert xy == pytest.approx(u.workspace.points[u.state.goal], abs=1e-9)
    assert wrap(yaw - u.state.goal_theta) == pytest.approx(0.0, abs=1e-9)
    env.close()


@pytest.fixture
def torch_threads():
    """The process's torch threads put back after a test that sets them (the docs' example does)."""
    import torch

    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def test_the_docs_maskable_ppo_example_learns_taking_only_actions_the_mask_allows(tmp_path, monkeypatch, torch_threads):
    code = re.search(r"```python\n(.*?)```", (ROOT / "docs" / "rl.md").read_text(), re.S).group(1)
    # As written: the example sets torch's threads itself (on 2 cores, the default's took over 120 s).
    assert "torch.set_num_threads(1)" in code
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(code, "docs/rl.md", "exec"), scope)
    model, n = scope["model"], scope["env"].action_space.n
    buffer = model.rollout_buffer  # the last rollout of learning, with the masks MaskablePPO was given
    masks = buffer.action_masks.reshape(-1, n).astype(bool)
    actions = buffer.actions.reshape(-1).astype(int)
    assert model.num_timesteps >= 4096
    assert not masks.all()  # infeasible actions were masked out...
    assert masks[np.arange(len(actions)), actions].all()  # ...and the policy took none of them
    assert len(model.ep_success_buffer) > 0  # SB3 read info["is_success"] at the episodes' ends
    assert scope["info"]["outcome"] in ("cr", "crwa", "wr", "nf")  # its greedy episode ran to an end
