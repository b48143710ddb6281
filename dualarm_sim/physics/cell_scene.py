"""The MuJoCo model of the cell, composed with `dm_control.mjcf` from the CellConfig.

`assets/al5a/al5a.xml` (one arm) and `assets/duplo/duplo.xml` (the block) hold
what is not cell geometry: masses, servo and contact models, default classes,
names. Every number that lives in `assets/cell.toml` is set here, at
composition, so the physics cell and the kinematic model cannot disagree:
link lengths and the base column from [arm], joint and gripper ranges, base
poses from [bases], the brick's mesh, mass and toothpick from [block], the
grasp site from [task], the top camera from [camera], the printed ArUco cards'
sides from [markers].

Frames and names: the world frame of docs/architecture.md, *Conventions* (table top at z = 0); each arm
is attached with the prefix `left/` or `right/` at its base pose; the block's
frame is the centre of its bottom face, prefix `block/`. The goal card (geom and
site `goal_card`) lies on the mocap body `goal`, whose frame is the card's centre
on the table, x the card's +x (`PhysicsCell.place_goal`); each gripper carries its
fiducial card, geom and site `<arm>/fiducial`.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import mujoco
import numpy as np
import trimesh
from dm_control import mjcf

from dualarm_sim.config import ARMS, ASSETS_DIR, JOINTS, ArmGeometry, CellConfig, ServoModel
from dualarm_sim.perception.markers import CARD_THICKNESS, GOAL_ID, GRIPPER_IDS, card_image, card_side
from dualarm_sim.task.duplo import STUD_DIAMETER, STUD_HEIGHT, WALL
from dualarm_sim.task.moves import park_pose

ARM_XML = ASSETS_DIR / "al5a" / "al5a.xml"
BLOCK_XML = ASSETS_DIR / "duplo" / "duplo.xml"

SITES = ("base", "shoulder", "elbow", "wrist", "grasp", "fiducial")

WOOD_DENSITY = 600.0  # kg/m^3, the toothpick
CARD_TEXEL_PX = 16  # texture pixels per marker cell: finer than the camera sees one (the nominal goal's: 7 px)
# Where the goal card waits while no task shows it: under the table's centre, hidden from a camera
# above it, and inside the cell's bounding box, so the compiled statistics (the renderer's clip
# planes) and every image without a goal stay as they were before the card existed.
GOAL_STOWED = (0.0, 0.0, -0.05)

# The solver the grasp needs (_set_options says why); scene.xml's header repeats them for a scene that composes
# the file, since MjSpec.attach keeps the parent's <option>, not the attached model's.
SOLVER_OPTIONS = {"integrator": "implicitfast", "cone": "elliptic", "impratio": 10, "noslip_iterations": 3}

# Contact bits: the arms touch the table, the block and each other, never themselves.
_WORLD_BIT = 1
_ARM_BITS = (2, 4)


def card_material(model: mjcf.RootElement, name: str, marker_id: int) -> mjcf.Element:
    """A material (and its texture, in memory) that shows card `marker_id` once on a box's +z face,
    the card's x along the box's +x, y along its +y (MuJoCo's 2d mapping, texrepeat 1 1)."""
    bgr = cv2.cvtColor(card_image(marker_id, CARD_TEXEL_PX), cv2.COLOR_RGB2BGR)  # cv2 writes BGR
    png = cv2.imencode(".png", bgr)[1].tobytes()
    texture = model.asset.add("texture", name=name, type="2d", file=mjcf.Asset(png, ".png"))
    # Matte paper: a little specular, like the table's.
    return model.asset.add("material", name=name, texture=texture, texrepeat=[1, 1], texuniform=False, specular=0.05)


def arm_model(
    arm: ArmGeometry, servo: ServoModel, fiducial_size: float, fiducial_id: int, rest: np.ndarray | None = None
) -> mjcf.RootElement:
    """One AL5A from al5a.xml, its cell.toml dimensions, ranges and servo strengths filled in, and its
    gripper's fiducial card (marker `fiducial_id`, black square `fiducial_size` m) on the servo's top.

    `rest`: the joint angles (JOINTS order) of the model's default state, qpos0 (None: every joint's zero)."""
    model = mjcf.from_path(str(ARM_XML))
    find = model.find
    gripper_servo = find("geom", "gripper_servo")
    top = gripper_servo.pos[2] + model.find("default", "servo").geom.size[2]
    half = card_side(fiducial_size) / 2
    find("geom", "fiducial").set_attributes(
        size=[half, half, CARD_THICKNESS / 2],
        pos=[*gripper_servo.pos[:2], top + CARD_THICKNESS / 2],
        material=card_material(model, "fiducial", fiducial_id),
    )
    find("site", "fiducial").pos = [*gripper_servo.pos[:2], top + CARD_THICKNESS]
    for joint, kp, torque in zip(JOINTS, servo.stiffness, servo.torque_limit, strict=True):
        find("actuator", joint).set_attributes(kp=kp, forcerange=[-torque, torque])
    find("default", "finger").position.forcerange = [-servo.gripper_force, servo.gripper_force]

    # Base column from the table to the turntable plate's underside.
    plate = find("geom", "turntable_plate")
    column_top = arm.shoulder_height + plate.pos[2] - plate.size[1]
    for name in ("base_housing", "base_column"):
        find("geom", name).fromto = [0, 0, 0, 0, 0, column_top]
        find("geom", name).size = [arm.base_radius]
    find("geom", "base_servo").pos = [0, 0, column_top - model.find("default", "servo").geom.size[2]]

    find("body", "turntable").pos = [0, 0, arm.shoulder_height]
    find("body", "humerus").pos = [arm.shoulder_offset, 0, 0]
    find("body", "forearm").pos = [arm.humerus, 0, 0]
    find("body", "hand").pos = [arm.forearm, 0, 0]
    find("body", "gripper").pos = [arm.wrist_to_grasp, 0, 0]

    def span(name: str, length: float) -> None:
        geom = find("geom", name)
        start = np.asarray(geom.fromto[:3])
        geom.fromto = [*start, start[0] + length, *start[1:]]

    for name in ("humerus_plate_l", "humerus_plate_r", "humerus_hull"):
        span(name, arm.humerus)
    for name in ("forearm_tube", "forearm_hull"):
        span(name, arm.forearm)
    # The kinematic feasibility check's capsules (kinematics.collision_free) are the collision hulls.
    for name in ("humerus_hull", "forearm_hull"):
        find("geom", name).size = [arm.link_radius]

    for joint in JOINTS:
        limits = getattr(arm.joint_limits, joint)
        find("joint", joint).range = limits
        find("actuator", joint).ctrlrange = limits
    if rest is not None:
        _hold_damping(model)
        _rest_at(model, rest)
    for finger in ("finger1", "finger2"):
        find("joint", finger).range = [0.0, arm.gripper_opening / 2]
    find("actuator", "gripper").ctrlrange = [0.0, arm.gripper_opening]
    return model


def _hold_damping(model: mjcf.RootElement) -> None:
    """Each servo's damping as `dampratio` gives it with the arm at every joint's zero, written as its `kv`:
    MuJoCo reads a dampratio at qpos0, so a model parked at qpos0 (`_rest_at`) keeps the servos the cell
    was identified with. The arm alone gives it: its joints' inertia is its own, whatever else is in the cell."""
    compiled = mujoco.MjModel.from_xml_string(model.to_xml_string(), model.get_assets())
    for actuator in model.find_all("actuator"):
        kv = -compiled.actuator(actuator.name).biasprm[2]  # biasprm = (0, -kp, -kv) for a position servo
        actuator.set_attributes(kv=kv, dampratio=None)


def _rest_at(model: mjcf.RootElement, rest: np.ndarray) -> None:
    """qpos0 at the joint angles `rest`, every angle meaning what it did: each joint's body is drawn turned
    by its angle about the joint's axis (at the body's origin) and the joint's `ref` says that pose is that
    angle, so MjData starts there and qpos q poses the arm as before."""
    hinge = model.find("default", "al5a").joint  # the arm's class: its joints' axis unless they name one
    for joint, angle in zip(JOINTS, rest, strict=True):
        element = model.find("joint", joint)
        axis = element.axis if element.axis is not None else hinge.axis
        half = angle / 2
        element.parent.quat = [math.cos(half), *(math.sin(half) * np.asarray(axis, float))]
        element.ref = angle


def _brick_mesh(config: CellConfig) -> trimesh.Trimesh:
    """The hollow 2x2 brick with its studs, frame at the centre of the bottom face.

    Built from touching, non-overlapping closed parts (walls, top, studs), so the
    volume integrals of the concatenation are exact.
    """
    sx, sy, sz = config.block.size
    wall_h = sz - WALL
    parts = [
        trimesh.creation.box([WALL, sy, wall_h], _at(+(sx - WALL) / 2, 0, wall_h / 2)),
        trimesh.creation.box([WALL, sy, wall_h], _at(-(sx - WALL) / 2, 0, wall_h / 2)),
        trimesh.creation.box([sx - 2 * WALL, WALL, wall_h], _at(0, +(sy - WALL) / 2, wall_h / 2)),
        trimesh.creation.box([sx - 2 * WALL, WALL, wall_h], _at(0, -(sy - WALL) / 2, wall_h / 2)),
        trimesh.creation.box([sx, sy, WALL], _at(0, 0, sz - WALL / 2)),
    ]
    for x, y in _stud_centres(config):
        parts.append(
            trimesh.creation.cylinder(
                STUD_DIAMETER / 2, STUD_HEIGHT, sections=32, transform=_at(x, y, sz + STUD_HEIGHT / 2)
            )
        )
    mesh = trimesh.util.concatenate(parts)
    assert isinstance(mesh, trimesh.Trimesh)  # of Trimesh parts
    return mesh


def _stud_centres(config: CellConfig) -> list[tuple[float, float]]:
    """The four studs on the DUPLO pitch (half the brick); the first, at +x +y, is the marker."""
    px, py = config.block.size[0] / 4, config.block.size[1] / 4
    return [(px, py), (px, -py), (-px, py), (-px, -py)]


def _at(x: float, y: float, z: float) -> np.ndarray:
    return trimesh.transformations.translation_matrix([x, y, z])


@dataclass(frozen=True)
class BlockInertia:
    """Mass properties of brick plus toothpick in the block frame (bottom-face centre)."""

    mass: float
    com: np.ndarray  # (3,)
    inertia: np.ndarray  # (3, 3) about the centre of mass
    brick_density: float  # kg/m^3 that gives the brick cell.toml's mass


def block_inertia(config: CellConfig) -> BlockInertia:
    """The brick at the density that gives [block] mass, plus a wooden toothpick (trimesh integrals)."""
    brick = _brick_mesh(config)
    density = config.block.mass / brick.volume
    brick.density = density
    pick = _toothpick_mesh(config)
    pick.density = WOOD_DENSITY
    mass = brick.mass + pick.mass
    com = (brick.mass * brick.center_mass + pick.mass * pick.center_mass) / mass
    inertia = np.zeros((3, 3))
    for part in (brick, pick):
        d = part.center_mass - com
        inertia += part.moment_inertia + part.mass * (d @ d * np.eye(3) - np.outer(d, d))
    return BlockInertia(mass=mass, com=com, inertia=inertia, brick_density=density)


def _toothpick_mesh(config: CellConfig) -> trimesh.Trimesh:
    b = config.block
    return trimesh.creation.cylinder(
        b.toothpick_diameter / 2,
        b.toothpick_length,
        sections=24,
        transform=_at(0, 0, b.size[2] + b.toothpick_length / 2),
    )


def block_model(config: CellConfig) -> mjcf.RootElement:
    """The DUPLO brick and toothpick from duplo.xml, mesh and mass properties from [block].

    The returned model has no joint and no inertial: `build_cell` attaches it to a
    frame carrying both, since MuJoCo allows a free joint on a top-level body only.
    """
    b = config.block
    model = mjcf.from_path(str(BLOCK_XML))
    brick = _brick_mesh(config)
    stl = io.BytesIO()
    brick.export(stl, file_type="stl")
    mesh = model.asset.add("mesh", name="brick", file=mjcf.Asset(stl.getvalue(), ".stl"))
    model.worldbody.add("geom", name="brick", dclass="brick", mesh=mesh)
    x, y = _stud_centres(config)[0]
    # A cap 0.2 mm proud of the stud, so the renderer shows it instead of the stud.
    model.worldbody.add(
        "geom",
        name="marker",
        dclass="marker",
        size=[STUD_DIAMETER / 2 + 2e-4, STUD_HEIGHT / 2 + 1e-4],
        pos=[x, y, b.size[2] + STUD_HEIGHT / 2],
    )
    model.worldbody.add("site", name="marker", dclass="block", pos=[x, y, b.size[2] + STUD_HEIGHT])
    pick = model.find("geom", "toothpick")
    pick.size = [b.toothpick_diameter / 2]
    pick.fromto = [0, 0, b.size[2], 0, 0, b.size[2] + b.toothpick_length]
    model.find("site", "toothpick_grasp").pos = [0, 0, config.task.grasp_height]
    return model


def build_cell(config: CellConfig, timestep: float | None = None) -> mjcf.RootElement:
    """The whole cell as one MJCF model: table, lights, top camera, both arms and the free block."""
    root = mjcf.RootElement(model="dualarm_cell")
    _set_options(root, config, timestep)
    _add_room(root)
    _add_goal_card(root, config)
    _add_arms(root, config)
    _add_block(root, config)
    cam = config.camera
    # Looking straight down (a MuJoCo camera looks along its -z): image right = world +x, image up = +y.
    # MuJoCo takes the vertical fov and square pixels, so a width x height image spans
    # 2 atan(tan(fovy/2) width/height) across: 54.2 deg for 640 x 480 at 42 deg. The D435's
    # 69 x 42 deg is its 16:9 field (tan 34.5 / tan 21 = 1.79); a 4:3 mode that crops the
    # sensor's sides sees the same 54 deg across, which is why cell.toml gives fovy alone.
    root.worldbody.add("camera", name="top", pos=cam.position, fovy=math.degrees(cam.fovy))
    return root


def _set_options(root: mjcf.RootElement, config: CellConfig, timestep: float | None) -> None:
    """The compiler's units, the solver and its friction model, and the headlight."""
    root.compiler.angle = "radian"
    # Elliptic cones with a high impratio and noslip iterations make the friction of a
    # two-pad grasp nearly hard: without them the held toothpick creeps down the pads.
    root.option.timestep = config.physics.timestep if timestep is None else timestep
    root.option.set_attributes(**SOLVER_OPTIONS)

    root.visual.headlight.ambient = [0.35, 0.35, 0.35]
    root.visual.headlight.diffuse = [0.4, 0.4, 0.4]


def _add_room(root: mjcf.RootElement) -> None:
    """The sky, the top light and the table."""
    root.asset.add(
        "texture",
        name="skybox",
        type="skybox",
        builtin="gradient",
        rgb1=[0.85, 0.88, 0.92],
        rgb2=[0.4, 0.45, 0.5],
        width=64,
        height=64,
    )
    table = root.asset.add("material", name="table", rgba=[0.82, 0.8, 0.76, 1], specular=0.05)
    root.worldbody.add(
        "light",
        name="top_light",
        pos=[0, 0, 1.5],
        dir=[0, 0, -1],
        directional=True,
        diffuse=[0.6, 0.6, 0.6],
        castshadow=False,
    )
    # The table top is the plane z = 0 (collisions treat a plane as unbounded; size is for drawing).
    root.worldbody.add(
        "geom",
        name="table",
        type="plane",
        size=[0.45, 0.3, 0.01],
        material=table,
        contype=_WORLD_BIT,
        conaffinity=_WORLD_BIT | _ARM_BITS[0] | _ARM_BITS[1],
    )


def _add_goal_card(root: mjcf.RootElement, config: CellConfig) -> None:
    """The goal card, stowed under the table until a task lays it."""
    side = card_side(config.markers.goal_size)
    # A mocap body: the task lays the card where it wants it (PhysicsCell.place_goal); its geom's white
    # rgba multiplies the texture, as the arms' class `card` does, so a randomized tint shows on it.
    goal = root.worldbody.add("body", name="goal", mocap=True, pos=GOAL_STOWED)
    goal.add(
        "geom",
        name="goal_card",
        type="box",
        size=[side / 2, side / 2, CARD_THICKNESS / 2],
        pos=[0, 0, CARD_THICKNESS / 2],
        material=card_material(root, "goal_card", GOAL_ID),
        rgba=[1, 1, 1, 1],
        group=2,
        contype=0,
        conaffinity=0,
        density=0,
    )
    goal.add("site", name="goal_card", pos=[0, 0, CARD_THICKNESS], group=4, size=[0.003])


def _add_arms(root: mjcf.RootElement, config: CellConfig) -> None:
    """Both arms on their mounts, each colliding with the world and the other arm, not with itself."""
    for index, name in enumerate(ARMS):
        # qpos0 parked: a model's default state out of collision (at every joint's zero the arms reach into
        # each other), the state MuJoCo computes the servos' damping and the constraint weights at.
        rest = park_pose(config, index)
        arm = arm_model(config.arm, config.physics.servo, config.markers.gripper_size, GRIPPER_IDS[index], rest)
        arm.model = name
        own, other = _ARM_BITS[index], _ARM_BITS[1 - index]
        for dclass in ("collision", "finger"):
            geom = arm.find("default", dclass).geom
            geom.contype, geom.conaffinity = own, _WORLD_BIT | other
        pose = config.bases[index]
        mount = root.worldbody.add("site", name=f"{name}_mount", pos=[pose.x, pose.y, 0], euler=[0, 0, pose.yaw])
        mount.attach(arm)


def _add_block(root: mjcf.RootElement, config: CellConfig) -> None:
    """The free block, its inertia the brick's and the toothpick's together (`block_inertia`)."""
    block = block_model(config)
    frame = root.worldbody.attach(block)
    frame.add("freejoint", name="block")
    inertia = block_inertia(config)
    i = inertia.inertia
    frame.add(
        "inertial",
        pos=inertia.com,
        mass=inertia.mass,
        fullinertia=[i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]],
    )


