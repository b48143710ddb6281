"""The deploy loop: a policy drives the cell closed loop, one observed move at a time.

Every step: the camera's frame -> the block's pose (`dualarm_sim.perception`) -> the
observation, built from that measured pose exactly as the kinematic env builds
it (`DeployEnv` is a `HandoverEnv`: the core's `site` and `encode`, the block
off its grid point by the measured offset) -> the policy's action -> the
move's joint targets (`dualarm_sim.moves.pick_and_place`) -> pulses
(the calibration, in `HardwareCell`) -> one SSC-32 group move per segment,
each waited for (Q) and given time to settle -> the next frame. The task's
rules (feasibility, outcomes) are the kinematic env's, fed with the measured
pose, as in the physics env.

Safety: the arms start from and end in the park pose. A move is planned
whole, every pulse checked against the calibrated limits, before its first
segment is sent. Ctrl-C, a serial fault (the port lost, a garbled or missing
reply, a move that does not end), a pulse outside the limits and a vision
failure stop the run: an arm caught in a move first goes up to the
clearance height above the pick or place point it was working at (keeping
its grip), then both arms park, if the port still works; a park the controller cannot confirm
(no reply to Q) is waited out for its move time. While the arms park (after
a fault, or at the end of the run) a further Ctrl-C is deferred until they
are parked, for up to PARK_TIMEOUT_S; past it one stops the park, and the
error says so. The `DeployError` raised says what happened and whether the
arms were parked.

The log (JSON lines, flushed per record, written as things happen) holds the
run's settings, every group move sent (its exact bytes), every pose observed
(with the simulation's truth in virtual mode), every decision, every episode's
result, the error if any, the park's outcome, and a last `end` record that
says why the run stopped (`reason`) and how the park went (`park`). Queries
(Q, QP, VER) are not logged one by one; a failed one is the error.

`--dry-run`: the driver talks to no controller (`DryRunPort` prints each line
it would send); the first pose of each episode is observed, the rest are the
kinematic model's prediction of where each move leaves the block.

Virtual mode (`VirtualRig`): a `VirtualSSC32` on a pty and a `VirtualCamera`
on the same `PhysicsCell`; the real driver, vision and loop run against them,
and the simulation's truth measures vision and success. Tasks are
`evaluation_tasks(seed)`, less those whose start or goal the camera does not
see whole (out of its view, or under a parked arm).

An episode succeeds when its final move leaves the block within the
orientation tolerance of the goal yaw and within one grid spacing of the goal
point (by the simulation's truth in virtual mode, by the camera on the cell).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_sim import dynamics, moves
from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.envs.handover import HandoverEnv
from dualarm_sim.envs.tasks import Tasks, evaluation_tasks
from dualarm_sim.errors import DualarmError, UnreachableError
from dualarm_sim.kinematics import angle_error, wrap
from dualarm_sim.perception.block import Detection, VisionError
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.eye import OBSERVATION_FRAMES, Eye
from hardware.camera import Camera
from hardware.cell import HardwareCell
from hardware.errors import HardwareError, MoveTimeoutError, ReplyError
from hardware.interrupts import deferred_interrupts
from hardware.ssc32 import SSC32, GroupMove

if TYPE_CHECKING:
    from dualarm_sim.workspace import Workspace
    from hardware.calibration import Calibration

SETTLE = 0.2  # s after each segment's move for the servos to catch up with their pulses
VIEW_MARGIN_PX = 4.0  # a task's block must lie this far inside the image, whole
# s: a park (a rise, both arms home, each unconfirmed move waited out) takes seconds; one still going after a
# minute is stuck, and then a Ctrl-C must stop it again.
PARK_TIMEOUT_S = 60.0
PARK_DEFERRED = f"parking the arms: Ctrl-C deferred until they are parked (or {PARK_TIMEOUT_S:g} s have passed)"


class DeployError(DualarmError):
    """The deploy run stopped: what went wrong, whether the arms were parked, and where the log is."""


class DeployInterrupted(DeployError):
    """Ctrl-C stopped the run (the arms parked if the port still worked)."""


# -- the log ---------------------------------------------------------------------------------------


class DeployLog:
    """JSON lines, one record per event, flushed as written; `on_record` sees each record too."""

    def __init__(self, path: str | Path, on_record: Callable[[dict], None] | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", encoding="utf-8")
        self._t0 = time.monotonic()
        self.on_record = on_record
        self.records = 0

    def write(self, event: str, **fields: Any) -> dict:
        record = {"t": round(time.monotonic() - self._t0, 4), "event": event, **fields}
        self._file.write(json.dumps(record, default=_jsonable) + "\n")
        self._file.flush()
        self.records += 1
        if self.on_record is not None:
            self.on_record(record)
        return record

    @property
    def closed(self) -> bool:
        return self._file.closed

    def close(self) -> None:
        self._file.close()


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, bytes):
        return value.decode("ascii", "replace")
    raise TypeError(f"{type(value).__name__} is not JSON")


def _mm(xy: np.ndarray | Sequence[float]) -> list[float]:
    return [round(1e3 * float(v), 2) for v in xy]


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


def dry_run(hardware: HardwareCell, echo: Callable[[str], None]) -> HardwareCell:
    """The same cell with its driver on a `DryRunPort`: the exact bytes, printed instead of sent."""
    hardware.driver = SSC32(hardware.driver.config, serial_factory=lambda **kw: DryRunPort(echo, **kw))
    return hardware


# -- moving the arms -------------------------------------------------------------------------------


class Mover:
    """The arms' side of the loop on a `HardwareCell`: park, one pick-and-place segment by segment, and the
    park after a fault. `pause(seconds)` waits (the wall clock; the simulated one in virtual mode); `echo`
    tells the person a line."""

    def __init__(self, hardware: HardwareCell, log: DeployLog, pause: Callable[[float], None] = time.sleep,
                 settle: float = SETTLE, echo: Callable[[str], None] = print):
        self.hardware, self.config, self.log = hardware, hardware.config, log
        self.pause, self.settle, self.echo = pause, settle, echo
        self._gap: list[float | None] = [None, None]  # the finger gap each arm was last sent
        self._in_move: tuple[int, list[moves.Segment], int] | None = None  # arm, segments, segment reached
        self._sent = False  # whether any move reached the controller
        self._stopped: str | None = None  # how a park that a Ctrl-C past PARK_TIMEOUT_S stopped was told

    @property
    def connected(self) -> bool:
        return self.hardware.driver.is_connected

    def park_pose(self, arm: int) -> np.ndarray:
        return moves.park_pose(self.config, arm)

    def start(self) -> None:
        """Connect and bring both arms to the park pose, gripper open."""
        self.hardware.connect()
        driver = self.hardware.driver
        self.log.write("connected", port=driver.config.port, firmware=driver.firmware)
        opened = self.config.arm.gripper_opening
        for arm in range(len(ARMS)):
            channels = self.hardware.calibration.channels[arm]
            if all(driver.position(ch) is not None for ch in channels):
                self._send(arm, self.park_pose(arm), opened, "park")
            else:  # a servo without pulses: its first one moves it at its own speed (SSC32.home)
                move = self.hardware.home(arm, self.park_pose(arm), opened)
                self._gap[arm], self._sent = opened, True
                self.log.write("command", kind="home", arm=ARMS[arm], segment="park", command=move.command.strip(),
                               time_ms=None)
        self.hardware.wait()
        self.pause(self.settle)

    def plan(self, arm: int, pick_xy: np.ndarray, place_xy: np.ndarray) -> list[moves.Segment]:
        """The move's segments, every pulse checked against the calibrated limits before anything is sent.

        UnreachableError: the exact IK has no pose for a point; LimitError: a pulse outside a servo's limits.
        """
        segments = moves.pick_and_place(self.config, arm, pick_xy, place_xy)
        for s in segments:
            self.hardware.calibration.pulses(arm, s.q, s.gap)
        return segments

    def run(self, arm: int, segments: list[moves.Segment]) -> None:
        """Send a planned move's segments one group move each, waiting for each to end and settle."""
        for i, segment in enumerate(segments):
            self._in_move = (arm, segments, i)
            self._send(arm, segment.q, segment.gap, segment.name)
            self.hardware.wait()
            self.pause(segment.hold + self.settle)
        self._in_move = None

    def _send(self, arm: int, q: np.ndarray, gap: float, what: str) -> GroupMove:
        move = self.hardware.write(arm, q, gap)
        self._gap[arm] = gap
        self._sent = True
        self.log.write("command", kind="move", arm=ARMS[arm], segment=what, command=move.command.strip(),
                       time_ms=move.time_ms)
        return move

    def park_after_fault(self) -> str:
        """Bring the arms to the park pose after a fault, if the port still works; a sentence on how it went.

        A park a Ctrl-C stopped is not started again: the person wants the arms left where they are."""
        if self._stopped is not None:
            return self._stopped
        if not self._sent:
            self.log.write("park", parked=False, reason="no move was sent")
            return "no move was sent"
        if not self.connected:
            self.log.write("park", parked=False, reason="the serial port is gone")
            return "the arms were NOT parked: the serial port is gone (check them before powering the servos again)"
        confirmed = True
        with deferred_interrupts(PARK_TIMEOUT_S, self._defer):
            try:
                steps = []
                if self._in_move is not None:
                    arm, segments, reached = self._in_move
                    names = [s.name for s in segments]
                    if reached < len(segments) - 1:  # not already on its way back to the park pose
                        # The segments that end at the clearance height above the pick and the place point.
                        side = "pick" if reached < names.index("transfer") else "place"
                        clear = segments[names.index("approach" if side == "pick" else "transfer")]
                        steps.append((arm, clear.q, f"rise above the {side} point"))
                moving = [self._in_move[0]] if self._in_move is not None else []
                for arm in moving + [a for a in range(len(ARMS)) if a not in moving]:
                    steps.append((arm, self.park_pose(arm), "park"))
                for arm, q, what in steps:
                    last_gap = self._gap[arm]
                    gap = last_gap if last_gap is not None else self.config.arm.gripper_opening
                    move = self._send(arm, q, gap, what)
                    try:
                        self.hardware.wait()
                    except (ReplyError, MoveTimeoutError) as exc:  # the move was sent: give it its time
                        confirmed = False
                        self.log.write("park", confirmed=False, reason=str(exc))
                        self.pause((move.time_ms or 0) / 1000.0 + 1.0)
                    self.pause(self.settle)
            except HardwareError as exc:
                self.log.write("park", parked=False, reason=str(exc))
                return f"parking the arms failed too ({exc})"
            except KeyboardInterrupt:  # past PARK_TIMEOUT_S: deferred_interrupts lets a Ctrl-C through
                return self._stop()
            self._in_move = None
            holding = [ARMS[a] for a, g in enumerate(self._gap) if g is not None and g < 0.5 *
                       self.config.arm.gripper_opening]
            self.log.write("park", parked=True, confirmed=confirmed, holding=holding)
        return ("the arms were parked" + ("" if confirmed else " (the controller did not confirm the end of the moves)")
                + "".join(f"; the {arm} arm still holds the block, its gripper closed" for arm in holding))

    def finish(self) -> str:
        """Park both arms (they normally are already), grippers open, and close the port; the park's sentence.

        A Ctrl-C past PARK_TIMEOUT_S stops the park: it is logged and the KeyboardInterrupt goes on."""
        with deferred_interrupts(PARK_TIMEOUT_S, self._defer):
            try:
                for arm in range(len(ARMS)):
                    self._send(arm, self.park_pose(arm), self.config.arm.gripper_opening, "park")
                self.hardware.wait()
                self.pause(self.settle)
            except KeyboardInterrupt:
                self._stop()
                raise
            self.log.write("park", parked=True, confirmed=True, holding=[])
        self.hardware.disconnect()
        return "the arms were parked"

    def _defer(self) -> None:
        self.log.write("interrupt", deferred=True, message=PARK_DEFERRED)
        self.echo(PARK_DEFERRED)

    def _stop(self) -> str:
        """A Ctrl-C past PARK_TIMEOUT_S stopped the park: logged; the sentence that tells it."""
        reason = f"a Ctrl-C after {PARK_TIMEOUT_S:g} s of parking stopped the park"
        self.log.write("park", parked=False, reason=reason)
        self._stopped = f"the arms were NOT parked: {reason} (check them before powering the servos again)"
        return self._stopped


