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

`record`: a Rerun recording of the run beside the log, on its clock (`hardware.deploy.record`): every
look's frame with what perception found drawn on it, the belief beside the truth (virtual mode), the moves
and pulses commanded, the decisions and outcomes.

The log (JSON lines, flushed per record, `hardware.deploy.log`) holds the run's settings (the virtual
cell's drawn variation among them), every group move sent (its exact bytes), every look (block, gripper
sighting, goal card; with the simulation's truth in virtual mode), every decision, the hand-eye fit,
every episode's result, the error if any, the park's outcome, and a last `end` record that says why the
run stopped (`reason`) and how the park went (`park`).

`--dry-run`: the driver talks to no controller (`DryRunPort` prints each line it would send); the first
pose of each episode is observed, the rest are the kinematic model's prediction.

Virtual mode: the same loop on the virtual rig (`rig.VirtualRig`), on the tasks its camera sees whole.

This module opens the cell (`session`) and drives the run (`deploy`); the run itself is `run`'s, its
settings `settings`'.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.envs.core import PolicyTerms
from dualarm_sim.envs.tasks import Tasks, evaluation_tasks
from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.camera_model import CameraModel
from hardware.camera import Camera
from hardware.deploy.log import DeployLog
from hardware.deploy.rig import VIRTUAL_REPLY_TIMEOUT_S, VirtualRig, visible_tasks, with_goal
from hardware.deploy.run import final_arm_of, run_deploy
from hardware.deploy.settings import DeployError, DeploySettings
from hardware.errors import HardwareError
from hardware.servo_arms import ServoArms
from hardware.ssc32 import SSC32

if TYPE_CHECKING:
    from dualarm_sim.task.workspace import Workspace
    from hardware.calibration import Calibration
    from hardware.deploy.record import DeployRecording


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
    terms: PolicyTerms,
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
                terms,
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
    from hardware.deploy.record import DeployRecording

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
    """The log's file: the one asked for, or a new one in deploy_logs/ named for the time (UTC), claimed by
    creating it: two runs started in the same second get two logs (-2 on the second's), not one between them."""
    if path is not None:
        return Path(path)
    folder = Path("deploy_logs")
    folder.mkdir(exist_ok=True)
    stem = time.strftime("deploy-%Y%m%d-%H%M%S", time.gmtime())
    k = 1
    while True:
        candidate = folder / (f"{stem}.jsonl" if k == 1 else f"{stem}-{k}.jsonl")
        try:
            candidate.open("x").close()
        except FileExistsError:
            k += 1
            continue
        return candidate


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
    return (*with_goal(*evaluation_tasks(ws, arch, settings.seed, settings.episodes), goal), 0)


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
