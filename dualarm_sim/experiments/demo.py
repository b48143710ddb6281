"""The main job on the embedded defaults (`dualarm demo`, `make demo`): every part of the project, measured once.

    from dualarm_sim.experiments import demo
    results = demo.run(load_config(), Path("demo_out"), demo.DemoSettings(episodes=100))

In order: the manipulation spaces and their picture, the planner on a task set of each architecture, the
shipped arch_b policy on the same tasks, random moves and tasks in the MuJoCo cell, a short `compare` open
and closed loop, a camera calibration of a mounted-off camera, a short `vision-check`, rendered against
model sensing, a camera-guided `deploy` on a virtual cell drawn from the wide preset, and the real cell's
bring-up on a virtual one: `doctor`'s checklist, then `identify` of a wide cell scored against its truth.
What the shipped policies, the camera calibration, the deploy and the bring-up need from the training and
hardware packages the caller passes in (`policies`, `calibrate_camera`, `deploy_virtual`, `bring_up`), so
this module imports neither; each part's
figures go to `show(part, figures)` as they come, and all of them into demo.json.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_sim.config import CHECKPOINTS_DIR, CellConfig
from dualarm_sim.experiments.compare import CompareSettings, compare
from dualarm_sim.experiments.evaluation import EvalSettings, run_tasks
from dualarm_sim.experiments.policies import TrainedPolicy, trained
from dualarm_sim.experiments.report import planner_statistics
from dualarm_sim.progress import Progress, quiet
from dualarm_sim.task.planner import DEFAULT_MAX_MOVES, PlannerPolicy

CHECKPOINTS = CHECKPOINTS_DIR
# The policies the demo runs, when this checkout has them: each architecture's plain and randomized pair.
SHIPPED = ("arch_a", "arch_a_randomized", "arch_b", "arch_b_randomized")
COMPARED = ("arch_b", "arch_b_randomized")  # the pair the closing `compare` runs in every env
DEMO_PERTURB = 0.3  # the closed-loop check: a hand moves the block or the goal after 30 % of the steps
DEMO_CAMERA_OFFSET_MM = (12.0, -8.0, 15.0)
CAMERA_MARKS = 9

# calibrate_camera(config, offset in m, calibration file to write, its header) -> (found position m, RMS px, marks)
CameraCalibration = Callable[[CellConfig, np.ndarray, Path, str], tuple[np.ndarray, float, int]]
# deploy_virtual(config, policy, episodes, seed, log file) -> deploy's summary, on a virtual `wide` cell, guided
VirtualDeploy = Callable[[CellConfig, TrainedPolicy, int, int, Path], dict]
# bring_up(config, poses per arm, seed, folder for identify's files) -> {"doctor": ..., "identify": ...}
BringUp = Callable[[CellConfig, int, int, Path], dict]
Show = Callable[[str, Any], None]


@dataclass(frozen=True)
class DemoSettings:
    """How much of each part: planner tasks (`episodes`), physics moves and tasks, compare tasks, scenes."""

    episodes: int = 1000
    seed: int = 0
    max_moves: int = DEFAULT_MAX_MOVES
    physics_moves: int = 20
    physics_episodes: int = 10
    compare_episodes: int = 3
    vision_poses: int = 10
    deploy_episodes: int = 2
    identify_poses: int = 6


def _ignore(part: str, figures: Any) -> None:
    return None


def run(
    config: CellConfig,
    out: Path,
    settings: DemoSettings = DemoSettings(),
    policies: Mapping[str, TrainedPolicy] | None = None,
    calibrate_camera: CameraCalibration | None = None,
    progress: Progress = quiet,
    show: Show = _ignore,
    deploy_virtual: VirtualDeploy | None = None,
    bring_up: BringUp | None = None,
) -> dict:
    """Every part in turn; returns (and writes to out/demo.json) their figures. `policies`: the shipped
    policies by name (SHIPPED; a missing one is skipped); `calibrate_camera`, `deploy_virtual`, `bring_up`:
    None skips the camera part, the deploy part, the bring-up part."""
    from dualarm_sim.experiments.plots import workspace_figure
    from dualarm_sim.task.workspace import workspace_for

    policies = policies or {}
    ws = workspace_for(config)
    sizes = ws.sizes()
    picture = workspace_figure(ws, config, out / "workspace.png")
    show("workspace", sizes)
    s = settings
    planner = [planner_statistics(config, arch, s.episodes, s.seed, s.max_moves, progress) for arch in ("a", "b")]
    show("planner", planner)
    results: dict[str, Any] = {
        "workspace": sizes,
        "planner": planner,
        "arch_b_policy": _policy(config, s, policies.get("arch_b"), planner[1], progress, show),
        "physics": _physics(config, s, policies.get("arch_b"), progress, show),
        "robust": _robust(config, s, policies, progress, show),
        "compare": _compare(config, s, policies, progress, show),
        "camera": _camera(config, out, calibrate_camera, show),
        "vision": _vision(config, s, out, progress, show),
        "sensing": _sensing(config, s, policies.get("arch_b_randomized"), progress, show),
        "deploy": _deploy(config, s, out, policies.get("arch_b_randomized"), deploy_virtual, show),
        "bring_up": _bring_up(config, s, out, bring_up, show),
    }
    path = out / "demo.json"
    path.write_text(json.dumps(results, indent=2))
    parts = (results["camera"], results["vision"], results["deploy"], results["bring_up"])
    return {**results, "files": [str(picture), *(part["file"] for part in parts if part), str(path)]}


def _policy(
    config: CellConfig, s: DemoSettings, policy: TrainedPolicy | None, planner_b: dict, progress: Progress, show: Show
) -> dict | None:
    """The shipped arch_b policy on the planner's tasks (architecture b, same seed)."""
    if policy is None:
        show("arch_b_policy", None)
        return None
    summary = run_tasks(
        policy.for_env,
        "b",
        config,
        s.seed,
        s.episodes,
        terms=policy.terms,
        label="shipped arch_b policy",
        progress=progress,
    ).summary()
    summary.update(seed=s.seed, policy=str(CHECKPOINTS / "arch_b"))
    show("arch_b_policy", (summary, planner_b))
    return summary