# -- seeing the block ------------------------------------------------------------------------------


class Observer:
    """`average` frames of the block at rest -> its pose, through the perception the simulator senses with
    (`perception.eye.Eye.block`: the mean of the frames it is found in); each pose (or failure) logged, with
    the simulation's truth when known."""

    def __init__(self, eye: Eye, log: DeployLog, truth: Callable[[], tuple[np.ndarray, float]] | None = None,
                 average: int = OBSERVATION_FRAMES):
        if average < 1:
            raise ValueError(f"an observation averages at least one frame, got {average}")
        self.eye, self.log, self.truth, self.average = eye, log, truth, average
        self.errors: list[tuple[float, float]] = []  # (position m, yaw rad) against the truth
        self.frames = self.observations = 0

    def __call__(self, what: str) -> Detection:
        self.observations += 1
        self.frames += self.average
        try:
            pose, refused = self.eye.block(self.average)
        except VisionError as exc:
            pose, failure = None, exc
        truth = self.truth() if self.truth is not None else None
        extra = {} if truth is None else {"truth": {"x_mm": round(1e3 * float(truth[0][0]), 3),
                                                    "y_mm": round(1e3 * float(truth[0][1]), 3),
                                                    "yaw_deg": round(math.degrees(truth[1]), 3)}}
        if pose is None:
            self.log.write("observe", what=what, ok=False, error=str(failure),
                           frame=self._save(getattr(failure, "frame", None)), **extra)
            raise failure
        if truth is not None:
            position = float(np.linalg.norm(pose.xy - truth[0]))
            yaw = float(angle_error(pose.yaw, truth[1], 2 * math.pi))
            self.errors.append((position, yaw))
            extra["error"] = {"position_mm": round(1e3 * position, 3), "yaw_deg": round(math.degrees(yaw), 3)}
        self.log.write("observe", what=what, ok=True, frames=self.average - refused, failed_frames=refused,
                       **pose.as_dict(), **extra)
        return pose

    def _save(self, frame: np.ndarray | None) -> str | None:
        """The frame vision failed on, beside the log, for a person to look at."""
        if frame is None:
            return None
        try:
            from PIL import Image

            path = self.log.path.with_name(f"{self.log.path.stem}.frame{self.frames}.png")
            Image.fromarray(frame).save(path)
            return str(path)
        except (ImportError, OSError, ValueError):
            return None


