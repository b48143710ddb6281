"""The MuJoCo cell drawn into a Rerun recording, once: the bodies' entity paths, each visible geom as a
Rerun primitive, the arms' bases and the manipulation spaces on the table, the top camera's pose and pinhole;
and the pose arithmetic between MuJoCo (quaternions w x y z) and Rerun (x y z w). `recording` draws the cell
with these and then moves it, episode by episode.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from dualarm_sim.physics import headless_rendering

headless_rendering()  # before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import rerun as rr  # noqa: E402

from dualarm_sim.experiments import overlays  # noqa: E402
from dualarm_sim.experiments.plots import LEFT_COLOUR, MUTUAL_COLOUR, RIGHT_COLOUR  # noqa: E402

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from dualarm_sim.config import CellConfig
    from dualarm_sim.physics.cell_scene import CellScene
    from dualarm_sim.task.workspace import Workspace


# -- pose helpers (MuJoCo quaternions are w x y z, Rerun's x y z w) -------------------------------


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternions q (w x y z), batched."""
    u, w = q[..., 1:], q[..., :1]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def relative_poses(
    xpos: np.ndarray, xquat: np.ndarray, parent: np.ndarray, child: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(translation, quaternion w x y z) of bodies `child` in the frames of bodies `parent`, from world poses."""
    inv = xquat[..., parent, :] * np.array([1.0, -1.0, -1.0, -1.0])
    return _rotate(inv, xpos[..., child, :] - xpos[..., parent, :]), _quat_mul(inv, xquat[..., child, :])


def xyzw(q: ArrayLike) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q[..., [1, 2, 3, 0]]


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _rgb(hex_colour: str) -> list[int]:
    return [int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)]


def _rgba8(rgba: ArrayLike) -> np.ndarray:
    return np.round(np.clip(rgba, 0.0, 1.0) * 255).astype(np.uint8)


# -- the static cell --------------------------------------------------------------------------------


def body_paths(model: mujoco.MjModel) -> list[str]:
    """The entity path of every body: its parents' path and its own MJCF name without the arm prefix."""
    paths = ["world"]
    for b in range(1, model.nbody):
        name = model.body(b).name.rstrip("/").split("/")[-1] or f"body{b}"
        paths.append(f"{paths[model.body_parentid[b]]}/{name}")
    return paths


def geom_archetype(model: mujoco.MjModel, g: int) -> Any:
    """The Rerun primitive of geom g, posed in its body's frame; None for a type it does not draw."""
    kind = mujoco.mjtGeom(model.geom_type[g])
    size, pos, quat = model.geom_size[g], model.geom_pos[g], model.geom_quat[g]
    rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
    colour, solid = [_rgba8(rgba)], rr.components.FillMode.Solid
    if kind == mujoco.mjtGeom.mjGEOM_PLANE:  # drawn as a 2 mm slab whose top face is the plane
        return rr.Boxes3D(
            half_sizes=[[size[0], size[1], 0.001]],
            centers=[pos - _rotate(quat, np.array([0, 0, 0.001]))],
            quaternions=[xyzw(quat)],
            colors=colour,
            fill_mode=solid,
        )
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return rr.Boxes3D(half_sizes=[size], centers=[pos], quaternions=[xyzw(quat)], colors=colour, fill_mode=solid)
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:  # MuJoCo: radius, half-length about the centre
        return rr.Cylinders3D(
            lengths=[2 * size[1]],
            radii=[size[0]],
            centers=[pos],
            quaternions=[xyzw(quat)],
            colors=colour,
            fill_mode=solid,
        )
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:  # Rerun's capsule runs from its origin along +z
        start = pos - _rotate(quat, np.array([0, 0, size[1]]))
        return rr.Capsules3D(
            lengths=[2 * size[1]], radii=[size[0]], translations=[start], quaternions=[xyzw(quat)], colors=colour
        )
    if kind in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        half = [size[0]] * 3 if kind == mujoco.mjtGeom.mjGEOM_SPHERE else size
        return rr.Ellipsoids3D(
            half_sizes=[half], centers=[pos], quaternions=[xyzw(quat)], colors=colour, fill_mode=solid
        )
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        m = model.geom_dataid[g]
        verts = model.mesh_vert[model.mesh_vertadr[m] : model.mesh_vertadr[m] + model.mesh_vertnum[m]]
        faces = model.mesh_face[model.mesh_faceadr[m] : model.mesh_faceadr[m] + model.mesh_facenum[m]]
        # One vertex per face corner with the face's normal: a brick's edges stay sharp when shaded.
        corners = _rotate(quat, verts[faces.reshape(-1)].astype(float)) + pos
        tri = corners.reshape(-1, 3, 3)
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
        return rr.Mesh3D(
            vertex_positions=corners,
            triangle_indices=np.arange(len(corners)).reshape(-1, 3),
            vertex_normals=np.repeat(normal, 3, axis=0),
            albedo_factor=colour[0],
        )
    return None


def log_layout(rec: rr.RecordingStream, config: CellConfig, ws: Workspace) -> None:
    """The arms' bases, facing their way, and the manipulation spaces on the table."""
    overlays.log_bases(rec, config)
    z = 0.0005  # the spaces are grasp-plane slices; drawn on the table under the block
    only_l, only_r = ws.reach[0] & ~ws.reach[1], ws.reach[1] & ~ws.reach[0]
    for name, members, colour in (
        ("left_only", only_l, LEFT_COLOUR),
        ("right_only", only_r, RIGHT_COLOUR),
        ("mutual", ws.reach[0] & ws.reach[1], MUTUAL_COLOUR),
    ):
        pts = ws.points[members]
        rec.log(
            f"world/workspace/{name}",
            rr.Points3D(np.column_stack([pts, np.full(len(pts), z)]), colors=[_rgb(colour)], radii=0.3 * ws.spacing),
            static=True,
        )


def log_camera(rec: rr.RecordingStream, scene: CellScene, config: CellConfig) -> None:
    """The top camera's pose and its pinhole, as MuJoCo renders it."""
    model, cam = scene.model, scene.camera
    width, height = config.camera.width, config.camera.height
    focal = (height / 2) / math.tan(math.radians(model.cam_fovy[cam]) / 2)  # MuJoCo: fovy, square pixels
    rec.log(
        "world/camera",
        rr.Transform3D(translation=model.cam_pos[cam], quaternion=rr.Quaternion(xyzw=xyzw(model.cam_quat[cam]))),
        static=True,
    )
    rec.log(
        "world/camera",
        rr.Pinhole(
            focal_length=focal,
            width=width,
            height=height,
            camera_xyz=rr.ViewCoordinates.RUB,
            image_plane_distance=0.15,
        ),
        static=True,
    )