def _physics(config: CellConfig, s: DemoSettings, policy: TrainedPolicy | None, progress: Progress, show: Show) -> dict:
    """Random moves in physics against the kinematic model, then the planner and arch_b in the MuJoCo cell."""
    from dualarm_sim.physics.check import physics_check

    with progress(s.physics_moves, "moves in physics") as tick:
        check = physics_check(config, s.physics_moves, s.seed, on_move=lambda _: tick())
    physics, n = EvalSettings("physics"), s.physics_episodes
    runs = {
        "planner": run_tasks(
            PlannerPolicy, "b", config, s.seed, n, physics, label="planner in physics", progress=progress
        ).summary()
    }
    if policy is not None:
        runs["arch_b DQN"] = run_tasks(
            policy.for_env, "b", config, s.seed, n, physics, policy.terms, "arch_b in physics", progress
        ).summary()
    for run_ in runs.values():
        run_.update(seed=s.seed, env="physics")
    show("physics", runs)
    return {"check": check, "episodes": runs}


def _robust(
    config: CellConfig, s: DemoSettings, policies: Mapping[str, TrainedPolicy], progress: Progress, show: Show
) -> dict:
    """`train --randomize` at work: each architecture's plain policy and its randomized one on the planner's
    tasks in the kinematic env, noise-free and on the camera-guided noise the randomized one trained for."""
    from dualarm_sim.task.noise import CLOSED_LOOP_PROFILE, load_noise_profile

    noise = load_noise_profile(CLOSED_LOOP_PROFILE)
    modes = {"clean": EvalSettings(), "noise": EvalSettings(noise=noise)}
    runs = {
        name: {
            mode: run_tasks(
                policy.for_env, policy.arch, config, s.seed, s.episodes, on, policy.terms, f"{name}, {mode}", progress
            ).summary()
            for mode, on in modes.items()
        }
        for name, policy in policies.items()
        if name in SHIPPED
    }
    figures = {"noise": noise.name, "episodes": s.episodes, "runs": runs}
    show("robust", figures)
    return figures


def _compare(
    config: CellConfig, s: DemoSettings, policies: Mapping[str, TrainedPolicy], progress: Progress, show: Show
) -> dict:
    """The shipped arch_b against arch_b_randomized in the envs of `compare` (a few tasks), the physics cell
    open loop and then camera-guided."""
    from dualarm_sim.physics.randomization import load_preset
    from dualarm_sim.task.noise import CLOSED_LOOP_PROFILE, load_noise_profile

    wide = load_preset("wide")
    compared = {}
    for closed_loop in (False, True):
        noise = load_noise_profile(CLOSED_LOOP_PROFILE if closed_loop else None)
        physics = EvalSettings("physics", closed_loop=closed_loop, workers=os.cpu_count() or 1)
        settings = CompareSettings(noise, wide, perturb=DEMO_PERTURB, physics=physics)
        runs = {
            name: compare(
                trained(policies[name], name), config, s.seed, s.compare_episodes, settings, progress=progress
            )[0]
            for name in COMPARED
            if name in policies
        }
        show(
            "compare",
            {
                "closed_loop": closed_loop,
                "runs": runs,
                "noise": noise.name,
                "preset": wide.name,
                "perturb": DEMO_PERTURB,
            },
        )
        loop = ", closed loop" if closed_loop else ", open loop"
        compared.update({f"{name}{loop}": r for name, r in runs.items()})
    return compared