# -- the env -------------------------------------------------------------------------------------


class DeployEnv(HandoverEnv):
    """The hand-over task on the cell: the kinematic env's spaces and rules, fed with measured poses.

    `reset(options={"task": ...})` takes the task's goal; the start is where the camera sees the block
    (its nearest point of M', off it by the measured offset). `predict=True` (a dry run): after each
    move the block is where the kinematic model puts it, not observed.
    """

    metadata = {"render_modes": []}

    def __init__(self, config: CellConfig, arch: str, mover: Mover, observe: Callable[[str], Detection],
                 encoding: str = "raw", final_robot: str | None = None, max_steps: int | None = None,
                 predict: bool = False):
        self.arch = arch
        options = {"final_robot": final_robot} if arch == "a" else {}
        super().__init__(config, encoding, max_steps, **options)
        self.mover, self.observe, self.predict = mover, observe, predict
        self.last_pose: Detection | None = None

    def _begin(self) -> None:
        seen = self.observe("start")
        ws = self.core.ws
        pos = int(np.argmin(np.linalg.norm(ws.points - seen.xy, axis=1)))
        self._pos, self._theta, self._offset = pos, float(seen.yaw), seen.xy - ws.points[pos]
        self.last_pose = seen
        if not self.core.action_mask(pos, self._goal, self._offset).any():
            raise DeployError(f"the block at ({1e3 * seen.xy[0]:.0f}, {1e3 * seen.xy[1]:.0f}) mm is where no arm "
                              f"can pick it (outside M'); put it back in the arms' reach")

    def measured(self) -> tuple[np.ndarray, float, dynamics.Site | None]:
        """(xy, yaw, site) the last observation was made of."""
        return self.core.measure(self._pos, self._theta, self._offset)

    def _observe(self) -> np.ndarray:
        return self.core.encode(self._pos, self.measured(), self._arm, self._goal, self._goal_theta, self._goal_rel)

    def _transition(self, action: int) -> tuple[dynamics.Transition, int, np.ndarray | None]:
        c, ws = self.core, self.core.ws
        site = c.site(self._pos, self._offset)
        move = c.move(self._pos, self._theta, self._goal, self._goal_rel, action, site)
        here, there = ws.points[self._pos] + self._offset, ws.points[int(move.dst)]
        segments = None
        if move.feasible:
            try:
                segments = self.mover.plan(int(move.arm), here, there)
            except UnreachableError:
                # The reach map (1 mm cells) said yes at M''s very edge; the exact IK says no.
                site = site._replace(reach=site.reach.copy())
                site.reach[int(move.arm)] = False
        if segments is None:  # refused, as in the kinematic env: nothing moves
            tr = c.apply(self._pos, self._theta, self._arm, self._goal, self._goal_theta, self._goal_rel, action, site)
            return tr, int(tr.outcome), self._offset
        self.mover.log.write("move", arm=ARMS[int(move.arm)], pick_mm=_mm(here), place_mm=_mm(there),
                             final=bool(move.final))
        self.mover.run(int(move.arm), segments)
        if self.predict:
            tr = c.apply(self._pos, self._theta, self._arm, self._goal, self._goal_theta, self._goal_rel, action, site)
            self.mover.log.write("observe", what="predicted (dry run)", ok=True, x_mm=_mm(there)[0],
                                 y_mm=_mm(there)[1], yaw_deg=round(math.degrees(float(tr.theta)), 3))
            self.last_pose = None
            return tr, int(tr.outcome), np.zeros(2)
        seen = self.observe("after move")
        self.last_pose = seen
        theta = self._theta
        tr = c.apply(self._pos, theta, self._arm, self._goal, self._goal_theta, self._goal_rel, action, site,
                     lambda mover, turn: wrap(seen.yaw - theta - turn))
        offset = seen.xy - ws.points[int(tr.pos)]
        return tr, c.settled_outcome(tr, self._goal, offset, float(np.linalg.norm(seen.xy - there))), offset


