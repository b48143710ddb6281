"""One deploy run over a task set: `DeployEnv` (the `CellEnv` of the real cell), each episode played and
logged, its `EpisodeReport`, and the run's `DeployResult` with the park's outcome.

An episode succeeds when its final move leaves the block within the orientation tolerance of the goal yaw
and within one grid spacing of the goal point (by the simulation's truth in virtual mode, by the camera on
the cell).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.envs.cell_env import GOAL_NOT_SEEN, CellEnv
from dualarm_sim.envs.core import PolicyTerms
from dualarm_sim.envs.tasks import Tasks
from dualarm_sim.errors import UnreachableError
from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.eye import Eye, Look
from dualarm_sim.task import dynamics, moves
from dualarm_sim.task.kinematics import angle_error
from hardware.camera import Camera
from hardware.deploy.log import DeployLog, mm
from hardware.deploy.rig import VirtualRig
from hardware.deploy.settings import DeployError, DeployInterrupted, Loop
from hardware.errors import HardwareError
from hardware.real_cell import CameraSenses, RealCell
from hardware.servo_arms import ServoArms

if TYPE_CHECKING:
    from dualarm_sim.task.workspace import Workspace


# -- the env -------------------------------------------------------------------------------------


class DeployEnv(CellEnv):
    """The hand-over task on the real cell (`RealCell`): the physics evaluation's env (`CellEnv`), the
    start where the camera sees the block, the goal the goal card's (or the typed one: `read_goal` off)."""

    metadata = {"render_modes": []}
    cell: RealCell

    def __init__(
        self,
        config: CellConfig,
        arch: str,
        cell: RealCell,
        encoding: str = "raw",
        final_robot: str | None = None,
        max_steps: int | None = None,
        **options: Any,
    ) -> None:
        self.arch = arch
        core: dict[str, Any] = {"final_robot": final_robot} if arch == "a" else {}
        super().__init__(config, encoding, max_steps, **options, **core)
        self.cell = cell

    def _prepare(self, seed: int) -> None:
        self.cell.senses.episode()

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, info = super().reset(seed=seed, options=options)  # a goal card not in view: CellEnv's VisionError
        if not info["action_mask"].any():
            assert self._seen is not None  # the start was seen
            xy = self._seen[0]
            raise DeployError(
                f"the block at ({1e3 * xy[0]:.0f}, {1e3 * xy[1]:.0f}) mm is where no arm can pick "
                f"it (outside M'); put it back in the arms' reach"
            )
        return obs, info


# -- one run -------------------------------------------------------------------------------------


@dataclass
class EpisodeReport:
    outcome: str  # the env's: cr / crwa / wr / nf, judged on what the camera saw
    success: bool  # the final move left the block within epsilon of the goal yaw and a grid spacing of it
    moves: int
    goal_mm: list[float]
    goal_deg: float
    final_position_error_mm: float | None  # of the block after the final move (truth in virtual mode)
    final_yaw_error_deg: float | None
    judged_by: str  # "simulation truth", "camera" or "kinematic prediction (dry run)"
    vision_fault: bool = False  # the camera could not read the block or a card: nf (--keep-going's)


@dataclass
class DeployResult:
    episodes: list[EpisodeReport] = field(default_factory=list)
    vision_errors: list[tuple[float, float]] = field(default_factory=list)  # m, rad against the truth
    observations: int = 0
    wall_time_s: float = 0.0
    log: str = ""
    skipped_tasks: int = 0

    def summary(self) -> dict:
        n = len(self.episodes)
        errors = np.array(self.vision_errors) if self.vision_errors else None
        outcomes = {k: sum(e.outcome == k for e in self.episodes) for k in dynamics.OUTCOMES[1:]}
        return {
            "episodes": n,
            "success_rate": sum(e.success for e in self.episodes) / n if n else 0.0,
            "mean_moves": float(np.mean([e.moves for e in self.episodes])) if n else 0.0,
            "vision_error": {
                "position_mm_median": None if errors is None else round(1e3 * float(np.median(errors[:, 0])), 3),
                "yaw_deg_median": None if errors is None else round(math.degrees(float(np.median(errors[:, 1]))), 3),
                "observations": self.observations,
            },
            "outcomes": outcomes,
            "vision_faults": sum(e.vision_fault for e in self.episodes),
            "results": [e.__dict__ for e in self.episodes],
            "skipped_tasks": self.skipped_tasks,
            "wall_time_s": round(self.wall_time_s, 2),
            "log": self.log,
        }


