"""The checkers the envs' and the models' users run, run here so none of their findings comes back:
Gymnasium's env and render checkers and SB3's on every registered id, `gymnasium.make_vec` from a fresh
interpreter, the MuJoCo Menagerie model checks and `dm_control.mjcf.from_path` on every MJCF file, random
rollouts in every env mode (no running state without a feasible action), the action space's contract,
pickling, and the package installed from its wheel. (`rerun rrd verify` on a recording: test_cli.py.)"""

from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import sys
import sysconfig
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from dm_control import mjcf
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.passive_env_checker import env_render_passive_checker
from test_env_conventions import IDS, KINEMATIC_IDS, one_task

import dualarm_sim  # noqa: F401  (registers the envs)
from dualarm_sim.config import ASSETS_DIR
from dualarm_sim.envs import BatchedHandoverEnv, HandoverAEnv, HandoverBEnv
from dualarm_sim.envs.tasks import only_region
from dualarm_sim.errors import ActionError, ResetNeededError
from dualarm_sim.task.noise import NOISE_DIR

ROOT = Path(__file__).resolve().parents[2]
MJCF_FILES = sorted(ASSETS_DIR.rglob("*.xml"))
NOISE_PROFILES = sorted(p.stem for p in NOISE_DIR.glob("*.toml"))
PENETRATION = 1e-3  # m: Menagerie's bound on how deep any contact of a model's default state or keyframe is


def _marks(env_id: str) -> list:
    return [pytest.mark.physics, pytest.mark.render] if "Physics" in env_id else [pytest.mark.render]


def test_every_registered_id_is_one_these_checks_cover():
    assert sorted(i for i in gym.registry if i.startswith("dualarm/")) == sorted(IDS)


# -- Gymnasium and Stable-Baselines3 ------------------------------------------------------------------


@pytest.mark.parametrize("env_id", [pytest.param(i, marks=_marks(i)) for i in IDS])
def test_every_id_passes_gymnasiums_and_sb3s_checkers_and_renders_rgb_arrays(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, render_mode="rgb_array")
    # Gymnasium's render check makes every declared mode, "human" too, which no headless machine shows:
    # the passive render checker runs on the rgb_array env instead.
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker's warning is a finding
        check_env(env.unwrapped, skip_render_check=True)
        env.reset(seed=0)
        frame = env_render_passive_checker(env.unwrapped)
        sb3_check_env(env.unwrapped, warn=True, skip_render_check=True)
    camera = env.unwrapped.core.cell.camera  # the physics envs' frame is the top camera's
    assert frame.shape == ((camera.height, camera.width, 3) if "Physics" in env_id else (480, 640, 3))
    assert frame.dtype == np.uint8
    env.close()


@pytest.mark.parametrize("noise", NOISE_PROFILES)
@pytest.mark.parametrize("env_id", KINEMATIC_IDS)
def test_the_noise_modes_pass_gymnasiums_checker(env_id, noise):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(env_id, noise=noise).unwrapped, skip_render_check=True)


_MAKE_VEC = """
import json, sys
import gymnasium as gym
import numpy as np

out = {}
for env_id in sys.argv[2:]:
    envs = gym.make_vec("dualarm_sim:" + env_id, num_envs=2, vectorization_mode=sys.argv[1])
    obs, infos = envs.reset(seed=0)
    actions = np.array([np.flatnonzero(m)[0] for m in infos["action_mask"]])
    obs, rewards, terminated, truncated, infos = envs.step(actions)
    masks = [bool(m.any()) for m in infos["action_mask"]]
    out[env_id] = [list(obs.shape), bool(envs.observation_space.contains(obs)), masks]
    envs.close()
print(json.dumps(out))
"""


@pytest.mark.parametrize(
    "mode, ids",
    [
        pytest.param("sync", IDS, marks=pytest.mark.physics),
        ("async", KINEMATIC_IDS),
        # Two processes that each compile the cell and simulate a move: most of a minute on a busy 2-core host.
        pytest.param("async", IDS[2:], marks=[pytest.mark.physics, pytest.mark.slow]),
    ],
)
def test_make_vec_makes_the_envs_from_a_fresh_interpreter_by_their_module_qualified_ids(mode, ids):
    # A fresh interpreter outside the checkout: Gymnasium imports dualarm_sim itself, from the id's module part.
    done = subprocess.run(
        [sys.executable, "-c", _MAKE_VEC, mode, *ids], capture_output=True, text=True, cwd=Path.home(), timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout)
    for env_id in ids:
        shape, contained, masks = out[env_id]
        assert shape[0] == 2 and contained and all(masks), (env_id, out[env_id])