# -- the virtual cell ------------------------------------------------------------------------------


class VirtualRig:
    """A VirtualSSC32 on a pty and a VirtualCamera on the same PhysicsCell; `port` is the driver's port."""

    def __init__(self, config: CellConfig, calibration: Calibration | None = None, time_scale: float = 4.0,
                 seed: int = 0) -> None:
        from hardware.virtual_cell import VirtualCamera, VirtualSSC32

        self.config = config
        self.ssc32 = VirtualSSC32(config, calibration, time_scale=time_scale, seed=seed)
        self.physics = self.ssc32.physics
        # The firmware thread steps the physics; the camera reads the scene under the same lock.
        self.camera = VirtualCamera(self.physics, config, lock=self.ssc32._lock)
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

    def pause(self, seconds: float) -> None:
        """Wait `seconds` of simulated time (returns at once if the virtual controller has stopped)."""
        until = self.physics.time + seconds
        while self.physics.time < until and self.ssc32.running:
            time.sleep(0.002)

    def truth(self) -> tuple[np.ndarray, float]:
        with self.ssc32._lock:
            pose = self.physics.block_pose()
        return pose.xy, pose.yaw

    def place_block(self, xy: np.ndarray, yaw: float) -> None:
        """Put the block down by hand, and let it settle."""
        with self.ssc32._lock:
            self.physics.place_block(xy, yaw)
        self.pause(self.config.physics.settle_time)

    def visible(self, xy: np.ndarray) -> bool:
        """Whether the camera sees a block at xy whole: inside the image and not under a parked arm."""
        # The simulation's ray test, imported here: the real cell's path never imports MuJoCo.
        from dualarm_sim.physics.rendering import sees_block

        return sees_block(self.physics, self.config, xy, self.ssc32._lock, VIEW_MARGIN_PX)


