"""The simulator's performance figures of `dualarm bench` (the envs, the planner, physics): medians and
percentiles, never asserted by tests. The learner's and the policy's are in `training.bench`."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from dualarm_sim.envs.batched import BatchedHandoverEnv
from dualarm_sim.envs.core import ConfigSource, HandoverCore, resolve_config
from dualarm_sim.envs.handover import HandoverBEnv
from dualarm_sim.envs.tasks import evaluation_tasks
from dualarm_sim.task.planner import planner_for


def env_step_us(config: ConfigSource = None, steps: int = 20_000, seed: int = 0) -> float:
    """Median wall time of one unwrapped single-env step (architecture b, random actions), µs."""
    env = HandoverBEnv(config=config)
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, env.action_space.n, steps)
    env.reset(seed=seed)
    times = np.empty(steps)
    for i, action in enumerate(actions):
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(int(action))
        times[i] = time.perf_counter() - t0
        if terminated or truncated:
            env.reset()
    return float(np.median(times) * 1e6)


def batched_steps_per_s(
    config: ConfigSource = None, num_envs: int = 4096, batches: int = 100, seed: int = 0, repeats: int = 5
) -> float:
    """Env-steps per second of the batched architecture-b env (random actions), median of repeats."""
    env = BatchedHandoverEnv("b", num_envs, config=config)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, env.single_action_space.n, (batches, num_envs))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        rates.append(batches * num_envs / (time.perf_counter() - t0))
    return float(np.median(rates))


def planner_latency_ms(config: ConfigSource = None, queries: int = 1000, seed: int = 0) -> tuple[float, float]:
    """p50 and p99 of one planner query from a random task's start (architecture b), ms."""
    core = HandoverCore.build(config, "b")
    planner = planner_for(core.ws, core.rules)
    tasks, _ = evaluation_tasks(core.ws, "b", seed, queries)
    times = np.empty(queries)
    for i in range(queries):
        t0 = time.perf_counter()
        planner.solve_b(int(tasks.start[i]), float(tasks.theta[i]), int(tasks.goal[i]), float(tasks.goal_theta[i]))
        times[i] = time.perf_counter() - t0
    return float(np.percentile(times, 50) * 1e3), float(np.percentile(times, 99) * 1e3)


_SPIN = "import sys\nsys.stdout.write('.')\nsys.stdout.flush()\nwhile True:\n    pass\n"


@contextmanager
def busy_cores(count: int | None = None) -> Iterator[None]:
    """`count` busy-loop processes (default: one per core) for the block's duration; always stopped."""
    procs = []
    try:
        for _ in range(count or os.cpu_count() or 1):
            procs.append(subprocess.Popen([sys.executable, "-c", _SPIN], stdout=subprocess.PIPE))
        for proc in procs:
            proc.stdout.read(1)  # type: ignore[union-attr]  # stdout=PIPE; spinning, past its start-up
        yield
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait()
            proc.stdout.close()  # type: ignore[union-attr]  # stdout=PIPE


def physics_speed(config: ConfigSource = None, moves: int = 5, seed: int = 0) -> tuple[float, float]:
    """(median simulated seconds per wall second, median physics steps per second) of full pick-and-places.

    MuJoCo steps on one thread, so this is one core's figure."""
    from dualarm_sim.physics.check import random_moves
    from dualarm_sim.physics.simulation import PhysicsCell

    cell = PhysicsCell(resolve_config(config))
    rtf, rate = [], []
    for arm, pick, place, yaw in random_moves(cell.config, moves, seed):
        cell.reset(pick, yaw)
        t0 = time.perf_counter()
        result = cell.pick_and_place(arm, pick, place)
        wall = time.perf_counter() - t0
        rtf.append(result.sim_time / wall)
        rate.append(result.sim_time / cell.model.opt.timestep / wall)
    return float(np.median(rtf)), float(np.median(rate))


def sensing_speed(config: ConfigSource = None, preset: str = "wide", episodes: int = 4, seed: int = 0) -> dict:
    """Wall and CPU seconds per move of the planner's episodes in `preset`'s physics cells, closed loop, with
    rendered sensing (each new cell's camera calibration included) and with the model fitted to it, on the
    same tasks in this process (one core; the renderer's own threads count in the CPU time)."""
    from dualarm_sim.experiments.evaluation import EvalSettings, run_tasks
    from dualarm_sim.physics.randomization import load_preset
    from dualarm_sim.task.planner import PlannerPolicy

    cell, cells = resolve_config(config), load_preset(preset)
    out: dict = {}
    for sensing in ("model", "rendered"):
        settings = EvalSettings("physics", randomize=cells, closed_loop=True, sensing=sensing)
        wall, cpu = time.perf_counter(), time.process_time()
        run = run_tasks(PlannerPolicy, "b", cell, seed, episodes, settings)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        moves = max(1, sum(e.moves for e in run.episodes))
        out[f"sensing_{sensing}_move_s"], out[f"sensing_{sensing}_move_cpu_s"] = wall / moves, cpu / moves
    out["sensing_rendered_to_model"] = out["sensing_rendered_move_s"] / out["sensing_model_move_s"]
    out["sensing_rendered_to_model_cpu"] = out["sensing_rendered_move_cpu_s"] / out["sensing_model_move_cpu_s"]
    return out


def camera_calibration_s(config: ConfigSource = None, preset: str = "wide", cells: int = 5, seed: int = 0) -> float:
    """Median wall time of one randomized cell's camera calibration (`physics.sensing.calibrated_camera`), s."""
    from dualarm_sim.physics.randomization import load_preset
    from dualarm_sim.physics.rendering import CellCamera
    from dualarm_sim.physics.sensing import calibrated_camera
    from dualarm_sim.physics.simulation import PhysicsCell, randomized_cell

    config = resolve_config(config)
    pristine, draws = PhysicsCell(config).scene, load_preset(preset)
    times = []
    for k in range(cells):
        variation = draws.draw(np.random.default_rng([seed, k]))
        cell = randomized_cell(config, variation, pristine)
        with CellCamera(cell, config, noise=variation, rng=np.random.default_rng([seed, k, 5])) as camera:
            t0 = time.perf_counter()
            calibrated_camera(cell, config, camera)  # no key: calibrated here, never taken from a cache
            times.append(time.perf_counter() - t0)
    return float(np.median(times))


def run_all(config: ConfigSource = None, quick: bool = False) -> dict:
    """The simulator's figures (the env, the planner, physics); training's are `training.bench.run_all`'s."""
    scale = 10 if quick else 1
    p50, p99 = planner_latency_ms(config, queries=1000 // scale)
    rtf, physics_rate = physics_speed(config, moves=2 if quick else 10)
    return {
        "env_step_us": env_step_us(config, steps=20_000 // scale),
        "batched_steps_per_s": batched_steps_per_s(config, batches=100 // scale, repeats=5 if not quick else 1),
        "planner_p50_ms": p50,
        "planner_p99_ms": p99,
        "physics_realtime_factor": rtf,
        "physics_steps_per_s": physics_rate,
        **sensing_speed(config, episodes=1 if quick else 4),
        "camera_calibration_s": camera_calibration_s(config, cells=2 if quick else 5),
    }
