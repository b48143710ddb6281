"""What the controller saw and believed, drawn into a Rerun recording: the one drawing of it for `dualarm
deploy --record` (the real cell's path: rerun, numpy and perception here, never MuJoCo) and `dualarm record`.

Entities (pixels of the camera model the controller measures through; metres, z up, in `world`):

- `seen/image`: the frame of each look (`perception.eye.Look`: the last frame the object was found in),
  `seen/found/...`: what perception found in it, drawn on it: `block/outline` (the fitted silhouette),
  `block/yaw` (from the top face's centre along the measured yaw), `block/marker` (the marker stud),
  `goal` and `gripper_<arm>` (the card's square, its corners in ArUco's order), `gripper_<arm>/grasp` (the
  grasp point the sighting puts the gripper at). A look clears the one before, so what is drawn is
  always what was found in the frame shown.
- `world/belief/block`: the block where the controller believes it (a wire box and its yaw arrow), beside
  the true one where that is known; `plots/belief/{position_mm,yaw_deg}`: belief minus truth.
- `log/looks`, `log/decisions`, `log/outcomes`: a line each, in the words both recordings use.

A caller sets the time (its own timeline) on the stream before calling.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.perception.block import Detection
from dualarm_sim.perception.eye import Look
from dualarm_sim.perception.markers import Sighting
from dualarm_sim.task.kinematics import wrap

SEEN = "seen"
JPEG_QUALITY = 85  # a 640 x 480 top view is about 15 kB
FOUND_COLOUR = [0, 230, 255]  # what perception found: cyan, on a red brick and a grey table alike
YAW_COLOUR = [255, 0, 200]
MARKER_COLOUR = [255, 255, 0]
BELIEF_COLOUR = [255, 140, 0]  # where the controller believes the block: orange, beside the red true one
TRUTH_COLOUR = [200, 30, 30]
GOAL_COLOUR = [40, 170, 70]
OUTCOME_TEXT = {"cr": "correct", "crwa": "correct robot, wrong angle", "wr": "wrong robot", "nf": "no final move"}
YAW_ARROW_M = 0.03  # the drawn yaw's length on the block's top face: about its side


def seen_view(width: int, height: int, name: str = "what the camera saw") -> rrb.Spatial2DView:
    """The 2-D view of the looks: the frame fills it (its bounds are the image's, not the overlays')."""
    return rrb.Spatial2DView(
        name=name,
        origin=f"/{SEEN}",
        visual_bounds=rrb.VisualBounds2D(x_range=[0.0, float(width)], y_range=[0.0, float(height)]),
    )


def blueprint(
    cell: rrb.Spatial3DView, cameras: list[rrb.Spatial2DView], plots: list[rrb.View], log: rrb.View, timeline: str
) -> rrb.Blueprint:
    """The one layout of both recordings: the cell and the camera views side by side on top, each as tall as
    the top row (in a 1600 x 1000 window one 4:3 image fills a half's width, two a third's each), and the
    plots (in tabs) beside the log below; the side panels closed, the time panel down to its play bar."""
    top = [cell, *cameras]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(*top, column_shares=[1] * len(top)),
            rrb.Horizontal(rrb.Tabs(*plots), log, column_shares=[1, 1]),
            row_shares=[2, 1],
        ),
        rrb.TimePanel(timeline=timeline, state="collapsed"),
        collapse_panels=True,
    )


def log_look(rec: rr.RecordingStream, look: Look, block_height: float) -> None:
    """One look: its frame, what perception found on it, and a line of what it measured (or why it refused)."""
    rec.log(f"{SEEN}/found", rr.Clear(recursive=True))
    rec.log(f"{SEEN}/image", rr.Image(np.ascontiguousarray(look.frame)).compress(jpeg_quality=JPEG_QUALITY))
    name = look.what if look.arm is None else f"{look.what}_{ARMS[look.arm]}"
    if isinstance(look.found, Detection):
        _draw_block(rec, look.found, look.model, block_height)
    elif isinstance(look.found, Sighting):
        _draw_card(rec, f"{SEEN}/found/{name}", look.found)
        if look.what == "gripper" and look.pose is not None:
            grasp_px = look.model.project(np.asarray(look.pose[0], float))
            rec.log(
                f"{SEEN}/found/{name}/grasp",
                rr.Points2D([grasp_px], radii=4.0, colors=[YAW_COLOUR], labels=["grasp point"], draw_order=12.0),
            )
    rec.log("log/looks", rr.TextLog(look_text(look), level="INFO" if look.error is None else "WARN"))


def look_text(look: Look) -> str:
    """'block at (x, y) mm, yaw d deg' and the like; a refused look says why."""
    what = look.what if look.arm is None else f"{ARMS[look.arm]} gripper"
    if look.error is not None:
        return f"{what}: not seen ({look.error})"
    if look.what == "block":
        d = look.pose
        return f"block at ({1e3 * d.xy[0]:.1f}, {1e3 * d.xy[1]:.1f}) mm, yaw {math.degrees(d.yaw):.1f} deg"
    xyz, yaw = look.pose
    where = ", ".join(f"{1e3 * float(v):.1f}" for v in xyz)
    return f"{what} at ({where}) mm, yaw {math.degrees(yaw):.1f} deg"


def _draw_block(rec: rr.RecordingStream, found: Detection, model: Any, block_height: float) -> None:
    path = f"{SEEN}/found/block"
    if found.outline_px is not None:
        rec.log(f"{path}/outline", rr.LineStrips2D([_closed(found.outline_px)], colors=[FOUND_COLOUR], draw_order=10.0))
    top = np.array([found.xy[0], found.xy[1], block_height])
    tip = top + YAW_ARROW_M * np.array([math.cos(found.yaw), math.sin(found.yaw), 0.0])
    start, end = model.project(np.stack([top, tip]))
    rec.log(
        f"{path}/yaw",
        rr.Arrows2D(
            origins=[start],
            vectors=[end - start],
            colors=[YAW_COLOUR],
            labels=[f"{math.degrees(found.yaw):.1f} deg"],
            draw_order=11.0,
        ),
    )
    rec.log(f"{path}/marker", rr.Points2D([found.marker_px], radii=3.0, colors=[MARKER_COLOUR], draw_order=11.0))


def _draw_card(rec: rr.RecordingStream, path: str, found: Sighting) -> None:
    rec.log(path, rr.LineStrips2D([_closed(found.corners_px)], colors=[FOUND_COLOUR], draw_order=10.0))
    rec.log(
        f"{path}/corners",
        rr.Points2D(found.corners_px, radii=2.5, colors=[FOUND_COLOUR], keypoint_ids=[0, 1, 2, 3], draw_order=11.0),
    )


def _closed(points: np.ndarray) -> np.ndarray:
    return np.vstack([points, points[:1]])


def log_bases(rec: rr.RecordingStream, config: CellConfig) -> None:
    """The arms' bases, each an arrow the way it faces, once."""
    for arm, pose in enumerate(config.bases):
        facing = 0.06 * np.array([math.cos(pose.yaw), math.sin(pose.yaw), 0.0])
        rec.log(
            f"world/bases/{ARMS[arm]}",
            rr.Arrows3D(origins=[[pose.x, pose.y, 0.002]], vectors=[facing], colors=[[20, 20, 20]], radii=0.002),
            static=True,
        )


