"""The MuJoCo cell: composed from cell.toml, agreeing with the kinematic model, and holding the block by contact."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import mujoco
import numpy as np
import pytest

from dualarm_sim.config import ARMS, load_config
from dualarm_sim.physics.cell_scene import block_inertia, compile_cell
from dualarm_sim.task.kinematics import Arm, base_yaw, forward, grasp_feasible, inverse, wrap

pytestmark = pytest.mark.physics

GRAVITY = 9.81
PARKED = np.radians([0, 90, -90, 0, 0])  # an arm out of the way: forearm level, high above the table


@pytest.fixture(scope="module")
def cell_model(cell):
    return compile_cell(cell)


def _axes(data, site: int) -> np.ndarray:
    """The site's frame axes as columns (x, y, z) in the world."""
    return data.site_xmat[site].reshape(3, 3)


def _yaw(quat) -> float:
    w, x, y, z = quat
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _random_q(arm: Arm, rng, n: int) -> np.ndarray:
    return rng.uniform(arm.limits[:, 0], arm.limits[:, 1], size=(n, 5))


def _kinematics_error(model: mujoco.MjModel, cell_model, arm: Arm, index: int, qs) -> tuple[float, float]:
    """Largest site-position error (m) and gripper-axis angle error (rad) of MuJoCo against kinematics.forward."""
    data = mujoco.MjData(model)
    expect = forward(arm, qs)
    worst_pos = worst_angle = 0.0
    for k, q in enumerate(qs):
        data.qpos[cell_model.joint_qpos[index]] = q
        mujoco.mj_kinematics(model, data)
        for name in ("shoulder", "elbow", "wrist", "grasp"):
            got = data.site_xpos[cell_model.site(index, name)]
            worst_pos = max(worst_pos, float(np.linalg.norm(got - expect[name][k])))
        axis = expect["grasp"][k] - expect["wrist"][k]
        axis /= np.linalg.norm(axis)
        cos = np.clip(_axes(data, cell_model.site(index, "grasp"))[:, 0] @ axis, -1.0, 1.0)
        worst_angle = max(worst_angle, math.acos(cos))
    return worst_pos, worst_angle


def test_cell_compiles_from_cell_toml_with_both_arms_the_block_and_the_top_camera(cell, cell_model):
    m = cell_model.model
    assert m.nu == 2 * 6 and m.nq == 2 * 7 + 7  # 5 joints + 2 fingers per arm, a free block
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and m.opt.impratio == 10 and m.opt.noslip_iterations == 3
    for index in range(2):
        for j, joint in enumerate(("base", "shoulder", "elbow", "wrist_pitch", "wrist_roll")):
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{ARMS[index]}/{joint}")
            assert tuple(m.jnt_range[jid]) == pytest.approx(getattr(cell.arm.joint_limits, joint))
            assert tuple(m.actuator_ctrlrange[cell_model.joint_actuators[index, j]]) == pytest.approx(
                getattr(cell.arm.joint_limits, joint)
            )
        assert m.actuator_ctrlrange[cell_model.gripper_actuator[index], 1] == pytest.approx(cell.arm.gripper_opening)
    assert m.cam_fovy[cell_model.camera] == pytest.approx(math.degrees(cell.camera.fovy))
    assert m.cam_pos[cell_model.camera] == pytest.approx(cell.camera.position)
    # Only the joint coupling of each gripper's two fingers: nothing welds the block to a hand.
    assert list(m.eq_type) == [mujoco.mjtEq.mjEQ_JOINT] * 2
    arm_mass = sum(m.body_mass[b] for b in range(m.nbody) if m.body(b).name.startswith("left/"))
    assert 0.35 < arm_mass < 0.5  # kg, an AL5A with six servos


def test_block_mass_properties_are_the_meshes_at_the_cells_mass(cell, cell_model):
    m, props = cell_model.model, block_inertia(cell)
    toothpick = props.mass - cell.block.mass
    assert 0 < toothpick < 0.02 * cell.block.mass  # a small wooden stick added to the brick's mass
    assert m.body_mass[cell_model.block_body] == pytest.approx(props.mass, rel=1e-9)
    assert m.body_ipos[cell_model.block_body] == pytest.approx(props.com, abs=1e-9)
    assert np.sort(m.body_inertia[cell_model.block_body]) == pytest.approx(np.sort(np.linalg.eigvalsh(props.inertia)))
    # A hollow ABS brick: the density that gives 7 g is that of ABS (about 1040-1200 kg/m^3).
    assert 900 < props.brick_density < 1300
    # Hollow with the mass in the top and the studs: the centre of mass lies above half the height.
    assert cell.block.size[2] / 2 < props.com[2] < cell.block.size[2]