# -- the action space's contract ----------------------------------------------------------------------


@pytest.mark.parametrize("env_id", KINEMATIC_IDS)
@pytest.mark.parametrize("action", [-1, 392, 10_000, np.array([3]), 2.5, "3", None])
def test_an_action_outside_the_space_is_refused_with_one_clear_error(env_id, action):
    env = gym.make(env_id)
    env.reset(seed=0)
    before = env.unwrapped.state
    with pytest.raises(ActionError, match="not in .* action space"):
        env.step(action)
    assert env.unwrapped.state == before  # nothing moved


@pytest.mark.parametrize("action", [3, np.int64(3), np.array(3)])
def test_what_the_action_space_contains_is_accepted(action):
    env = gym.make("dualarm/HandoverB-v0")
    env.reset(seed=0)
    assert env.action_space.contains(action)
    env.step(action)


@pytest.mark.parametrize("env_id", KINEMATIC_IDS)
def test_step_and_action_masks_before_reset_say_to_reset(env_id):
    env = gym.make(env_id, disable_env_checker=True)
    with pytest.raises(ResetNeededError, match="before reset"):
        env.get_wrapper_attr("action_masks")()
    with pytest.raises(ResetNeededError, match="before reset"):
        env.unwrapped.step(0)


def test_the_batched_env_refuses_actions_outside_its_space():
    envs = BatchedHandoverEnv("b", 3)
    envs.reset(seed=0)
    n = envs.single_action_space.n
    for actions in ([0, 1, n], [0, -1, 2], [0, 1]):
        with pytest.raises(ActionError, match="actions"):
            envs.step(np.array(actions))


@pytest.mark.parametrize("env_id", KINEMATIC_IDS)
def test_an_episode_gymnasiums_time_limit_cuts_ends_as_nf(env_id):
    env = gym.make(env_id, max_episode_steps=3)
    ws = env.unwrapped.workspace
    # The left arm shuttles the block between two hand-over points: never final, never ready.
    env.reset(options={"task": one_task(ws.mutual[0], 0.0, only_region(ws, 0)[0], 2.5)})
    for step in range(1, 4):
        _, _, terminated, truncated, info = env.step(step % 2)
    assert (terminated, truncated, info["outcome"], info["is_success"]) == (False, True, "nf", False)


# -- random rollouts: no running state without a feasible action --------------------------------------


def _single_env_rollouts(env: gym.Env, episodes: int, seed: int) -> tuple[int, dict]:
    """Random feasible actions over `episodes`; asserts every running state has one. (steps, outcomes)."""
    rng = np.random.default_rng(seed)
    steps, outcomes = 0, {}
    for episode in range(episodes):
        _, info = env.reset(seed=seed + episode)
        done = False
        while not done:
            assert info["action_mask"].any(), f"episode {episode}: a running state with no feasible action"
            _, _, terminated, truncated, info = env.step(int(rng.choice(np.flatnonzero(info["action_mask"]))))
            done, steps = terminated or truncated, steps + 1
        outcomes[info["outcome"]] = outcomes.get(info["outcome"], 0) + 1
    return steps, outcomes


@pytest.mark.parametrize("noise", [None, *NOISE_PROFILES])
@pytest.mark.parametrize("env_class", [HandoverAEnv, HandoverBEnv])
def test_random_rollouts_never_leave_a_running_episode_without_a_feasible_action(env_class, noise):
    # A block lands where no arm reaches it in about 4 % of random noisy episodes (the batched test below
    # sees hundreds); the slow test runs 400 of each.
    episodes = 20 if noise is None else 40
    steps, outcomes = _single_env_rollouts(env_class(noise=noise), episodes, seed=1)
    assert steps > episodes and sum(outcomes.values()) == episodes