def visible_tasks(rig: VirtualRig, arch: str, seed: int, episodes: int, goal: tuple[int, float, int | None] | None
                  ) -> tuple[Tasks, np.ndarray | None, int]:
    """The first `episodes` tasks of `evaluation_tasks(seed)` whose start and goal the camera sees whole.

    `goal`: (index into M', yaw, final arm or None) for every task instead of the drawn goals.
    Returns the tasks, their final arms (architecture a) and how many drawn tasks were passed over.
    """
    from dualarm_sim.workspace import workspace_for

    ws = workspace_for(rig.config)
    seen = {}

    def ok(i: int) -> bool:
        if i not in seen:
            seen[i] = rig.visible(ws.points[i])
        return seen[i]

    n = max(4, 2 * episodes)
    while True:
        tasks, final_arms = evaluation_tasks(ws, arch, seed, n)
        if goal is not None:
            index, yaw, final = goal
            tasks = Tasks(tasks.start, tasks.theta, np.full(n, index), np.full(n, yaw))
            final_arms = None if final is None else np.full(n, final)
        keep = [i for i in range(n) if ok(int(tasks.start[i])) and ok(int(tasks.goal[i]))]
        if len(keep) >= episodes or n > 64 * episodes:
            break
        n *= 2
    if len(keep) < episodes:
        raise DeployError(f"the camera sees the block whole at too few task points of seed {seed}: "
                          f"{len(keep)} of {n} tasks (is the goal in view?)")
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