def test_mujoco_forward_kinematics_matches_the_kinematic_model(cell, cell_model):
    rng = np.random.default_rng(0)
    for index in range(2):
        arm = Arm.from_config(cell, index)
        pos, angle = _kinematics_error(cell_model.model, cell_model, arm, index, _random_q(arm, rng, 100))
        assert pos < 0.5e-3 and angle < math.radians(0.2)


def test_a_cell_with_another_humerus_disagrees_with_the_nominal_kinematics(cell, cell_file):
    """The check above has teeth: the composition follows the file, and 5 mm of humerus shows."""
    longer = load_config(cell_file(humerus="humerus = 0.100"))
    other = compile_cell(longer)
    qs = _random_q(Arm.from_config(cell, 0), np.random.default_rng(1), 20)
    against_nominal, _ = _kinematics_error(other.model, other, Arm.from_config(cell, 0), 0, qs)
    against_own, _ = _kinematics_error(other.model, other, Arm.from_config(longer, 0), 0, qs)
    assert against_nominal > 2e-3 and against_own < 0.5e-3


def test_level_gripper_yaw_is_the_azimuth_seen_from_the_base(cell, cell_model):
    """At IK poses the grasp site's yaw is phi_b(p), its closing line horizontal and its z up."""
    data = mujoco.MjData(cell_model.model)
    rng = np.random.default_rng(2)
    for index in range(2):
        arm = Arm.from_config(cell, index)
        points = np.column_stack(
            [rng.uniform(-0.25, 0.25, 200), rng.uniform(-0.25, 0.25, 200), np.full(200, cell.task.grasp_height)]
        )
        points = points[grasp_feasible(cell, index, points)][:30]
        assert len(points) == 30
        for p, q in zip(points, inverse(arm, points).q, strict=True):
            data.qpos[cell_model.joint_qpos[index]] = q
            mujoco.mj_kinematics(cell_model.model, data)
            axes = _axes(data, cell_model.site(index, "grasp"))
            yaw = math.atan2(axes[1, 0], axes[0, 0])
            assert abs(wrap(yaw - base_yaw(arm.base_xy, p))) < math.radians(0.2)
            assert abs(axes[2, 0]) < 1e-9 and abs(axes[2, 1]) < 1e-9  # level: x and y horizontal
            assert data.site_xpos[cell_model.site(index, "grasp")] == pytest.approx(p, abs=0.5e-3)


# -- the contact grasp ----------------------------------------------------------------------------


@dataclass(frozen=True)
class GraspRun:
    """What a grasp, a 30 mm lift and a 60 deg base turn did to the block."""

    lift: float  # rise of the block during the lift, m
    block_turn: float  # block yaw change during the base turn, rad
    base_turn: float  # the base joint's own turn, rad
    final_height: float  # the block's bottom above the table at the end, m
    pad_contacts: int  # contacts between the finger pads and the toothpick while held
    other_contacts: int  # contacts of the block with anything but the pads (table, palm, ...)