@dataclass(frozen=True, eq=False)
class CellScene:
    """The compiled cell and the indices code needs; arm rows follow `config.ARMS` (left, right)."""

    model: mujoco.MjModel
    joint_qpos: np.ndarray  # (2, 5) qpos address of base, shoulder, elbow, wrist_pitch, wrist_roll
    joint_dof: np.ndarray  # (2, 5) qvel / qfrc address of the same joints
    joint_actuators: np.ndarray  # (2, 5) actuator id of each joint's servo
    gripper_actuator: np.ndarray  # (2,) actuator id; ctrl is the finger gap in metres
    finger_qpos: np.ndarray  # (2, 2) qpos address of finger1, finger2 (each half the gap)
    finger_geoms: np.ndarray  # (2, 2) geom id of the two pads
    sites: dict[str, int]  # "left/grasp", ..., "block/block", "block/toothpick_grasp", "block/marker", "goal_card"
    camera: int  # the top camera
    block_body: int
    block_qpos: int  # first of the free joint's 7: x y z, then the quaternion w x y z
    block_dof: int  # first of its 6 velocities
    block_geom: int  # the brick's mesh
    toothpick_geom: int
    goal_body: int  # the goal card's mocap body; its model pos is where the card is stowed (GOAL_STOWED)
    goal_mocap: int  # its row in data.mocap_pos / mocap_quat
    goal_geom: int  # the goal card
    fiducial_geoms: np.ndarray  # (2,) each gripper's fiducial card

    def site(self, arm: int, name: str) -> int:
        return self.sites[f"{ARMS[arm]}/{name}"]