def run_deploy(config: CellConfig, make_policy: Callable, arch: str, encoding: str, tasks: Tasks,
               final_arms: np.ndarray | None, *, hardware: HardwareCell, camera: Camera, log: DeployLog,
               rig: VirtualRig | None = None, predict: bool = False, settle: float = SETTLE,
               on_episode: Callable[[], None] | None = None, settings: dict | None = None,
               on_step: Callable | None = None, echo: Callable[[str], None] = print) -> DeployResult:
    """Run every task once on the cell; a fault parks the arms and raises DeployError (the log complete)."""
    t0 = time.monotonic()
    pause = rig.pause if rig is not None else time.sleep
    mover = Mover(hardware, log, pause, settle, echo)
    observer = Observer(Eye(camera, config), log, truth=rig.truth if rig is not None else None)
    envs = {}
    for final in ([0, 1] if arch == "a" else [None]):
        env = DeployEnv(config, arch, mover, observer, encoding, None if final is None else ARMS[final],
                        predict=predict)
        envs[final] = (env, make_policy(env))
    ws = envs[next(iter(envs))][0].core.ws
    result = DeployResult(log=str(log.path), skipped_tasks=int((settings or {}).get("skipped_tasks", 0)))
    log.write("start", **(settings or {}), episodes=len(tasks), arch=arch, cell_hash=config.hash)
    status, reason, park = "ok", None, None
    try:
        mover.start()
        for i in range(len(tasks)):
            task = tasks[i]
            env, policy = envs[int(final_arms[i]) if final_arms is not None else None]
            goal_xy, goal_theta = ws.points[int(task.goal[0])], float(task.goal_theta[0])
            log.write("episode", index=i, goal_mm=_mm(goal_xy), goal_deg=round(math.degrees(goal_theta), 2),
                      start_mm=_mm(ws.points[int(task.start[0])]) if rig is not None else None,
                      start_deg=round(math.degrees(float(task.theta[0])), 2) if rig is not None else None)
            if rig is not None:
                rig.place_block(ws.points[int(task.start[0])], float(task.theta[0]))
            result.episodes.append(_episode(env, policy, task, log, rig, predict, goal_xy, goal_theta, ws,
                                            on_step))
            if on_episode is not None:
                on_episode()
        park = mover.finish()
        reason = "finished"
    except KeyboardInterrupt:
        status, reason = "interrupted", "interrupted (Ctrl-C)"
        park = mover.park_after_fault()
    except (HardwareError, VisionError, DeployError) as exc:
        status, reason = "error", str(exc)
        log.write("error", kind=type(exc).__name__, message=str(exc))
        park = mover.park_after_fault()
    except BaseException as exc:  # a bug, not a fault of the cell: no park is tried, the traceback goes on
        status, reason = "error", f"{type(exc).__name__}: {exc}"
        park = "the arms were NOT parked: an unexpected error (check them before powering the servos again)"
        raise
    finally:
        result.vision_errors, result.observations = observer.errors, observer.observations
        result.wall_time_s = time.monotonic() - t0
        message = None if status == "ok" else f"{reason}; {park}"
        log.write("end", status=status, reason=reason, park=park, message=message, summary=_short(result.summary()))
        if status != "ok":
            try:
                hardware.disconnect()
            except HardwareError:
                pass
        log.close()
    if status == "interrupted":
        raise DeployInterrupted(f"{message}; log: {log.path}")
    if status == "error":
        raise DeployError(f"deploy stopped: {message}; log: {log.path}")
    return result