def run_deploy(
    config: CellConfig,
    make_policy: Callable,
    arch: str,
    terms: PolicyTerms,
    tasks: Tasks,
    final_arms: np.ndarray | None,
    *,
    hardware: ServoArms,
    camera: Camera,
    log: DeployLog,
    rig: VirtualRig | None = None,
    predict: bool = False,
    settle: float = moves.SETTLE,
    on_episode: Callable[[], None] | None = None,
    notes: dict | None = None,
    on_step: Callable | None = None,
    on_look: Callable[[Look], None] | None = None,
    echo: Callable[[str], None] = print,
    loop: Loop = Loop(),
    seed: int = 0,
) -> DeployResult:
    """Run every task once on the cell; a fault parks the arms and raises DeployError (the log complete).

    `notes`: more of the run's settings for the log's start record (`skipped_tasks`: how many drawn tasks the
    camera could not see); `on_look(look)` after every look of the camera (`Eye.on_look`)."""
    t0 = time.monotonic()
    senses = CameraSenses(Eye(camera, config, on_look=on_look), log, hand=rig, predict=predict)
    cell = RealCell(hardware, senses, log, rig.pause if rig is not None else time.sleep, settle, echo, hand=rig)
    envs = _envs(config, arch, cell, terms, make_policy, loop)
    result = DeployResult(log=str(log.path), skipped_tasks=int((notes or {}).get("skipped_tasks", 0)))
    _log_start(log, config, arch, len(tasks), loop, rig, notes)
    status, reason, park = "ok", None, None
    try:
        cell.start()
        for report in _episodes(cell, envs, arch, tasks, final_arms, rig, loop, predict, seed, on_step):
            result.episodes.append(report)
            if on_episode is not None:
                on_episode()
        park = cell.finish()
        reason = "finished"
    except KeyboardInterrupt:
        status, reason = "interrupted", "interrupted (Ctrl-C)"
        park = cell.park_after_fault()
    except (HardwareError, VisionError, DeployError) as exc:
        status, reason = "error", str(exc)
        log.write("error", kind=type(exc).__name__, message=str(exc))
        park = cell.park_after_fault()
    except BaseException as exc:  # a bug, not a fault of the cell: no park is tried, the traceback goes on
        status, reason = "error", f"{type(exc).__name__}: {exc}"
        park = "the arms were NOT parked: an unexpected error (check them before powering the servos again)"
        raise
    finally:
        message = _end(result, cell, t0, status, reason, park)
    if status == "interrupted":
        raise DeployInterrupted(f"{message}; log: {log.path}")
    if status == "error":
        raise DeployError(f"deploy stopped: {message}; log: {log.path}")
    return result


def _log_start(
    log: DeployLog, config: CellConfig, arch: str, episodes: int, loop: Loop, rig: VirtualRig | None, notes: dict | None
) -> None:
    """The log's start record: the run's settings, the caller's `notes` first, and the virtual cell's variation."""
    log.write(
        "start",
        **(notes or {}),
        episodes=episodes,
        arch=arch,
        cell_hash=config.hash,
        closed_loop=loop.closed_loop,
        self_calibrate=loop.self_calibrate,
        goal_from_camera=loop.read_goal,
        perturb=loop.perturb,
        variation=rig.variation.changed() if rig and rig.variation else None,
    )


def _episodes(
    cell: RealCell,
    envs: dict[int | None, tuple[DeployEnv, Callable]],
    arch: str,
    tasks: Tasks,
    final_arms: np.ndarray | None,
    rig: VirtualRig | None,
    loop: Loop,
    predict: bool,
    seed: int,
    on_step: Callable | None,
) -> Iterator[EpisodeReport]:
    """Every task played once, in order, each in the env of its final arm, its report yielded as it ends.

    Architecture a's final arm, where the goal card is read, is the card's as the camera sees it (on the
    virtual cell too, once the rig has laid it): never the task's."""
    ws = envs[next(iter(envs))][0].core.ws
    for i in range(len(tasks)):
        _set_up(tasks[i], i, ws, cell.log, rig, goal_known=not loop.read_goal or rig is not None)
        final = int(final_arms[i]) if final_arms is not None else None
        if loop.read_goal and arch == "a":
            final = _final_arm_seen(cell, ws)
        env, policy = envs[final]
        try:
            report = _episode(env, policy, tasks[i], cell.log, rig, predict, seed + i, on_step)
        except VisionError as exc:
            if not loop.keep_going:
                raise
            report = _vision_fault(cell, env, tasks[i], exc)
        yield report


def _vision_fault(cell: RealCell, env: DeployEnv, task: Tasks, exc: VisionError) -> EpisodeReport:
    """The episode a vision fault ended (--keep-going): logged, the arms parked, scored nf as the simulator's
    evaluation scores it; the rig lays out the next task as the person would after putting the block back."""
    cell.log.write("error", kind=type(exc).__name__, message=str(exc))
    cell.park_after_fault()
    goal_xy, goal_theta = env.core.ws.points[int(task.goal[0])], float(task.goal_theta[0])
    report = EpisodeReport(
        outcome="nf",
        success=False,
        moves=int(env.moves),
        goal_mm=mm(goal_xy),
        goal_deg=round(math.degrees(goal_theta), 2),
        final_position_error_mm=None,
        final_yaw_error_deg=None,
        judged_by=f"vision fault: {exc}",
        vision_fault=True,
    )
    cell.log.write("result", **report.__dict__)
    return report