def _grasp_lift_turn(
    config, cell_model, friction_scale: float = 1.0, lift: float = 0.030, turn: float = math.radians(60)
) -> GraspRun:
    """Drive the left arm by its position actuators only: settle open, close on the toothpick, lift, turn."""
    model = copy.deepcopy(cell_model.model)
    for geom in (*cell_model.finger_geoms[0], cell_model.toothpick_geom):
        model.geom_friction[geom, 0] *= friction_scale  # the pair's friction is the larger of the two
    data = mujoco.MjData(model)
    arm = Arm.from_config(config, 0)
    pose = config.bases.left
    start = np.array([pose.x + 0.15 * math.cos(pose.yaw), pose.y + 0.15 * math.sin(pose.yaw), config.task.grasp_height])
    above = start + [0, 0, lift]
    assert grasp_feasible(config, 0, np.stack([start, above])).all()
    q_start, q_above = inverse(arm, start).q, inverse(arm, above).q
    act, gripper = cell_model.joint_actuators, cell_model.gripper_actuator

    data.qpos[cell_model.joint_qpos[0]] = data.ctrl[act[0]] = q_start
    data.qpos[cell_model.joint_qpos[1]] = data.ctrl[act[1]] = PARKED
    data.qpos[cell_model.finger_qpos] = config.arm.gripper_opening / 2
    data.ctrl[gripper] = config.arm.gripper_opening
    block = slice(cell_model.block_qpos, cell_model.block_qpos + 7)
    data.qpos[block] = [0.1, 0.1, 0, 1, 0, 0, 0]  # out of the way while the arm settles under gravity

    def run(seconds: float, targets=None) -> None:
        n = round(seconds / model.opt.timestep)
        for k in range(n):
            if targets is not None:
                s = (k + 1) / n
                data.ctrl[act[0]] = targets(s * s * (3 - 2 * s))  # smoothstep: no jerk at either end
            mujoco.mj_step(model, data)

    run(0.3)
    # The toothpick between the open fingers where the sagging arm really holds them, the block on the table.
    grasp = data.site_xpos[cell_model.site(0, "grasp")]
    axes = _axes(data, cell_model.site(0, "grasp"))
    yaw = math.atan2(axes[1, 0], axes[0, 0]) + 0.3  # any yaw: the block need not line up with the hand
    data.qpos[block] = [grasp[0], grasp[1], 0, math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
    data.qvel[cell_model.block_dof : cell_model.block_dof + 6] = 0
    run(0.1)
    data.ctrl[gripper[0]] = 0.0
    run(0.5)
    z0 = data.qpos[block][2]
    run(0.6, lambda s: q_start + s * (q_above - q_start))
    run(0.3)
    z_lifted, yaw0, base0 = data.qpos[block][2], _yaw(data.qpos[block][3:]), data.qpos[cell_model.joint_qpos[0, 0]]
    run(1.0, lambda s: q_above + s * turn * np.eye(5)[0])
    run(0.5)
    pads = {int(g) for g in cell_model.finger_geoms[0]}
    pairs = [{int(c.geom1), int(c.geom2)} for c in data.contact[: data.ncon]]
    on_block = [p for p in pairs if p & {cell_model.toothpick_geom, cell_model.block_geom}]
    held = [p for p in on_block if p & pads and cell_model.toothpick_geom in p]
    return GraspRun(
        lift=float(z_lifted - z0),
        block_turn=float(wrap(_yaw(data.qpos[block][3:]) - yaw0)),
        base_turn=float(data.qpos[cell_model.joint_qpos[0, 0]] - base0),
        final_height=float(data.qpos[block][2]),
        pad_contacts=len(held),
        other_contacts=len(on_block) - len(held),
    )


def test_contact_grasp_lifts_the_block_and_turns_it_with_the_base(cell, cell_model):
    run = _grasp_lift_turn(cell, cell_model)
    assert run.lift > 0.025  # 30 mm commanded; the servos sag a little under the load
    assert run.final_height > 0.025
    assert abs(run.block_turn - run.base_turn) < math.radians(1.0)
    assert abs(run.block_turn - math.radians(60)) < math.radians(1.0)
    assert run.pad_contacts >= 2 and run.other_contacts == 0  # held by the pads' friction alone


def test_block_slips_out_of_the_fingers_below_the_coulomb_limit_and_holds_above_it(cell, cell_model):
    """Two pads squeezing with force F hold weight m g only if 2 mu F > m g: the grasp is friction, not glue."""
    m = cell_model.model
    squeeze = m.actuator_forcerange[cell_model.gripper_actuator[0], 1]
    weight = m.body_mass[cell_model.block_body] * GRAVITY
    mu_limit = weight / (2 * squeeze)  # 0.0087 for 4 N on a 7 g block
    pair_mu = m.geom_friction[cell_model.toothpick_geom, 0]
    slipped = _grasp_lift_turn(cell, cell_model, friction_scale=0.5 * mu_limit / pair_mu)
    assert slipped.final_height < 0.002  # back on the table
    assert abs(slipped.block_turn) < math.radians(5) and slipped.pad_contacts == 0
    held = _grasp_lift_turn(cell, cell_model, friction_scale=2.0 * mu_limit / pair_mu)
    assert held.final_height > 0.025 and abs(held.block_turn - held.base_turn) < math.radians(1.0)


def test_block_rests_flat_on_the_table(cell_model):
    data = mujoco.MjData(cell_model.model)
    for index in range(2):
        data.qpos[cell_model.joint_qpos[index]] = data.ctrl[cell_model.joint_actuators[index]] = PARKED
    block = slice(cell_model.block_qpos, cell_model.block_qpos + 7)
    data.qpos[block] = [0.0, 0.12, 0.01, 1, 0, 0, 0]  # dropped from 10 mm, clear of both arms
    for _ in range(round(0.5 / cell_model.model.opt.timestep)):
        mujoco.mj_step(cell_model.model, data)
    assert abs(data.qpos[block][2]) < 0.5e-3
    assert data.xmat[cell_model.block_body][8] > math.cos(math.radians(0.5))