def compile_cell(config: CellConfig, timestep: float | None = None) -> CellScene:
    """Compile `build_cell(config)` and look up the ids once."""
    root = build_cell(config, timestep)
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())

    def ids(kind: mujoco.mjtObj, names: Iterable[str]) -> np.ndarray:
        return np.array([[mujoco.mj_name2id(model, kind, f"{arm}/{n}") for n in names] for arm in ARMS])

    joints = ids(mujoco.mjtObj.mjOBJ_JOINT, JOINTS)
    fingers = ids(mujoco.mjtObj.mjOBJ_JOINT, ("finger1", "finger2"))
    site_names = [f"{arm}/{s}" for arm in ARMS for s in SITES] + [
        f"block/{s}" for s in ("block", "toothpick_grasp", "marker")
    ]
    site_names.append("goal_card")
    free = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "block/block")
    goal = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "goal")
    cell = CellScene(
        model=model,
        joint_qpos=model.jnt_qposadr[joints],
        joint_dof=model.jnt_dofadr[joints],
        joint_actuators=ids(mujoco.mjtObj.mjOBJ_ACTUATOR, JOINTS),
        gripper_actuator=ids(mujoco.mjtObj.mjOBJ_ACTUATOR, ("gripper",))[:, 0],
        finger_qpos=model.jnt_qposadr[fingers],
        finger_geoms=ids(mujoco.mjtObj.mjOBJ_GEOM, ("finger1_pad", "finger2_pad")),
        sites={n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in site_names},
        camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top"),
        block_body=int(model.jnt_bodyid[free]),
        block_qpos=int(model.jnt_qposadr[free]),
        block_dof=int(model.jnt_dofadr[free]),
        block_geom=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "block/brick"),
        toothpick_geom=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "block/toothpick"),
        goal_body=goal,
        goal_mocap=int(model.body_mocapid[goal]),
        goal_geom=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "goal_card"),
        fiducial_geoms=ids(mujoco.mjtObj.mjOBJ_GEOM, ("fiducial",))[:, 0],
    )
    missing = [k for k, v in cell.sites.items() if v < 0]
    assert not missing and (joints >= 0).all(), f"names missing from the MJCF parts: {missing}"
    return cell
