"""`dualarm deploy --record`: a Rerun recording of a deploy run, on the deploy log's clock, without MuJoCo.

What it shows comes from three hooks: every record of the deploy log (`DeployLog.on_record`: the pulses
sent, the moves commanded, the poses observed, the grasp points sighted, the goal read, every fault, park
and result), every look of the eye (`Eye.on_look`: the frame with what perception found drawn on it), and
the env after each reset and step (`on_step`: decisions and outcomes in the words `dualarm record` uses).
The looks and the belief are drawn by `dualarm_sim.experiments.overlays`, the drawing `dualarm record` shares; so the
real cell's path stays MuJoCo-free (DESIGN.md).

Entities (metres, z up; pixels in `seen`), beside `overlays`' `seen/...`, `world/belief/block`,
`plots/belief/...` and `log/{looks,decisions,outcomes}`:

- `world/truth/block` (the virtual cell: the simulation's truth at each look), `world/goal` (the goal card
  as read), `world/moves/<arm>` (each commanded move: an arrow from its pick to its place point),
  `world/sighted/<arm>` (the grasp points sighted), `world/bases/<arm>`, `world/camera_view` (what the
  camera model sees of the table);
- `pulses/<arm>/<servo>`: every pulse sent, in us; `log/events`: the run's start, faults, parks and end.

One timeline, `deploy_time`: seconds since the run started, the log's `t`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dualarm_sim.config import ARMS, JOINTS, CellConfig
from dualarm_sim.errors import DualarmError
from dualarm_sim.experiments import overlays
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.eye import Look
from hardware.deploy.log import DeployLog

TIMELINE = "deploy_time"
PULSE = re.compile(r"#(\d+)P(\d+)")  # the SSC-32's "#<channel>P<pulse us>" in a group move
TABLE_Z = 0.002  # m: moves and sightings drawn just above the table, over the camera's footprint
# How a log record's event is told in log/events, and at which level (the rest is drawn, or in a line of its own).
EVENTS = {"start": "INFO", "connected": "INFO", "hand-eye": "INFO", "error": "ERROR", "interrupt": "WARN"}


@dataclass(frozen=True)
class DeployRecordingSummary:
    path: Path
    looks: int
    records: int
    size_mb: float

    def as_dict(self) -> dict:
        return {"out": str(self.path), "looks": self.looks, "records": self.records, "size_mb": round(self.size_mb, 3)}


class DeployRecording:
    """One .rrd file of a deploy run, on `log`'s clock (`DeployLog.elapsed`, the records' `t`)."""

    def __init__(self, path: str | Path, config: CellConfig, log: DeployLog, name: str = "deploy") -> None:
        self.path = Path(path)
        if self.path.suffix != ".rrd":
            raise DualarmError(f"a Rerun recording is an .rrd file, got {self.path}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.config, self.clock = config, log.elapsed
        self._servo = {
            ch: (arm, servo)
            for arm in ARMS
            for ch, servo in zip(getattr(config.servos.channels, arm), (*JOINTS, "gripper"), strict=True)
        }
        self.rec = rr.RecordingStream("dualarm", recording_id=None)
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        self.rec.save(str(self.path), default_blueprint=self._blueprint())
        self.rec.send_recording_name(name)
        self._log_static()
        self.looks = self.records = 0
        self._episode = 0
        self._before: Any = None  # the task state the next decision is made in
        self._decided = 0.0  # the log's time of the last decision
        self._summary: DeployRecordingSummary | None = None

    # -- static ----------------------------------------------------------------------------------

    def _blueprint(self) -> rrb.Blueprint:
        camera = self.config.camera
        plots: list[rrb.View] = [rrb.TimeSeriesView(name=f"{arm} pulses (us)", origin=f"/pulses/{arm}") for arm in ARMS]
        return overlays.blueprint(
            rrb.Spatial3DView(
                name="belief, truth and moves",
                origin="/world",
                # From in front of the cell and above: the table between the bases fills the view.
                eye_controls=rrb.EyeControls3D(
                    position=[0.0, -0.42, 0.38], look_target=[0.0, -0.02, 0.0], eye_up=[0, 0, 1]
                ),
            ),
            [overlays.seen_view(camera.width, camera.height)],
            [*plots, rrb.TimeSeriesView(name="belief - truth", origin="/plots/belief")],
            rrb.TextLogView(name="looks, decisions and outcomes", origin="/log"),
            TIMELINE,
        )

    def _log_static(self) -> None:
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        overlays.log_bases(rec, self.config)
        model = CameraModel.from_config(self.config)
        w, h = model.width, model.height
        corners = model.to_plane(np.array([[0, 0], [w, 0], [w, h], [0, h]]), 0.0)
        footprint = np.column_stack([corners, np.zeros(4)])
        rec.log(
            "world/camera_view",
            rr.LineStrips3D([np.vstack([footprint, footprint[:1]])], colors=[[120, 120, 120]], radii=0.0008),
            static=True,
        )
        overlays.log_series_styles(rec)

    # -- hooks -------------------------------------------------------------------------------------

    def _at(self, t: float) -> None:
        self.rec.reset_time()
        self.rec.set_time(TIMELINE, duration=t)

    def on_look(self, look: Look) -> None:
        """`Eye.on_look`: the look's frame and what perception found on it."""
        self._at(self.clock())
        overlays.log_look(self.rec, look, self.config.block.size[2])
        self.looks += 1

    def on_record(self, record: dict) -> None:
        """`DeployLog.on_record`: what the record says, drawn or told, at its time."""
        self.records += 1
        self._at(record["t"])
        event, rec = record["event"], self.rec
        if event == "command":
            command = record["command"]  # the exact bytes sent (the log writes them as text)
            text = command.decode("ascii", "replace") if isinstance(command, bytes) else command
            for ch, pulse in PULSE.findall(text):
                arm, servo = self._servo.get(int(ch), ("other", f"ch{ch}"))
                rec.log(f"pulses/{arm}/{servo}", rr.Scalars(float(pulse)))
        elif event == "move":
            pick, place = _m(record["pick_mm"]), _m(record["place_mm"])
            how = ("guided" if record["guided"] else "open loop") + (", hand-eye" if record["hand_eye"] else "")
            rec.log(
                f"world/moves/{record['arm']}",
                rr.Arrows3D(
                    origins=[[*pick, TABLE_Z]],
                    vectors=[[*(place - pick), 0.0]],
                    colors=[overlays.BELIEF_COLOUR],
                    radii=0.0015,
                    labels=[f"{record['arm']}: {how}"],
                ),
            )
        elif event == "observe" and record.get("ok") and "x_mm" in record:
            belief = (_m([record["x_mm"], record["y_mm"]]), math.radians(record["yaw_deg"]))
            truth = record.get("truth")
            true = None if truth is None else (_m([truth["x_mm"], truth["y_mm"]]), math.radians(truth["yaw_deg"]))
            overlays.log_belief(rec, belief, self.config.block.size, true)
            if true is not None:
                overlays.log_block(rec, "world/truth/block", *true, self.config.block.size, overlays.TRUTH_COLOUR)
        elif event == "sighting" and record.get("ok"):
            rec.log(
                f"world/sighted/{record['arm']}",
                rr.Points3D([_m(record["xyz_mm"])], radii=0.003, colors=[overlays.YAW_COLOUR]),
            )
        elif event == "goal" and record.get("ok"):
            xy, yaw = _m(record["xy_mm"]), math.radians(record["yaw_deg"])
            overlays.log_block(rec, "world/goal", xy, yaw, self.config.block.size, overlays.GOAL_COLOUR)
        elif event == "decision":
            self._decided = record["t"]
        elif event == "result":
            ok = record["success"]
            text = f"episode {self._episode}: {'success' if ok else 'failure'} (judged by {record['judged_by']})"
            if record["final_position_error_mm"] is not None:
                text += (
                    f", {record['final_position_error_mm']:.1f} mm and "
                    f"{record['final_yaw_error_deg']:.2f} deg from the goal"
                )
            rec.log("log/outcomes", rr.TextLog(text, level="INFO" if ok else "WARN"))
        elif event in ("park", "end"):
            done = record.get("parked", record.get("status") == "ok")
            text = f"{event}: " + ", ".join(f"{k} {v}" for k, v in record.items() if k not in ("t", "event", "summary"))
            rec.log("log/events", rr.TextLog(text, level="INFO" if done else "ERROR"))
        elif event in EVENTS:
            text = f"{event}: " + ", ".join(f"{k} {v}" for k, v in record.items() if k not in ("t", "event"))
            rec.log("log/events", rr.TextLog(text, level=EVENTS[event]))

    def on_step(self, env: Any, action: int | None, reward: float, info: dict) -> None:
        """`evaluate`'s on_step: a reset (action None) begins an episode; a step's decision and its outcome."""
        if action is None:
            self._episode += 1
        else:
            text, feasible = overlays.decision_text(env.unwrapped, self._before, action, self._episode)
            self._at(self._decided)
            self.rec.log("log/decisions", rr.TextLog(text, level="INFO" if feasible else "WARN"))
        if info["outcome"]:
            self._at(self.clock())
            overlays.log_outcome(self.rec, self._episode, info)
        self._before = env.unwrapped.state

    # -- end ---------------------------------------------------------------------------------------

    def close(self) -> DeployRecordingSummary:
        """Write everything out; the summary of what the file holds."""
        if self._summary is None:
            self.rec.flush()
            self.rec.disconnect()
            size = self.path.stat().st_size / 1e6
            self._summary = DeployRecordingSummary(self.path, self.looks, self.records, size)
        return self._summary


def _m(mm: list[float]) -> np.ndarray:
    return 1e-3 * np.asarray(mm, float)
