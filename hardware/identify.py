"""`dualarm identify` on a cell: the identification routine (`dualarm_sim.cell.identification`) on the real cell
(--port) or the virtual one (--virtual), its log and the identified files; or a refit from a saved log.

The routine drives `RealCell`, the same backend `deploy` drives: the SSC-32 (on the virtual cell a virtual
one on a pty) and the camera (a rendered one). A virtual cell that is not the controller's own has its
camera calibrated first, as `deploy` does; that calibration is the identified cell's [camera]. Every
command, look and sighting goes to DIR/identify.jsonl. The virtual cell's truth is reported for scoring
the fit; the fit never sees it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_sim.cell import identification
from dualarm_sim.cell.interface import FRAME_RATE
from dualarm_sim.config import CellConfig
from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.eye import OBSERVATION_FRAMES, SIGHTING_FRAMES, Eye
from hardware.calibration import Calibration
from hardware.deploy.log import DeployLog
from hardware.deploy.session import session
from hardware.deploy.settings import DeployError, DeployInterrupted, DeploySettings
from hardware.errors import HardwareError
from hardware.real_cell import CameraSenses, RealCell


class CellClock:
    """The time the routine takes a real cell: every move's time on the SSC-32, every wait, every camera frame.

    Counted from what was sent and asked for, not from a clock: the virtual cell's simulated time also runs
    while its camera renders, which a real camera does in its 33 ms a frame."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def count(self, record: dict) -> None:
        if record.get("event") == "command":
            self.seconds += (record.get("time_ms") or 0) / 1000.0
        elif record.get("event") == "sighting":
            self.seconds += SIGHTING_FRAMES / FRAME_RATE
        elif record.get("event") == "observe":
            self.seconds += OBSERVATION_FRAMES / FRAME_RATE

    def paused(self, pause: Callable[[float], None]) -> Callable[[float], None]:
        def counted(seconds: float) -> None:
            self.seconds += seconds
            pause(seconds)

        return counted


def identify_cell(
    config: CellConfig,
    settings: DeploySettings,
    out: Path,
    poses: int = identification.POSES,
    *,
    calibration: Calibration | None = None,
    camera_model: CameraModel | None = None,
    echo: Callable[[str], None] = print,
    tick: Callable[[], None] | None = None,
    **driver_options: Any,
) -> dict:
    """Run the routine on the cell `settings` names, write the identified files into `out`; the report."""
    out.mkdir(parents=True, exist_ok=True)
    clock = CellClock()
    log = DeployLog(out / "identify.jsonl", clock.count)
    t0 = time.monotonic()
    try:
        with session(
            config,
            settings,
            calibration=calibration,
            camera_model=camera_model,
            echo=echo,
            sighter="identify's poses",
            **driver_options,
        ) as (arms, camera, rig):
            senses = CameraSenses(Eye(camera, config), log, hand=rig)
            pause = clock.paused(rig.pause if rig is not None else time.sleep)
            cell = RealCell(arms, senses, log, pause, echo=echo, hand=rig)
            model = camera.model
            record = identification.camera_record(model)
            log.write(record.pop("event"), **record)
            try:
                cell.start()
                records = identification.identify(
                    cell,
                    np.random.default_rng(settings.seed),
                    poses,
                    record=lambda r: log.write(r["event"], **{k: v for k, v in r.items() if k != "event"}),
                    tick=tick,
                )
                cell.finish()
            except KeyboardInterrupt:  # as deploy's run: the arms parked before the interrupt goes on
                log.write("error", kind="KeyboardInterrupt", message="interrupted (Ctrl-C)")
                park = cell.park_after_fault()
                raise DeployInterrupted(f"identification interrupted (Ctrl-C); {park}; log: {log.path}") from None
            except (HardwareError, VisionError) as exc:
                log.write("error", kind=type(exc).__name__, message=str(exc))
                park = cell.park_after_fault()
                raise DeployError(f"identification stopped: {exc}; {park}; log: {log.path}") from None
            truth = None
            if rig is not None:
                table = 0.0 if rig.variation is None else 1e-3 * rig.variation.first("geometry.table_height_mm")
                truth = identification.truth_of(config, rig.physics.truth, table)
    except (HardwareError, VisionError) as exc:  # before the routine began: opening the camera or the rig
        raise DeployError(f"identification could not start: {exc}; nothing was sent; log: {log.path}") from None
    finally:
        log.close()
    found = identification.fit_records(config, records)
    report = identification.write(out, config, found, model, truth)
    return {**report, "cell_time_s": round(clock.seconds, 1), "wall_time_s": round(time.monotonic() - t0, 1)}


def refit(config: CellConfig, log: Path, out: Path) -> dict:
    """The identified files from a saved log (`identify.jsonl`), as the run that wrote it made them."""
    records = identification.read_log(log)
    found = identification.fit_records(config, records)
    return identification.write(out, config, found, identification.camera_of(config, records), None)