def _short(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "results"}


def _episode(env: DeployEnv, policy: Callable[[np.ndarray, dict], int], task: Tasks, log: DeployLog,
             rig: VirtualRig | None, predict: bool, goal_xy: np.ndarray, goal_theta: float, ws: Workspace,
             on_step: Callable | None = None) -> EpisodeReport:
    obs, info = env.reset(options={"task": task})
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
    position = yaw = None
    if predict:
        judged = "kinematic prediction (dry run)"
        success = info["outcome"] == "cr"
    else:
        if rig is not None:
            xy, theta = rig.truth()
            judged = "simulation truth"
        else:
            assert env.last_pose is not None  # the last look, which raises if it finds nothing
            xy, theta = env.last_pose.xy, env.last_pose.yaw
            judged = "camera"
        position = float(np.linalg.norm(xy - goal_xy))
        yaw = float(angle_error(theta, goal_theta, env.core.rules.period))
        success = final_made and yaw <= env.core.rules.tolerance and position <= ws.spacing
    report = EpisodeReport(outcome=info["outcome"], success=bool(success), moves=int(info["moves"]),
                           goal_mm=_mm(goal_xy), goal_deg=round(math.degrees(goal_theta), 2),
                           final_position_error_mm=None if position is None else round(1e3 * position, 2),
                           final_yaw_error_deg=None if yaw is None else round(math.degrees(yaw), 3),
                           judged_by=judged)
    log.write("result", **report.__dict__)
    return report


@contextmanager
def session(config: CellConfig, *, port: str | None, virtual: bool, camera_spec: str = "realsense",
            calibration: Calibration | None = None, dry: bool = False, echo: Callable[[str], None] = print,
            time_scale: float = 4.0, seed: int = 0, camera_model: CameraModel | None = None,
            **driver_options: Any) -> Iterator[tuple[HardwareCell, Camera, VirtualRig | None]]:
    """(hardware, camera, rig) for a run: the real port and camera, or the virtual rig; dry: nothing sent.

    `camera_model`: the camera vision measures through (`dualarm calibrate-camera`); default cell.toml's."""
    from hardware.calibration import load_calibration
    from hardware.camera import open_camera

    calibration = calibration if calibration is not None else load_calibration(config)
    if virtual:
        with VirtualRig(config, calibration, time_scale=time_scale, seed=seed) as rig:
            if camera_model is not None:
                rig.camera.model = camera_model
            yield _cell(config, rig.port, calibration, dry, echo, driver_options), rig.camera, rig
        return
    with open_camera(camera_spec, config) as camera:
        if camera_model is not None:
            camera.model = camera_model
        assert port is not None  # a real run names its port (the CLI: --port, or --virtual)
        yield _cell(config, port, calibration, dry, echo, driver_options), camera, None