def _camera(config: CellConfig, out: Path, calibrate_camera: CameraCalibration | None, show: Show) -> dict:
    """Camera calibration on the virtual cell, its camera mounted off by DEMO_CAMERA_OFFSET_MM."""
    if calibrate_camera is None:
        return {}
    path = out / "camera.toml"
    position, rms, marks = calibrate_camera(
        config,
        np.array(DEMO_CAMERA_OFFSET_MM) * 1e-3,
        path,
        f"dualarm demo: the virtual cell's camera, mounted {DEMO_CAMERA_OFFSET_MM} mm off",
    )
    found = [round(float(v), 2) for v in 1e3 * (position - np.asarray(config.camera.position))]
    camera = {"offset_mm": list(DEMO_CAMERA_OFFSET_MM), "found_mm": found, "rms_px": rms, "file": str(path)}
    show("camera", {**camera, "marks": marks})
    return camera


def _vision(config: CellConfig, s: DemoSettings, out: Path, progress: Progress, show: Show) -> dict:
    """`vision-check` on a few scenes of a wide cell: perception on rendered frames after calibration."""
    from dualarm_sim.experiments.plots import vision_check_figure
    from dualarm_sim.experiments.vision_check import vision_check
    from dualarm_sim.physics.randomization import load_preset

    with progress(s.vision_poses, "vision-check scenes") as tick:
        errors = vision_check(config, load_preset("wide"), s.vision_poses, s.seed, on_pose=tick)
    plot = vision_check_figure(
        errors, out / "vision_check.png", f"vision-check: {s.vision_poses} scenes of wide cells, seed {s.seed}"
    )
    summary = {name: e.summary() for name, e in errors.items()}
    show("vision", summary)
    return {**summary, "poses": s.vision_poses, "file": str(plot)}


def _sensing(config: CellConfig, s: DemoSettings, policy: TrainedPolicy | None, progress: Progress, show: Show) -> dict:
    """arch_b_randomized in wide physics cells, camera-guided, sensing through rendered frames and through the
    model fitted to them, on the same few tasks and cells."""
    from dualarm_sim.physics.randomization import load_preset

    if policy is None:
        return {}
    runs = {
        mode: run_tasks(
            policy.for_env,
            "b",
            config,
            s.seed,
            s.compare_episodes,
            EvalSettings(
                "physics", randomize=load_preset("wide"), workers=os.cpu_count() or 1, closed_loop=True, sensing=mode
            ),
            policy.terms,
            f"arch_b_randomized, {mode} sensing",
            progress,
        ).summary()
        for mode in ("rendered", "model")
    }
    show("sensing", runs)
    return {
        mode: {k: r[k] for k in ("episodes", "success_rate", "mean_moves", "wall_s_per_move", "sensing")}
        for mode, r in runs.items()
    }


def _deploy(
    config: CellConfig,
    s: DemoSettings,
    out: Path,
    policy: TrainedPolicy | None,
    deploy_virtual: VirtualDeploy | None,
    show: Show,
) -> dict:
    """arch_b_randomized deployed, camera-guided, on a virtual cell drawn from the wide preset: the real
    cell's driver, perception and loop over a pty, the controller believing cell.toml."""
    if policy is None or deploy_virtual is None:
        return {}
    log = out / "deploy.jsonl"
    summary = deploy_virtual(config, policy, s.deploy_episodes, s.seed + 1, log)
    figures = {k: summary[k] for k in ("episodes", "success_rate", "mean_moves", "wall_time_s", "seed")}
    show("deploy", figures)
    return {**figures, "file": str(log)}


def _bring_up(config: CellConfig, s: DemoSettings, out: Path, bring_up: BringUp | None, show: Show) -> dict:
    """The real cell's first steps on a virtual one: the bring-up checklist, then the cell identified (a wide
    cell of seed + 1, `identify_poses` poses per arm), its fit scored against the drawn truth."""
    if bring_up is None:
        return {}
    figures = bring_up(config, s.identify_poses, s.seed + 1, out / "identify")
    show("bring_up", figures)
    return {**figures, "file": str(out / "identify" / "cell.toml")}