def _end(
    result: DeployResult, cell: RealCell, t0: float, status: str, reason: str | None, park: str | None
) -> str | None:
    """The run's end, however it came: the result's last figures, the log's end record, the port let go after a
    fault, the log closed. Returns what stopped the run and how the park went (None when it finished)."""
    result.vision_errors, result.observations = cell.senses.observer.errors, cell.senses.observer.observations
    result.wall_time_s = time.monotonic() - t0
    message = None if status == "ok" else f"{reason}; {park}"
    cell.log.write("end", status=status, reason=reason, park=park, message=message, summary=_short(result.summary()))
    if status != "ok":
        try:
            cell.arms.disconnect()
        except HardwareError:
            pass
    cell.log.close()
    return message


def _envs(
    config: CellConfig, arch: str, cell: RealCell, terms: PolicyTerms, make_policy: Callable, loop: Loop
) -> dict[int | None, tuple[DeployEnv, Callable]]:
    """The run's env and policy by final arm (architecture a: one per arm; b: one, under None), on one cell."""
    envs = {}
    for final in [0, 1] if arch == "a" else [None]:
        final_robot = None if final is None else ARMS[final]
        env = DeployEnv(config, arch, cell, final_robot=final_robot, **terms.env_options(), **loop.env_options())
        envs[final] = (env, make_policy(env))
    return envs


def _set_up(task: Tasks, index: int, ws: Workspace, log: DeployLog, rig: VirtualRig | None, goal_known: bool) -> None:
    """An episode's record, and on the virtual cell its block put at the task's start and the goal card at its
    goal by hand."""
    start, theta = ws.points[int(task.start[0])], float(task.theta[0])
    log.write(
        "episode",
        index=index,
        goal_mm=mm(ws.points[int(task.goal[0])]) if goal_known else None,
        goal_deg=round(math.degrees(float(task.goal_theta[0])), 2) if goal_known else None,
        start_mm=mm(start) if rig is not None else None,
        start_deg=round(math.degrees(theta), 2) if rig is not None else None,
    )
    if rig is not None:
        rig.place_block(start, theta)
        rig.place_goal(ws.points[int(task.goal[0])], float(task.goal_theta[0]))


def _final_arm_seen(cell: RealCell, ws: Workspace) -> int:
    """Architecture a's final arm for the goal card as it lies (read before the episode: it picks the env)."""
    seen = cell.senses.goal()
    if seen is None:
        raise DeployError(GOAL_NOT_SEEN)
    goal = ws.nearest(seen[0])
    try:
        final = final_arm_of(ws, "a", goal)
    except UnreachableError as exc:
        raise DeployError(f"the goal card lies at a goal architecture a cannot take: {exc}") from None
    assert final is not None  # architecture a has one
    return final


def _short(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "results"}


def _episode(
    env: DeployEnv,
    policy: Callable[[np.ndarray, dict], int],
    task: Tasks,
    log: DeployLog,
    rig: VirtualRig | None,
    predict: bool,
    seed: int,
    on_step: Callable | None = None,
) -> EpisodeReport:
    obs, info = env.reset(seed=seed, options={"task": task})
    if on_step is not None:
        on_step(env, None, 0.0, info)
    done = False
    while not done:
        action = int(policy(obs, info))
        log.write("decision", action=action)
        obs, reward, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step(env, action, reward, info)
        done = terminated or truncated
    final_made = info["outcome"] in ("cr", "crwa")
    state, ws = env.state, env.core.ws
    goal_xy, goal_theta = ws.points[state.goal], state.goal_theta  # the card's last place, the task's or read
    position = yaw = None
    if predict:
        judged = "kinematic prediction (dry run)"
        success = info["outcome"] == "cr"
    else:
        if rig is not None:
            xy, theta = rig.truth()
            judged = "simulation truth"
        else:
            seen = env.measured()
            assert seen is not None  # the last look, which raises if it finds nothing
            xy, theta = seen[0], seen[1]
            judged = "camera"
        position = float(np.linalg.norm(xy - goal_xy))
        yaw = float(angle_error(theta, goal_theta, env.core.rules.period))
        success = final_made and yaw <= env.core.rules.tolerance and position <= ws.spacing
    report = EpisodeReport(
        outcome=info["outcome"],
        success=bool(success),
        moves=int(info["moves"]),
        goal_mm=mm(goal_xy),
        goal_deg=round(math.degrees(goal_theta), 2),
        final_position_error_mm=None if position is None else round(1e3 * position, 2),
        final_yaw_error_deg=None if yaw is None else round(math.degrees(yaw), 3),
        judged_by=judged,
    )
    log.write("result", **report.__dict__)
    return report


def final_arm_of(ws: Workspace, arch: str, goal: int) -> int | None:
    """Architecture a's final arm for a goal: the one arm that reaches it (UnreachableError in M'_m)."""
    if arch != "a":
        return None
    if ws.reach[0, goal] == ws.reach[1, goal]:
        raise UnreachableError(
            "architecture a needs a goal that only one arm reaches (in M' - M'_m); "
            f"({1e3 * ws.points[goal][0]:.0f}, {1e3 * ws.points[goal][1]:.0f}) mm is in the "
            f"mutual space"
        )
    return 0 if ws.reach[0, goal] else 1