def log_block(
    rec: rr.RecordingStream, path: str, xy: Any, yaw: float, size: tuple[float, float, float], colour: list[int]
) -> None:
    """A block's pose as a wire box on the table and an arrow along its yaw."""
    half = np.asarray(size, float) / 2
    rec.log(
        path,
        rr.Boxes3D(
            half_sizes=[half],
            centers=[[xy[0], xy[1], half[2]]],
            quaternions=[[0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]],  # x y z w
            colors=[colour],
            radii=0.0008,
        ),
    )
    rec.log(
        f"{path}/yaw",
        rr.Arrows3D(
            origins=[[xy[0], xy[1], size[2] + 0.003]],
            vectors=[[YAW_ARROW_M * math.cos(yaw), YAW_ARROW_M * math.sin(yaw), 0.0]],
            colors=[colour],
            radii=0.0012,
        ),
    )


def log_belief(
    rec: rr.RecordingStream,
    belief: tuple[Any, float],
    size: tuple[float, float, float],
    truth: tuple[Any, float] | None = None,
) -> None:
    """Where the controller believes the block (xy m, yaw rad); with the truth, how far the belief is off."""
    log_block(rec, "world/belief/block", belief[0], belief[1], size, BELIEF_COLOUR)
    if truth is not None:
        off = np.asarray(belief[0], float)[:2] - np.asarray(truth[0], float)[:2]
        rec.log("plots/belief/position_mm", rr.Scalars(1e3 * float(np.linalg.norm(off))))
        rec.log("plots/belief/yaw_deg", rr.Scalars(math.degrees(float(wrap(belief[1] - truth[1])))))


def log_series_styles(rec: rr.RecordingStream) -> None:
    rec.log("plots/belief/position_mm", rr.SeriesLines(names="belief - truth, position (mm)"), static=True)
    rec.log("plots/belief/yaw_deg", rr.SeriesLines(names="belief - truth, yaw (deg)"), static=True)


def decision_text(env: Any, state: Any, action: int, episode: int) -> tuple[str, bool]:
    """(the line a decision is logged as, whether the move is feasible): the arm and where it takes the block,
    from the task state the decision was made in (`state`, a `TaskState`) by `env`'s rules."""
    core = env.core
    offset = None if state.offset is None else np.array(state.offset)
    move = core.move(state.pos, state.theta, state.goal, state.goal_rel, action, core.site(state.pos, offset))
    arm, dst, final, feasible = int(move.arm), int(move.dst), bool(move.final), bool(move.feasible)
    x, y = 1e3 * core.ws.points[dst]
    where = f"({x:.0f}, {y:.0f}) mm"
    what = f"places the block at the goal {where} (final)" if final else f"hands over at {where}"
    text = f"episode {episode}, decision {action}: {ARMS[arm]} arm {what}"
    return (text if feasible else text + " - refused, nothing moves"), feasible


def log_outcome(rec: rr.RecordingStream, episode: int, info: dict) -> None:
    """An episode's end: its outcome, moves and yaw error (`info`, the env's last)."""
    outcome = info["outcome"]
    text = (
        f"episode {episode}: {outcome} ({OUTCOME_TEXT.get(outcome, '')}) after "
        f"{info['moves']} move(s), yaw error {math.degrees(info['orientation_error']):.2f} deg"
    )
    rec.log("log/outcomes", rr.TextLog(text, level="INFO" if outcome == "cr" else "WARN"))
