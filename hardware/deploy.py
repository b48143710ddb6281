"""`dualarm deploy`: a policy drives the real cell (or a virtual one), one observed move at a time.

The env is the physics evaluation's (`DeployEnv` is a `CellEnv`) on the real backend of the cell
interface (`hardware.real_cell.RealCell`): every step the goal card is read (unless a goal was typed) and
the block seen (`perception.eye`, the simulator's own code); the policy's action becomes a
pick-and-place, open loop or guided by the camera (`--closed-loop`), through the hand-eye calibration
made at the start (`--self-calibrate N`): joint targets (`dualarm_sim.task.moves`) -> pulses (the servo
calibration, in `ServoArms`) -> one SSC-32 group move per segment, each waited for (Q) and given time to
settle. The task's rules (feasibility, outcomes) are the kinematic env's, fed with what the camera saw.

Safety (`RealCell`): the arms start from and end in the park pose; a move is checked whole against the
calibrated limits before its first segment is sent, and so is every correction. Ctrl-C, a serial fault
(the port lost, a garbled or missing reply, a move that does not end), a pulse outside the limits and a
vision failure stop the run: an arm caught in a move first rises above the point it was working at, then
both arms park, if the port still works. The `DeployError` raised says what happened and whether the
arms were parked.

`record`: a Rerun recording of the run beside the log, on its clock (`hardware.deploy_record`): every
look's frame with what perception found drawn on it, the belief beside the truth (virtual mode), the moves
and pulses commanded, the decisions and outcomes.

The log (JSON lines, flushed per record, `hardware.deploy_log`) holds the run's settings (the virtual
cell's drawn variation among them), every group move sent (its exact bytes), every look (block, gripper
sighting, goal card; with the simulation's truth in virtual mode), every decision, the hand-eye fit,
every episode's result, the error if any, the park's outcome, and a last `end` record that says why the
run stopped (`reason`) and how the park went (`park`).

`--dry-run`: the driver talks to no controller (`DryRunPort` prints each line it would send); the first
pose of each episode is observed, the rest are the kinematic model's prediction.

Virtual mode (`VirtualRig`): a `VirtualSSC32` on a pty and a `VirtualCamera` on one `PhysicsCell`, whose
true cell is the controller's own, a randomization variation (`--preset P --seed S`) or a cell file
(`--virtual-cell`); the controller believes cell.toml and its calibration files, and the rig calibrates
its camera first, lays the goal card at each task's goal and puts the block at its start, as a person
would. Tasks are `evaluation_tasks(seed)`, less those whose start or goal the camera does not see whole, or
whose goal card the block at the start would cover.

An episode succeeds when its final move leaves the block within the orientation tolerance of the goal yaw
and within one grid spacing of the goal point (by the simulation's truth in virtual mode, by the camera on
the cell).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.envs.cell_env import GOAL_NOT_SEEN, CellEnv
from dualarm_sim.envs.tasks import Tasks, evaluation_tasks
from dualarm_sim.errors import DualarmError, UnreachableError
from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.eye import Eye, Look
from dualarm_sim.task import dynamics
from dualarm_sim.task.kinematics import angle_error
from hardware.camera import Camera
from hardware.deploy_log import DeployLog, mm
from hardware.errors import HardwareError
from hardware.real_cell import SETTLE, CameraSenses, RealCell
from hardware.servo_arms import ServoArms
from hardware.ssc32 import SSC32

if TYPE_CHECKING:
    from dualarm_sim.physics.randomization import Variation
    from dualarm_sim.task.workspace import Workspace
    from hardware.calibration import Calibration
    from hardware.deploy_record import DeployRecording

VIEW_MARGIN_PX = 4.0  # a task's block must lie this far inside the image, whole
# s a reply from the virtual SSC-32 may take: the real one starts it within 5 ms (the driver waits 0.1 s), the
# virtual one's thread shares two loaded cores with the renderer and the physics (it once took over 0.3 s).
VIRTUAL_REPLY_TIMEOUT_S = 1.0


class DeployError(DualarmError):
    """The deploy run stopped: what went wrong, whether the arms were parked, and where the log is."""


class DeployInterrupted(DeployError):
    """Ctrl-C stopped the run (the arms parked if the port still worked)."""


# -- a dry run's serial port -----------------------------------------------------------------------


class DryRunPort:
    """A serial port with no controller behind it: prints every command line, answers queries as an idle SSC-32
    whose servos are off (VER, QP 0, Q '.'). A `serial_factory` for `SSC32`."""

    def __init__(self, echo: Callable[[str], None], **_: Any) -> None:
        self._echo = echo
        self._reply = b""

    def write(self, data: bytes) -> int:
        line = data.rstrip(b"\r")
        if line.startswith(b"#"):
            self._echo(line.decode("ascii"))
        elif line == b"VER":
            self._reply = b"SSC32-DRY-RUN\r"
        elif line == b"Q":
            self._reply = b"."
        elif line.startswith(b"QP"):
            self._reply = bytes(len(line.split()))
        return len(data)

    def read(self, n: int = 1) -> bytes:
        out, self._reply = self._reply[:n], self._reply[n:]
        return out

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        return self.read(len(self._reply))

    def flush(self) -> None:
        pass

    def reset_input_buffer(self) -> None:
        self._reply = b""

    def close(self) -> None:
        pass


def dry_run(hardware: ServoArms, echo: Callable[[str], None]) -> ServoArms:
    """The same cell with its driver on a `DryRunPort`: the exact bytes, printed instead of sent."""
    hardware.driver = SSC32(hardware.driver.config, serial_factory=lambda **kw: DryRunPort(echo, **kw))
    return hardware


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


# -- the virtual cell ------------------------------------------------------------------------------


class VirtualRig:
    """A VirtualSSC32 on a pty and a VirtualCamera on the same PhysicsCell; `port` is the driver's port.

    `truth`: the cell as it really is, a randomization `Variation` (its servo calibration, geometry,
    camera pose and lens, friction, light and colours, the camera's noise) or a `CellConfig`; None: the
    controller's own cell.toml. `true_base`: the cell file a variation is drawn around, or with no `truth`
    the truth itself (default `config`: then the true cell moves with the controller's file). The
    controller keeps believing `config` and its calibration files. The rig stands in for the person at the
    cell: it puts the block and the goal card down, and knows where everything truly is (for the log and
    the score, never for a decision)."""

    def __init__(
        self,
        config: CellConfig,
        calibration: Calibration | None = None,
        time_scale: float = 4.0,
        seed: int = 0,
        truth: Variation | CellConfig | None = None,
        baudrate: int | None = None,  # the virtual board's, the only rate it reads (None: any)
        true_base: CellConfig | None = None,
    ) -> None:
        from dualarm_sim.physics.randomization import Variation
        from dualarm_sim.physics.simulation import PhysicsCell, randomized_cell
        from hardware.virtual_cell import VirtualCamera, VirtualSSC32

        self.config = config
        self.variation = truth if isinstance(truth, Variation) else None
        if self.variation is not None:
            physics = randomized_cell(config, self.variation, base=true_base)
        else:
            physics = PhysicsCell(config, truth=truth if isinstance(truth, CellConfig) else true_base)
        self.ssc32 = VirtualSSC32(
            config, calibration, physics=physics, time_scale=time_scale, seed=seed, baudrate=baudrate
        )
        self.physics = self.ssc32.physics
        # The firmware thread steps the physics; the camera reads the scene under the same lock.
        self.camera = VirtualCamera(
            self.physics, config, lock=self.ssc32._lock, noise=self.variation, rng=np.random.default_rng([seed, 5])
        )
        self.port = self.ssc32.port

    def start(self) -> VirtualRig:
        self.ssc32.start()
        return self

    def close(self) -> None:
        self.camera.close()
        self.ssc32.stop()

    def __enter__(self) -> VirtualRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def differs(self) -> bool:
        """Whether the true cell differs from the controller's (then its camera wants calibrating first)."""
        return self.physics.truth is not self.config

    def pause(self, seconds: float) -> None:
        """Wait `seconds` of simulated time (returns at once if the virtual controller has stopped)."""
        until = self.physics.time + seconds
        while self.physics.time < until and self.ssc32.running:
            time.sleep(0.002)

    def truth(self) -> tuple[np.ndarray, float]:
        with self.ssc32._lock:
            pose = self.physics.block_pose()
        return pose.xy, pose.yaw

    def grasp_truth(self, arm: int) -> np.ndarray:
        with self.ssc32._lock:
            return self.physics.grasp_point(arm)

    def place_block(self, xy: np.ndarray, yaw: float) -> None:
        """Put the block down by hand, and let it settle."""
        with self.ssc32._lock:
            self.physics.place_block(xy, yaw)
        self.pause(self.config.physics.settle_time)

    def place_goal(self, xy: np.ndarray, yaw: float) -> None:
        """Lay the goal card on the table by hand."""
        with self.ssc32._lock:
            self.physics.place_goal(xy, yaw)

    def calibrate_camera(self, camera: Camera | None = None) -> CameraModel:
        """The camera (default: the rendered one) calibrated as a user calibrates it (`dualarm
        calibrate-camera`): the block put at marks in the camera's view by hand, its depth frames for the
        distance to the table."""
        from dualarm_sim.perception.camera_fit import calibrate, marks
        from dualarm_sim.physics.sensing import CALIBRATION_MARKS  # as the simulator calibrates its cells

        fitted, _ = calibrate(
            camera if camera is not None else self.camera,
            self.config,
            lambda k, xy: self.place_block(xy, 0.7 * k),
            marks(self.config, CALIBRATION_MARKS),
            depth=True,
        )
        return fitted

    def software_realsense(self, record_to: str | Path | None = None) -> Camera:
        """The RealSense driver on a software D435 streaming the rendered camera's frames, its lens the
        true cell's (as a real D435 reports its own); `record_to`: a .db3 recording of them too."""
        from hardware.software_d435 import software_realsense

        lens = CameraModel.from_config(self.physics.truth)
        return software_realsense(self.config, self.camera.read_with_depth, lens, record_to)

    def visible(self, xy: np.ndarray) -> bool:
        """Whether the camera sees a block at xy whole: inside the image and not under a parked arm."""
        # The simulation's ray test, imported here: the real cell's path never imports MuJoCo.
        from dualarm_sim.physics.rendering import sees_block

        return sees_block(self.physics, self.config, xy, self.ssc32._lock, VIEW_MARGIN_PX)

    def sees_card(self, xy: np.ndarray, yaw: float, block: tuple[np.ndarray, float]) -> bool:
        """Whether the camera sees the goal card laid at (xy, yaw) whole with the block put down at `block`
        (moved there): a person does not lay the card where the block covers it."""
        from dualarm_sim.perception.markers import card_side
        from dualarm_sim.physics.rendering import visible

        # A grid over the card's face, border to border, not its corners alone: the block is smaller than it.
        u = np.linspace(-0.5, 0.5, 7) * card_side(self.config.markers.goal_size)
        local = np.stack(np.meshgrid(u, u), axis=-1).reshape(-1, 2)
        c, s = math.cos(yaw), math.sin(yaw)
        face = np.asarray(xy, float) + local @ np.array([[c, s], [-s, c]])
        with self.ssc32._lock:
            self.physics.place_block(*block)
            points = np.column_stack([face, np.full(len(face), self.physics.goal_height())])
            return visible(self.physics, points, self.physics.scene.goal_body)


def visible_tasks(
    rig: VirtualRig, arch: str, seed: int, episodes: int, goal: tuple[int, float, int | None] | None
) -> tuple[Tasks, np.ndarray | None, int]:
    """The first `episodes` tasks of `evaluation_tasks(seed)` whose start and goal the camera sees whole, the
    goal card, where it is read, not covered by the block at the start.

    `goal`: (index into M', yaw, final arm or None) for every task instead of the drawn goals.
    Returns the tasks, their final arms (architecture a) and how many drawn tasks were passed over.
    """
    from dualarm_sim.task.workspace import workspace_for

    ws = workspace_for(rig.config)
    seen = {}

    def ok(i: int) -> bool:
        if i not in seen:
            seen[i] = rig.visible(ws.points[i])
        return seen[i]

    def card_seen(tasks: Tasks, i: int) -> bool:  # a typed goal reads no card
        start, theta = ws.points[int(tasks.start[i])], float(tasks.theta[i])
        return goal is not None or rig.sees_card(
            ws.points[int(tasks.goal[i])], float(tasks.goal_theta[i]), (start, theta)
        )

    n = max(4, 2 * episodes)
    while True:
        tasks, final_arms = evaluation_tasks(ws, arch, seed, n)
        if goal is not None:
            index, yaw, final = goal
            tasks = Tasks(tasks.start, tasks.theta, np.full(n, index), np.full(n, yaw))
            final_arms = None if final is None else np.full(n, final)
        keep = [i for i in range(n) if ok(int(tasks.start[i])) and ok(int(tasks.goal[i])) and card_seen(tasks, i)]
        if len(keep) >= episodes or n > 64 * episodes:
            break
        n *= 2
    if len(keep) < episodes:
        raise DeployError(
            f"the camera sees the block whole at too few task points of seed {seed}: "
            f"{len(keep)} of {n} tasks (is the goal in view?)"
        )
    kept = np.array(keep[:episodes])
    skipped = int(kept[-1]) + 1 - episodes
    return tasks[kept], (None if final_arms is None else final_arms[kept]), skipped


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
            "results": [e.__dict__ for e in self.episodes],
            "skipped_tasks": self.skipped_tasks,
            "wall_time_s": round(self.wall_time_s, 2),
            "log": self.log,
        }


@dataclass(frozen=True)
class DeploySettings:
    """What a deploy run is, checked once, here: where it runs (a serial `port`, or the `virtual` cell; `dry`:
    nothing sent), which tasks (`episodes` of `evaluation_tasks(seed)`; `goal`, an (index into M', yaw) for
    every episode, or None: the goal card's), how the loop moves and reads (`closed_loop` camera-guided moves,
    `self_calibrate` hand-eye points per arm at the start, `perturb` the chance per step of a hand moving the
    block or the card), and the virtual cell's truth (`preset`, drawn with `seed` around `true_cell` or the
    controller's file, or `virtual_cell`, or `true_cell` alone)."""

    port: str | None = None
    virtual: bool = False
    goal: tuple[int, float] | None = None
    episodes: int = 1
    seed: int = 0
    dry: bool = False
    log_path: str | Path | None = None  # None: deploy_logs/deploy-<time>.jsonl
    # The camera: on the real cell realsense[:SERIAL] (None: the first RealSense) or opencv:N|PATH; on
    # the virtual cell None (the rendered camera) or realsense (its frames through a software D435).
    camera_spec: str | None = None
    camera_record: str | Path | None = None  # a RealSense camera's frames also written to this .db3
    time_scale: float = 4.0  # the virtual cell's simulated seconds per wall-clock second
    closed_loop: bool = False
    self_calibrate: int = 0
    perturb: float = 0.0
    preset: str | None = None
    virtual_cell: CellConfig | None = None
    record: str | Path | None = None  # a Rerun recording (.rrd) of the run; None: none
    true_cell: CellConfig | None = None  # what the preset draws around (None: the controller's file)

    def __post_init__(self) -> None:
        if (self.port is None) == (not self.virtual):
            raise DeployError("deploy needs exactly one of a serial port and the virtual cell")
        if (self.preset is not None or self.virtual_cell is not None) and not self.virtual:
            raise DeployError("--preset and --virtual-cell draw the virtual cell: they need --virtual")
        if self.preset is not None and self.virtual_cell is not None:
            raise DeployError("give the virtual cell either as a preset (--preset) or as a file (--virtual-cell)")
        if self.true_cell is not None and not self.virtual:
            raise DeployError("--true-cell is the virtual cell's truth: it needs --virtual")
        if self.true_cell is not None and self.virtual_cell is not None:
            raise DeployError(
                "--virtual-cell is the whole true cell: --true-cell (what a --preset is drawn around) goes with "
                "--preset, or alone"
            )
        if self.self_calibrate < 0:
            raise DeployError(f"--self-calibrate is a number of points per arm, got {self.self_calibrate}")
        if not 0.0 <= self.perturb <= 1.0:
            raise DeployError(f"--perturb is a probability per step, got {self.perturb}")
        if self.perturb and not self.virtual:
            raise DeployError("--perturb needs the virtual cell: on the real cell a person moves the block themselves")
        if self.perturb and self.dry:
            raise DeployError("--perturb moves the block by hand; a dry run looks at it at each episode's start only")
        if self.virtual and self.camera_spec not in (None, "realsense"):
            raise DeployError(
                f"--camera {self.camera_spec} with --virtual: the virtual cell renders its own frames; "
                "--camera realsense streams them through librealsense's software D435, nothing else is used"
            )
        if self.camera_spec is not None and self.camera_spec.startswith("bag:"):
            raise DeployError(
                f"--camera {self.camera_spec} replays a recording, which cannot follow the arms: deploy needs a "
                "live camera (`dualarm look --camera bag:FILE` measures a recording)"
            )
        if self.virtual and self.camera_record is not None and self.camera_spec is None:
            raise DeployError("--camera-record with --virtual records the software D435: add --camera realsense")

    @property
    def loop(self) -> Loop:
        return Loop(self.closed_loop, self.self_calibrate, read_goal=self.goal is None, perturb=self.perturb)

    @property
    def mode(self) -> str:
        return ("virtual" if self.virtual else "port") + (" dry-run" if self.dry else "")

    def truth(self) -> Variation | CellConfig | None:
        """The virtual cell as it really is (None: the controller's own cell.toml)."""
        return _true_cell(self.preset, self.seed) if self.preset is not None else self.virtual_cell


@dataclass(frozen=True)
class Loop:
    """How the deploy loop moves and what it reads (a part of `DeploySettings`, which checks it): camera-guided
    moves, hand-eye calibration (points per arm, once at the start), the goal from the goal card (followed when
    it is moved between steps), and a person's perturbations (the virtual cell's rig makes them)."""

    closed_loop: bool = False
    self_calibrate: int = 0
    read_goal: bool = False
    perturb: float = 0.0

    @property
    def sights_grippers(self) -> bool:
        """Whether the loop measures a gripper through its card (which needs the camera's depth)."""
        return self.closed_loop or self.self_calibrate > 0

    def env_options(self) -> dict:
        return {
            "closed_loop": self.closed_loop,
            "self_calibrate": self.self_calibrate,
            "read_goal": self.read_goal,
            "follow_goal": self.read_goal,
            "perturb": self.perturb,
        }


def run_deploy(
    config: CellConfig,
    make_policy: Callable,
    arch: str,
    encoding: str,
    tasks: Tasks,
    final_arms: np.ndarray | None,
    *,
    hardware: ServoArms,
    camera: Camera,
    log: DeployLog,
    rig: VirtualRig | None = None,
    predict: bool = False,
    settle: float = SETTLE,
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
    envs = _envs(config, arch, cell, encoding, make_policy, loop)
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
        yield _episode(env, policy, tasks[i], cell.log, rig, predict, seed + i, on_step)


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
    config: CellConfig, arch: str, cell: RealCell, encoding: str, make_policy: Callable, loop: Loop
) -> dict[int | None, tuple[DeployEnv, Callable]]:
    """The run's env and policy by final arm (architecture a: one per arm; b: one, under None), on one cell."""
    envs = {}
    for final in [0, 1] if arch == "a" else [None]:
        env = DeployEnv(config, arch, cell, encoding, None if final is None else ARMS[final], **loop.env_options())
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


@contextmanager
def session(
    config: CellConfig,
    settings: DeploySettings,
    *,
    calibration: Calibration | None = None,
    camera_model: CameraModel | None = None,
    echo: Callable[[str], None] = print,
    sighter: str | None = None,
    **driver_options: Any,
) -> Iterator[tuple[ServoArms, Camera, VirtualRig | None]]:
    """(hardware, camera, rig) for a run: the real port and camera, or the virtual rig; dry: nothing sent.

    `camera_model`: the camera vision measures through (`dualarm calibrate-camera`); default cell.toml's,
    except on a virtual cell that is not the controller's own (`settings.truth()`), whose camera is
    calibrated first as a user calibrates a real one. `sighter`: what sights the grippers' cards, which needs
    the camera's depth (default: the loop's --closed-loop or --self-calibrate, when given); a camera without
    depth is refused before the port is opened."""
    from hardware.calibration import load_calibration
    from hardware.camera import CameraError, open_camera

    calibration = calibration if calibration is not None else load_calibration(config)
    if settings.virtual:
        with (
            VirtualRig(
                config,
                calibration,
                time_scale=settings.time_scale,
                seed=settings.seed,
                truth=settings.truth(),
                true_base=settings.true_cell,
            ) as rig,
            rig.camera if settings.camera_spec is None else rig.software_realsense(settings.camera_record) as camera,
        ):
            if camera_model is not None:
                camera.model = camera.model.mounted_as(camera_model)
            elif rig.differs:
                camera.model = rig.calibrate_camera(camera)
            # The virtual controller is a thread of this process: on a loaded host it answers late, not never.
            options = {"reply_timeout": VIRTUAL_REPLY_TIMEOUT_S, **driver_options}
            yield _cell(config, rig.port, calibration, settings.dry, echo, options), camera, rig
        return
    with open_camera(settings.camera_spec or "realsense", config, settings.camera_record) as camera:
        sighter = sighter or ("--closed-loop and --self-calibrate" if settings.loop.sights_grippers else None)
        if sighter is not None and not camera.has_depth:
            raise CameraError(
                f"{sighter} sight each gripper's card in depth, and --camera "
                f"{settings.camera_spec} gives no depth: use a RealSense (--camera realsense)"
            )
        if camera_model is not None:
            camera.model = camera.model.mounted_as(camera_model)
        assert settings.port is not None  # DeploySettings: a real run names its port
        yield _cell(config, settings.port, calibration, settings.dry, echo, driver_options), camera, None


def _cell(
    config: CellConfig,
    port: str,
    calibration: Calibration | None,
    dry: bool,
    echo: Callable[[str], None],
    driver_options: dict,
) -> ServoArms:
    hardware = ServoArms(config, port, calibration, **driver_options)
    return dry_run(hardware, echo) if dry else hardware


def deploy(
    config: CellConfig,
    make_policy: Callable,
    arch: str,
    encoding: str,
    settings: DeploySettings,
    *,
    calibration: Calibration | None = None,
    camera_model: CameraModel | None = None,
    echo: Callable[[str], None] = print,
    on_episode: Callable[[], None] | None = None,
    on_record: Callable[[dict], None] | None = None,
    on_step: Callable | None = None,
    notes: dict | None = None,
    **driver_options: Any,
) -> dict:
    """`dualarm deploy`: the whole run; its summary (the JSON keys), or DeployError after a fault.

    With no `settings.goal`, the goal card's (on the virtual cell laid at the goals of `evaluation_tasks(seed)`,
    on the real cell where a person lays it), followed when it moves. In virtual mode each episode starts at
    its task's start (the block put there by hand), on the real cell where the block lies. `notes`: more
    for the log's start record (the CLI's policy). `on_record(record)` for every log record;
    `on_step(env, action, reward, info)` after every reset (action None) and step, as `evaluate` calls it
    (a recording's hook); `driver_options` for `SSC32` (`baudrate`, `reply_timeout`).
    """
    from dualarm_sim.task.workspace import workspace_for

    ws = workspace_for(config)
    goal = None if settings.goal is None else _goal_spec(ws, arch, settings.goal)
    path = _log_path(settings.log_path)
    log = DeployLog(path, on_record)
    recording = _recording(settings, config, log, notes)
    if recording is not None:
        log.on_record, on_step = _both(recording.on_record, on_record), _both(recording.on_step, on_step)
    opened = session(config, settings, calibration=calibration, camera_model=camera_model, echo=echo, **driver_options)
    try:
        with opened as (hardware, camera, rig):
            tasks, final_arms, skipped = _tasks(ws, arch, settings, goal, rig)
            result = run_deploy(
                config,
                make_policy,
                arch,
                encoding,
                tasks,
                final_arms,
                hardware=hardware,
                camera=camera,
                log=log,
                rig=rig,
                predict=settings.dry,
                on_episode=on_episode,
                on_step=on_step,
                on_look=None if recording is None else recording.on_look,
                echo=echo,
                loop=settings.loop,
                seed=settings.seed,
                notes=_start_notes(notes, settings, skipped, rig, camera_model),
            )
    except (HardwareError, VisionError) as exc:  # before the loop began: opening the camera or the rig
        if not log.closed:
            log.write("end", status="error", reason=str(exc), park="no move was sent", message=str(exc))
            log.close()
        raise DeployError(f"deploy could not start: {exc}; nothing was sent; log: {path}") from None
    finally:
        recorded = None if recording is None else recording.close()  # a failed run's record is wanted most
    summary = {**result.summary(), **_run_summary(settings, arch, rig)}
    return summary if recorded is None else {**summary, "recording": recorded.as_dict()}


def _recording(
    settings: DeploySettings, config: CellConfig, log: DeployLog, notes: dict | None
) -> DeployRecording | None:
    """The run's Rerun recording (`settings.record`), on the log's clock; None when none was asked for."""
    if settings.record is None:
        return None
    from hardware.deploy_record import DeployRecording

    policy = (notes or {}).get("policy", "policy")
    return DeployRecording(settings.record, config, log, f"deploy {policy} ({settings.mode}), seed {settings.seed}")


def _both(first: Callable, then: Callable | None) -> Callable:
    """One hook that calls `first`, then `then` (if any), with the same arguments."""

    def hook(*args: Any) -> None:
        first(*args)
        if then is not None:
            then(*args)

    return hook


def _goal_spec(ws: Workspace, arch: str, goal: tuple[int, float]) -> tuple[int, float, int | None]:
    """A typed goal as every task's: (index into M', yaw, the final arm architecture a needs for it)."""
    return int(goal[0]), float(goal[1]), final_arm_of(ws, arch, int(goal[0]))


def _log_path(path: str | Path | None) -> Path:
    """The log's file: the one asked for, or a new one in deploy_logs/ named for the time (UTC)."""
    if path is not None:
        return Path(path)
    return Path("deploy_logs") / time.strftime("deploy-%Y%m%d-%H%M%S.jsonl", time.gmtime())


def _tasks(
    ws: Workspace,
    arch: str,
    settings: DeploySettings,
    goal: tuple[int, float, int | None] | None,
    rig: VirtualRig | None,
) -> tuple[Tasks, np.ndarray | None, int]:
    """The run's tasks, their final arms (architecture a) and how many drawn tasks were passed over: on the
    virtual cell those the camera sees whole, on the real one the first drawn; `goal` for every task if given."""
    if rig is not None:
        return visible_tasks(rig, arch, settings.seed, settings.episodes, goal)
    n = settings.episodes
    tasks, final_arms = evaluation_tasks(ws, arch, settings.seed, n)
    if goal is not None:
        tasks = Tasks(tasks.start, tasks.theta, np.full(n, goal[0]), np.full(n, goal[1]))
        final_arms = None if goal[2] is None else np.full(n, goal[2])
    return tasks, final_arms, 0


def _start_notes(
    notes: dict | None, settings: DeploySettings, skipped: int, rig: VirtualRig | None, camera_model: CameraModel | None
) -> dict:
    """The caller's notes for the log's start record, with what `deploy` chose: mode, tasks, truth, camera."""
    return {
        **(notes or {}),
        "mode": settings.mode,
        "seed": settings.seed,
        "skipped_tasks": skipped,
        "preset": settings.preset,
        "true_cell": None if settings.true_cell is None else settings.true_cell.source,
        "camera_calibrated": rig is not None and rig.differs and camera_model is None,
    }


def _run_summary(settings: DeploySettings, arch: str, rig: VirtualRig | None) -> dict:
    """The summary's fields that say how the run was set up (after the result's own figures)."""
    return {
        "mode": settings.mode,
        "arch": arch,
        "seed": settings.seed,
        "preset": settings.preset,
        "closed_loop": settings.closed_loop,
        "self_calibrate": settings.self_calibrate,
        "goal_from_camera": settings.goal is None,
        "variation": None if rig is None or rig.variation is None else rig.variation.changed(),
    }


def _true_cell(preset: str, seed: int) -> Variation:
    """The virtual cell's truth: one variation of the preset, drawn from the seed (the same seed, the same cell)."""
    from dualarm_sim.physics.randomization import load_preset

    return load_preset(preset).draw(np.random.default_rng(seed))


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