@pytest.mark.slow
@pytest.mark.parametrize("noise", NOISE_PROFILES)
@pytest.mark.parametrize("env_class", [HandoverAEnv, HandoverBEnv])
def test_many_random_noisy_rollouts_end_every_stranded_block_as_nf(env_class, noise):
    _, outcomes = _single_env_rollouts(env_class(noise=noise), 400, seed=2)
    assert outcomes.get("nf", 0) > 0


@pytest.mark.parametrize("noise", NOISE_PROFILES)
@pytest.mark.parametrize("arch", ["a", "b"])
def test_the_batched_env_ends_a_block_no_arm_reaches_as_nf(arch, noise):
    envs = BatchedHandoverEnv(arch, 256, noise=noise)
    rng = np.random.default_rng(0)
    _, infos = envs.reset(seed=0)
    ended = 0
    for _ in range(60):
        assert infos["action_mask"].any(axis=1).all()  # the states it returns: running or fresh
        actions = np.array([rng.choice(np.flatnonzero(m)) for m in infos["action_mask"]])
        _, _, terminated, truncated, infos = envs.step(actions)
        done = terminated | truncated
        stranded = ~infos["final_action_mask"].any(axis=1)
        assert (done | ~stranded).all()  # a state no action leaves has ended...
        assert (infos["outcome"][stranded & ~terminated] == 4).all()  # ...as nf (dynamics.NF)
        ended += int(done.sum())
    assert ended > 256


@pytest.mark.slow
@pytest.mark.physics
@pytest.mark.parametrize("env_id", IDS[2:])
def test_random_rollouts_in_physics_never_leave_a_running_episode_without_a_feasible_action(env_id):
    env = gym.make(env_id, max_steps=6, max_episode_steps=6)  # six moves an episode: seconds of physics each
    _, outcomes = _single_env_rollouts(env, 4, seed=5)
    assert sum(outcomes.values()) == 4


# -- pickling -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", [pytest.param(i, marks=_marks(i)) for i in (IDS[1], IDS[3])])
def test_an_env_pickles_after_rendering_and_the_copy_renders_and_steps(env_id):
    env = gym.make(env_id, render_mode="rgb_array").unwrapped
    _, info = env.reset(seed=2)
    frame = env.render()
    copy = pickle.loads(pickle.dumps(env))
    assert np.array_equal(copy.render(), frame)
    action = int(np.flatnonzero(info["action_mask"])[0])
    stepped, original = copy.step(action), env.step(action)
    assert copy.observation_space.contains(stepped[0])
    if "Physics" not in env_id:  # the kinematic copy goes on exactly as the original (a physics move is seconds)
        assert np.array_equal(stepped[0], original[0]) and stepped[1:4] == original[1:4]
    env.close()
    copy.close()


# -- the MJCF files: Menagerie's model checks, and PyMJCF reads each ----------------------------------