def _cell(config: CellConfig, port: str, calibration: Calibration | None, dry: bool, echo: Callable[[str], None],
          driver_options: dict) -> HardwareCell:
    hardware = HardwareCell(config, port, calibration, **driver_options)
    return dry_run(hardware, echo) if dry else hardware


def deploy(config: CellConfig, make_policy: Callable, arch: str, encoding: str, *, port: str | None = None,
           virtual: bool = False, goal: tuple[int, float] | None = None, episodes: int = 1, seed: int = 0,
           dry: bool = False, log_path: str | Path | None = None, camera_spec: str = "realsense",
           calibration: Calibration | None = None, time_scale: float = 4.0, echo: Callable[[str], None] = print,
           on_episode: Callable[[], None] | None = None, on_record: Callable[[dict], None] | None = None,
           settings: dict | None = None, on_step: Callable | None = None, camera_model: CameraModel | None = None,
           **driver_options: Any) -> dict:
    """`dualarm deploy`: the whole run; its summary (the JSON keys), or DeployError after a fault.

    `goal`: (index into M', yaw) for every episode; None: the goals of `evaluation_tasks(seed)`. In
    virtual mode each episode starts at its task's start (the block put there by hand), on the real
    cell where the block lies. `on_step(env, action, reward, info)` after every reset (action None) and
    step, as `evaluate` calls it (a recording's hook).
    """
    from dualarm_sim.workspace import workspace_for

    if (port is None) == (not virtual):
        raise DeployError("deploy needs exactly one of a serial port and the virtual cell")
    ws = workspace_for(config)
    goal_spec = None if goal is None else (int(goal[0]), float(goal[1]), final_arm_of(ws, arch, int(goal[0])))
    path = Path(log_path) if log_path is not None else Path("deploy_logs") / time.strftime(
        "deploy-%Y%m%d-%H%M%S.jsonl", time.gmtime())
    log = DeployLog(path, on_record)
    try:
        with session(config, port=port, virtual=virtual, camera_spec=camera_spec, calibration=calibration,
                     dry=dry, echo=echo, time_scale=time_scale, seed=seed, camera_model=camera_model,
                     **driver_options) as (hardware, camera, rig):
            skipped = 0
            if rig is not None:
                tasks, final_arms, skipped = visible_tasks(rig, arch, seed, episodes, goal_spec)
            else:
                tasks, final_arms = evaluation_tasks(ws, arch, seed, episodes)
                if goal_spec is not None:
                    tasks = Tasks(tasks.start, tasks.theta, np.full(episodes, goal_spec[0]),
                                  np.full(episodes, goal_spec[1]))
                    final_arms = None if goal_spec[2] is None else np.full(episodes, goal_spec[2])
            result = run_deploy(config, make_policy, arch, encoding, tasks, final_arms, hardware=hardware,
                                camera=camera, log=log, rig=rig, predict=dry, on_episode=on_episode,
                                on_step=on_step, echo=echo,
                                settings={**(settings or {}), "mode": _mode(virtual, dry), "seed": seed,
                                          "skipped_tasks": skipped})
    except (HardwareError, VisionError) as exc:  # before the loop began: opening the camera or the rig
        if not log.closed:
            log.write("end", status="error", reason=str(exc), park="no move was sent", message=str(exc))
            log.close()
        raise DeployError(f"deploy could not start: {exc}; nothing was sent; log: {path}") from None
    return {**result.summary(), "mode": _mode(virtual, dry), "arch": arch, "seed": seed}


def _mode(virtual: bool, dry: bool) -> str:
    return ("virtual" if virtual else "port") + (" dry-run" if dry else "")


def final_arm_of(ws: Workspace, arch: str, goal: int) -> int | None:
    """Architecture a's final arm for a goal: the one arm that reaches it (UnreachableError in M'_m)."""
    if arch != "a":
        return None
    if ws.reach[0, goal] == ws.reach[1, goal]:
        raise UnreachableError("architecture a needs a goal that only one arm reaches (in M' - M'_m); "
                               f"({1e3 * ws.points[goal][0]:.0f}, {1e3 * ws.points[goal][1]:.0f}) mm is in the "
                               f"mutual space")
    return 0 if ws.reach[0, goal] else 1
