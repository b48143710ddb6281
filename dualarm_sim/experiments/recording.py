"""Rerun recordings of hand-over episodes that a person can watch (`dualarm record`, `dualarm eval --record`).

A `Recording` is one .rrd file. It logs the cell once, statically, from the
compiled MJCF model: every visible geom (boxes, capsules, cylinders, spheres,
the brick's mesh and its marker) as a child of its body's entity, the table,
the bases' facing arrows, the top camera's pinhole, and M'_L - M'_m, M'_R - M'_m
and M'_m at the table in the colours of the Fig. 3 picture (`plots.py`). Then it
watches episodes through two hooks: `watch(make_policy)` hands every env to the
recording before its first reset (a physics env's `PhysicsCell.on_step` then
captures frames), and `log_step` is `evaluation.evaluate`'s `on_step`.

Entities (metres, z up):

- `world/<body tree>`: `world/left/base_link/turntable/humerus/...`, `world/block`;
  a body's transform is relative to its parent body, so only jointed bodies change.
- `world/goal/{outline,yaw}`, `world/camera` (pinhole), `world/camera/image` (JPEG).
- `plots/gripper_mm/{left,right}` (finger gap), `plots/block/{yaw_deg,height_mm}`,
  `plots/step/{orientation_error_deg,reward}`; `log/decisions`, `log/outcomes`.
- what the controller saw and believed (`overlays`, the drawing `dualarm deploy --record` shares): in a
  physics env every step's `world/belief/block` beside the true `world/block`, and with rendered sensing
  (`looks`) every look's frame with what perception found on it (`seen/...`, `log/looks`).

Timelines: `sim_time` (physics only; episodes follow each other) carries the
frames at `fps`, the camera images at `camera_fps` and, at the times they
happened, every step's entries; `step` counts every reset and every decision of
the recording. The kinematic env has no physics frames: its block pose is
logged per step, the arms parked. A randomized physics env makes a new cell
inside each reset: that episode's frames (and looks) start once it has settled,
and the static geometry stays the nominal cell's.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dualarm_sim.physics import headless_rendering

headless_rendering()  # before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402
from PIL import Image  # noqa: E402

from dualarm_sim.config import ARMS, CellConfig  # noqa: E402
from dualarm_sim.errors import DualarmError  # noqa: E402
from dualarm_sim.experiments import overlays  # noqa: E402
from dualarm_sim.experiments.cell_drawing import (  # noqa: E402
    body_paths,
    geom_archetype,
    log_camera,
    log_layout,
    relative_poses,
    xyzw,
    yaw_quat,
)
from dualarm_sim.physics.cell_scene import compile_cell  # noqa: E402
from dualarm_sim.physics.rendering import TopCamera  # noqa: E402
from dualarm_sim.task import moves  # noqa: E402
from dualarm_sim.task.workspace import workspace_for  # noqa: E402

if TYPE_CHECKING:
    import gymnasium as gym

    from dualarm_sim.envs.handover import HandoverEnv, TaskState
    from dualarm_sim.perception.eye import Look
    from dualarm_sim.physics.simulation import PhysicsCell

DEFAULT_FPS = 30.0  # physics frames per simulated second
DEFAULT_CAMERA_FPS = 15.0
VISIBLE_GROUPS = (0, 1, 2)  # what MuJoCo's own viewer shows; group 3 holds the collision hulls
EPISODE_GAP = 0.5  # s of sim_time between two episodes, so a seek lands in one of them
LOOK_SPACING = 1e-3  # s of sim_time between looks of one instant (the goal's and the block's at a reset)


@dataclass(frozen=True)
class RecordingSummary:
    path: Path
    episodes: int
    steps: int  # decisions
    frames: int  # physics frames on sim_time
    images: int  # camera images
    looks: int  # the controller's looks, drawn with what perception found
    sim_time_s: float  # simulated time of all episodes
    wall_time_s: float
    size_mb: float

    def as_dict(self) -> dict:
        return {
            "out": str(self.path),
            "episodes": self.episodes,
            "steps": self.steps,
            "frames": self.frames,
            "images": self.images,
            "looks": self.looks,
            "sim_time_s": round(self.sim_time_s, 3),
            "wall_time_s": round(self.wall_time_s, 2),
            "size_mb": round(self.size_mb, 3),
        }


# -- the recording ------------------------------------------------------------------------------------


class Recording:
    """One .rrd file: the cell once, then every episode it is shown through `watch` and `log_step`."""

    def __init__(
        self,
        path: str | Path,
        config: CellConfig,
        physics: bool = True,
        fps: float = DEFAULT_FPS,
        camera_fps: float = DEFAULT_CAMERA_FPS,
        name: str = "dualarm",
        looks: bool = False,
    ) -> None:
        if fps <= 0:
            raise DualarmError(f"the physics frame rate must be positive, got {fps:g}")
        if camera_fps < 0:
            raise DualarmError(f"the camera frame rate must be 0 (no images) or positive, got {camera_fps:g}")
        self.path = Path(path)
        if self.path.suffix != ".rrd":
            raise DualarmError(f"a Rerun recording is an .rrd file, got {self.path}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.config, self.physics, self.fps, self.camera_fps = config, physics, float(fps), float(camera_fps)
        self.looks = looks  # the controller looks at rendered frames: they get a view of their own
        self.scene = compile_cell(config)
        self.ws = workspace_for(config)
        model = self.scene.model
        self._paths = body_paths(model)
        # Bodies with a joint, and the goal card (a mocap body the env lays at each task's goal): the rest never move.
        self._moving = np.flatnonzero((model.body_jntnum > 0) | (model.body_mocapid >= 0))
        self._parents = model.body_parentid[self._moving]
        self._fingers = self.scene.finger_qpos

        self.rec = rr.RecordingStream("dualarm", recording_id=None)
        self.rec.set_log_time_enabled(False)  # wall-clock stamps are noise to a viewer of simulated time
        self.rec.set_log_tick_enabled(False)
        self.rec.save(str(self.path), default_blueprint=self._blueprint())
        self.rec.send_recording_name(name)
        self._t0 = time.perf_counter()
        self._log_cell()

        self._renderers: dict[int, TopCamera] = {}  # per env
        self._buffer: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self._images: list[tuple[float, bytes]] = []
        self._next_frame = self._next_image = 0.0
        self._last_t = -1.0
        self._last_look = -math.inf
        self._captured = self._rendered = (0, -1.0)  # (data, time) of the last frame and image taken
        self._offset = 0.0  # sim_time of the current episode's t = 0
        self._end = -EPISODE_GAP  # sim_time where the last episode ended
        self._step = -1
        self._episode = 0
        self._before: tuple[Any, float] | None = None  # (state, sim_time) the next decision starts from
        self.frames = self.images = self.steps = self.seen = 0
        self.sim_time = 0.0
        self._summary: RecordingSummary | None = None

    # -- static ----------------------------------------------------------------------------------

    def _blueprint(self) -> rrb.Blueprint:
        """`overlays.blueprint`: the cell beside the camera's images (the top camera's and, with `looks`, the
        controller's), each view bounded by the image so the frame fills it; plots and the log below."""
        plots: list[rrb.View] = [rrb.TimeSeriesView(name="per step", origin="/plots/step")]
        log = rrb.TextLogView(name="decisions and outcomes", origin="/log")
        cameras = []
        if self.physics:
            width, height = self.config.camera.width, self.config.camera.height
            plots = [
                rrb.TimeSeriesView(name="block", origin="/plots/block"),
                rrb.TimeSeriesView(name="belief - truth", origin="/plots/belief"),
                rrb.TimeSeriesView(name="gripper opening (mm)", origin="/plots/gripper_mm"),
                *plots,
            ]
            camera = rrb.Spatial2DView(
                name="top camera",
                origin="/world/camera",
                contents=["+ /world/camera/image"],
                visual_bounds=rrb.VisualBounds2D(x_range=[0.0, float(width)], y_range=[0.0, float(height)]),
            )
            cameras = [camera, overlays.seen_view(width, height)] if self.looks else [camera]
        # The camera's image stays in its own view: in the 3-D one it would hang over the cell.
        cell = rrb.Spatial3DView(name="cell", origin="/world", contents=["+ /world/**", "- /world/camera/**"])
        return overlays.blueprint(cell, cameras, plots, log, "sim_time" if self.physics else "step")

    def _log_cell(self) -> None:
        """What does not move, once: the cell's bodies and shapes, its layout, the camera and the plots' styles."""
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log_bodies()
        log_layout(self.rec, self.config, self.ws)
        log_camera(self.rec, self.scene, self.config)
        self._log_series_styles()

    def _log_bodies(self) -> None:
        """The bodies that do not move, each at its offset from its parent, and the shapes of the visible geoms."""
        rec, model = self.rec, self.scene.model
        moving = set(self._moving.tolist())
        for b in range(1, model.nbody):
            if b not in moving:  # fixed to its parent: the MJCF's own offset, once
                rec.log(
                    self._paths[b],
                    rr.Transform3D(
                        translation=model.body_pos[b], quaternion=rr.Quaternion(xyzw=xyzw(model.body_quat[b]))
                    ),
                    static=True,
                )
        for g in range(model.ngeom):
            if model.geom_group[g] not in VISIBLE_GROUPS:
                continue
            shape = geom_archetype(model, g)
            if shape is not None:
                name = model.geom(g).name.split("/")[-1] or f"geom{g}"
                rec.log(f"{self._paths[model.geom_bodyid[g]]}/{name}", shape, static=True)

    def _log_series_styles(self) -> None:
        """How the plots draw their series: the step figures as points, the grippers' gaps as lines."""
        rec = self.rec
        rec.log(
            "plots/step/orientation_error_deg", rr.SeriesPoints(names="yaw error (deg)", marker_sizes=4), static=True
        )
        rec.log("plots/step/reward", rr.SeriesPoints(names="reward", marker_sizes=4), static=True)
        for name in ARMS:
            rec.log(f"plots/gripper_mm/{name}", rr.SeriesLines(names=f"{name} gap"), static=True)
        overlays.log_series_styles(rec)

    # -- hooks -------------------------------------------------------------------------------------

    def watch(self, make_policy: Callable[[Any], Any]) -> Callable[[Any], Any]:
        """`make_policy` wrapped so that every env it is given is recorded from its first reset on."""

        def factory(env: Any) -> Any:
            self.attach(env)
            return make_policy(env)

        return factory

    def attach(self, env: gym.Env) -> bool:
        """Capture a physics env's frames (a kinematic env needs nothing beyond `log_step`).

        True when it hooked a cell that was not hooked yet.
        """
        cell = _physics_cell(env)
        if cell is None or cell.on_step is not None:
            return False
        if not self.physics:
            raise ValueError("a kinematic recording was handed a physics env")
        key = id(env.unwrapped)
        cell.on_step = lambda data: self._frame(key, cell, data)
        cell.on_look = lambda look: self._look(cell, look)
        return True

    def _frame(self, key: int, cell: PhysicsCell, data: mujoco.MjData) -> None:
        """PhysicsCell.on_step: keep a frame every 1/fps s of simulated time, an image every 1/camera_fps."""
        t = data.time
        if t < self._last_t:  # the cell was reset: a new episode's clock
            self._next_frame = self._next_image = 0.0
        self._last_t = t
        if t >= self._next_frame - 1e-9:
            self._capture(data)
            self._next_frame = (math.floor(t * self.fps + 1e-6) + 1) / self.fps
        if self.camera_fps > 0 and t >= self._next_image - 1e-9:
            self._render(key, cell, data)
            self._next_image = (math.floor(t * self.camera_fps + 1e-6) + 1) / self.camera_fps

    def _look(self, cell: PhysicsCell, look: Look) -> None:
        """PhysicsCell.on_look: the look's frame and findings at the time it was made (the looks of a reset
        belong to the episode it begins, which starts EPISODE_GAP after the last one ended). A look takes no
        simulated time: one made at the same instant as the last is shown LOOK_SPACING after it."""
        t = max(self._end + EPISODE_GAP + cell.data.time, self._last_look + LOOK_SPACING)
        self._last_look = t
        self.rec.reset_time()
        self.rec.set_time("sim_time", duration=t)
        overlays.log_look(self.rec, look, self.config.block.size[2])
        self.seen += 1

    def _keep(self, key: int, cell: PhysicsCell) -> None:
        """The cell's state now as a frame and an image, unless the rate just took them."""
        data = cell.data
        if self._captured != (id(data), data.time):
            self._capture(data)
        if self.camera_fps > 0 and self._rendered != (id(data), data.time):
            self._render(key, cell, data)

    def _capture(self, data: mujoco.MjData) -> None:
        gaps = data.qpos[self._fingers].sum(axis=1)
        self._buffer.append((float(data.time), data.xpos.copy(), data.xquat.copy(), gaps))
        self._captured = (id(data), data.time)

    def _render(self, key: int, cell: PhysicsCell, data: mujoco.MjData) -> None:
        camera = self._renderers.get(key)
        if camera is None:
            camera = self._renderers[key] = TopCamera(self.config.camera.width, self.config.camera.height)
        frame, _ = camera.frames(cell.model, data, cell.scene.camera)
        jpeg = io.BytesIO()
        Image.fromarray(frame).save(jpeg, format="JPEG", quality=overlays.JPEG_QUALITY)
        self._images.append((float(data.time), jpeg.getvalue()))
        self._rendered = (id(data), data.time)

    def log_step(self, env: HandoverEnv, action: int | None, reward: float, info: dict) -> None:
        """`evaluate`'s on_step: after a reset (action None) or a step of `env`."""
        cell = _physics_cell(env)
        env = env.unwrapped
        self._step += 1
        if action is None:
            self._episode += 1
            self._offset = self._end + EPISODE_GAP
        now = self._offset + (cell.time if cell is not None else 0.0)
        if cell is not None:
            if action is None and self.attach(env):
                # A cell made inside reset (randomization recomposes it): its episode starts settled.
                self._keep(id(env), cell)
            self._flush()
        rec = self.rec
        rec.reset_time()
        rec.set_time("step", sequence=self._step)
        if cell is not None:
            rec.set_time("sim_time", duration=now)
        state = env.state
        if action is None:
            self._log_goal(state)
            if cell is None and self._episode == 1:
                self._log_parked()
            if getattr(env, "variation", None) is not None:
                rec.log("log/variation", rr.TextDocument(f"episode {self._episode}: {env.variation.describe()}"))
        else:
            self._log_decision(env, action, now)
            rec.log("plots/step/orientation_error_deg", rr.Scalars(math.degrees(info["orientation_error"])))
            rec.log("plots/step/reward", rr.Scalars(float(reward)))
        if cell is not None:  # a cell env: the controller's belief, against the truth
            measured = env.measured()
            if measured is not None:
                overlays.log_belief(rec, measured[:2], self.config.block.size, cell.true_block())
        else:
            xy = env.core.ws.points[state.pos] + (0.0 if state.offset is None else np.array(state.offset))
            rec.log(
                "world/block",
                rr.Transform3D(
                    translation=[xy[0], xy[1], 0.0], quaternion=rr.Quaternion(xyzw=xyzw(yaw_quat(state.theta)))
                ),
            )
        if info["outcome"]:
            if cell is not None:
                self._end_episode(id(env), cell)
                now = self._end
                rec.set_time("sim_time", duration=now)
            overlays.log_outcome(rec, self._episode, info)
        self._before = (state, now)

    def _log_goal(self, state: TaskState) -> None:
        xy, yaw, size = self.ws.points[state.goal], state.goal_theta, self.config.block.size
        self.rec.log(
            "world/goal/outline",
            rr.Boxes3D(
                half_sizes=[np.array(size) / 2],
                centers=[[xy[0], xy[1], size[2] / 2]],
                quaternions=[xyzw(yaw_quat(yaw))],
                colors=[[40, 170, 70]],
            ),
        )
        self.rec.log(
            "world/goal/yaw",
            rr.Arrows3D(
                origins=[[xy[0], xy[1], size[2] + 0.002]],
                vectors=[[0.04 * math.cos(yaw), 0.04 * math.sin(yaw), 0.0]],
                colors=[[40, 170, 70]],
                radii=0.0015,
            ),
        )

    def _log_parked(self) -> None:
        """The kinematic env has no arm states: both arms parked as the physics cell parks them."""
        model, cell = self.scene.model, self.scene
        data = mujoco.MjData(model)
        for arm in range(len(ARMS)):
            data.qpos[cell.joint_qpos[arm]] = moves.park_pose(self.config, arm)
            data.qpos[cell.finger_qpos[arm]] = self.config.arm.gripper_opening / 2
        mujoco.mj_kinematics(model, data)
        arm_bodies = [k for k, b in enumerate(self._moving) if b != cell.block_body]
        pos, quat = relative_poses(data.xpos, data.xquat, self._parents[arm_bodies], self._moving[arm_bodies])
        for k, p, q in zip(arm_bodies, pos, quat, strict=True):
            self.rec.log(
                self._paths[self._moving[k]], rr.Transform3D(translation=p, quaternion=rr.Quaternion(xyzw=xyzw(q)))
            )

    def _log_decision(self, env: HandoverEnv, action: int, now: float) -> None:
        assert self._before is not None  # set by the reset or step before
        state, start = self._before
        text, feasible = overlays.decision_text(env, state, action, self._episode)
        if self.physics:
            self.rec.set_time("sim_time", duration=start)  # shown when the move begins
        self.rec.log("log/decisions", rr.TextLog(text, level="INFO" if feasible else "WARN"))
        if self.physics:
            self.rec.set_time("sim_time", duration=now)
        self.steps += 1

    def _end_episode(self, key: int, cell: PhysicsCell) -> None:
        """The episode's last state as a frame (and image), whatever the rate left out."""
        self._keep(key, cell)
        self._flush()
        data = cell.data
        self._end = self._offset + data.time
        self.sim_time += data.time

    def _flush(self) -> None:
        """Send the buffered frames and images on sim_time (columns: one chunk per entity)."""
        if self._buffer:
            times = self._offset + np.array([f[0] for f in self._buffer])
            xpos, xquat = np.stack([f[1] for f in self._buffer]), np.stack([f[2] for f in self._buffer])
            gaps = np.stack([f[3] for f in self._buffer])
            pos, quat = relative_poses(xpos, xquat, self._parents, self._moving)
            index = [rr.TimeColumn("sim_time", duration=times)]
            for k, body in enumerate(self._moving):
                self.rec.send_columns(
                    self._paths[body],
                    indexes=index,
                    columns=rr.Transform3D.columns(translation=pos[:, k], quaternion=xyzw(quat[:, k])),
                )
            for arm, name in enumerate(ARMS):
                self.rec.send_columns(
                    f"plots/gripper_mm/{name}", indexes=index, columns=rr.Scalars.columns(scalars=1e3 * gaps[:, arm])
                )
            b = self.scene.block_body
            w, x, y, z = xquat[:, b].T
            yaw = np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
            self.rec.send_columns("plots/block/yaw_deg", indexes=index, columns=rr.Scalars.columns(scalars=yaw))
            self.rec.send_columns(
                "plots/block/height_mm", indexes=index, columns=rr.Scalars.columns(scalars=1e3 * xpos[:, b, 2])
            )
            self.frames += len(self._buffer)
            self._buffer.clear()
        if self._images:
            times = self._offset + np.array([t for t, _ in self._images])
            self.rec.send_columns(
                "world/camera/image",
                indexes=[rr.TimeColumn("sim_time", duration=times)],
                # Opaque: a 2-D view would draw an image under a pinhole half transparent.
                columns=rr.EncodedImage.columns(
                    blob=[b for _, b in self._images],
                    media_type=["image/jpeg"] * len(self._images),
                    opacity=[1.0] * len(self._images),
                ),
            )
            self.images += len(self._images)
            self._images.clear()

    # -- end ---------------------------------------------------------------------------------------

    def close(self) -> RecordingSummary:
        """Write everything out; the summary of what the file holds."""
        if self._summary is None:
            self._flush()
            self.rec.flush()
            self.rec.disconnect()
            for camera in self._renderers.values():
                camera.close()
            self._summary = RecordingSummary(
                path=self.path,
                episodes=self._episode,
                steps=self.steps,
                frames=self.frames,
                images=self.images,
                looks=self.seen,
                sim_time_s=self.sim_time,
                wall_time_s=time.perf_counter() - self._t0,
                size_mb=self.path.stat().st_size / 1e6,
            )
        return self._summary

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _physics_cell(env: gym.Env) -> PhysicsCell | None:
    """The MuJoCo cell a physics env runs on (whose frames a recording takes); None for any other env."""
    cell = getattr(env.unwrapped, "cell", None)
    return cell if hasattr(cell, "on_step") else None