def _depth(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[float, list]:
    """The deepest contact (m, positive inside) of the state in `data`, and the geoms of those past 1 mm."""
    mujoco.mj_forward(model, data)
    depths = [-data.contact[i].dist for i in range(data.ncon)]
    deep = [
        (model.geom(data.contact[i].geom1).name, model.geom(data.contact[i].geom2).name, round(d * 1e3, 2))
        for i, d in enumerate(depths)
        if d > PENETRATION
    ]
    return max(depths, default=0.0), deep


@pytest.mark.physics
@pytest.mark.parametrize("path", MJCF_FILES, ids=lambda p: str(p.relative_to(ASSETS_DIR)))
def test_each_mjcf_file_passes_the_menagerie_model_checks(path):
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    # No deep contact at the model's default state, nor at any keyframe.
    assert _depth(model, data)[1] == [], "qpos0"
    for key in range(model.nkey):
        mujoco.mj_resetDataKeyframe(model, data, key)
        assert _depth(model, data)[1] == [], f"keyframe {model.key(key).name}"
    # Every servo's control range lies within its joint's range.
    for a in range(model.nu):
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and model.actuator_ctrllimited[a]:
            joint = model.actuator_trnid[a, 0]
            lo, hi = model.actuator_ctrlrange[a]
            if model.jnt_limited[joint]:
                assert model.jnt_range[joint, 0] - 1e-9 <= lo <= hi <= model.jnt_range[joint, 1] + 1e-9
    # Steps under control noise with no warning (Menagerie: a second of random controls).
    rng = np.random.default_rng(0)
    mujoco.mj_resetData(model, data)
    low, high = model.actuator_ctrlrange.T
    for _ in range(int(1.0 / model.opt.timestep)):
        data.ctrl[:] = rng.uniform(low, high)
        mujoco.mj_step(model, data)
    assert [mujoco.mjtWarning(w).name for w in range(len(data.warning)) if data.warning[w].number] == []
    assert np.isfinite(data.qpos).all()


@pytest.mark.physics
def test_the_scenes_default_state_is_parked_and_its_keyframes_controls_hold_it():
    model = mujoco.MjModel.from_xml_path(str(ASSETS_DIR / "scene" / "scene.xml"))
    data = mujoco.MjData(model)
    key = model.key("park")
    np.testing.assert_allclose(model.qpos0[: key.qpos.size - 7], key.qpos[:-7], atol=0.02)  # arms (not the block)
    mujoco.mj_resetDataKeyframe(model, data, key.id)
    start, fastest = data.qpos.copy(), 0.0
    for _ in range(int(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
        fastest = max(fastest, float(np.abs(data.qvel).max()))
    assert fastest < 0.5  # rad/s (or m/s): it holds, not sets off
    np.testing.assert_allclose(data.qpos[:-7], start[:-7], atol=0.01)
    assert _depth(model, data)[1] == []


@pytest.mark.parametrize("path", MJCF_FILES, ids=lambda p: str(p.relative_to(ASSETS_DIR)))
def test_pymjcf_reads_each_mjcf_file(path):
    model = mjcf.from_path(str(path))
    assert model.find_all("body") or model.find_all("geom")


# -- the package, installed from its wheel ------------------------------------------------------------


def _copy_of_the_tree(to: Path) -> Path:
    """The checkout without what building leaves in it, so the wheel is built from the sources alone."""
    skip = shutil.ignore_patterns(".git", ".venv", "build", "*.egg-info", "__pycache__", "runs", "*_out", ".*cache")
    return Path(shutil.copytree(ROOT, to / "src", ignore=skip))


@pytest.mark.slow
def test_the_package_works_installed_from_its_wheel_in_a_fresh_virtualenv(tmp_path):
    src = _copy_of_the_tree(tmp_path)
    wheels = tmp_path / "wheels"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    build = [*pip, "wheel", str(src), "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels)]
    subprocess.run(build, check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    site = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # The dependencies: this environment's site-packages, added after the venv's own (no .pth run there, so
    # no editable install of the checkout comes with them).
    Path(site, "dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    # No PYTHONPATH: the checkout must not be found. --ignore-installed: the editable install among the
    # dependencies is another environment's, which pip would take for this one's.
    env = {"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": str(tmp_path), "MUJOCO_GL": "egl"}
    install = [python, "-m", "pip", "install", "--no-deps", "--ignore-installed", "-q", str(wheel)]
    subprocess.run(install, check=True, env=env, timeout=300)

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()

    def run(*argv: str) -> dict:
        done = subprocess.run(argv, cwd=elsewhere, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, f"{argv}: {done.stderr[-2000:]}"
        return json.loads(done.stdout) if "--json" in argv else {"out": done.stdout}

    where = run(
        str(python), "-c", "import dualarm_sim, dualarm_sim.config as c; print(dualarm_sim.__file__, c.ASSETS_DIR)"
    )
    assert where["out"].split() == [f"{site}/dualarm_sim/__init__.py", f"{site}/dualarm_sim/assets"]
    dualarm = str(venv / "bin" / "dualarm")
    plan = run(dualarm, "plan", "--episodes", "3", "--json")
    assert plan["episodes"] == 3 and plan["success_rate"] == 1.0
    physics = run(dualarm, "eval", "--policy", "checkpoints/arch_b", "--env", "physics", "--episodes", "1", "--json")
    assert physics["episodes"] == 1 and physics["policy"].startswith(f"{site}/dualarm_sim/checkpoints/")
    trained = run(dualarm, "train", "--arch", "b", "--steps", "200", "--out", "run", "--json")
    assert {Path(f).name for f in trained["files"]} >= {"policy.pt", "policy.json"}
