"""One cell interface, two backends: the MuJoCo cell and the real one (here on the virtual SSC-32 and camera)
pass the same test body; a virtual cell is any true cell, drawn from a preset or given as a file."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math

import numpy as np
import pytest

from dualarm_sim import cli
from dualarm_sim.cell.interface import Cell, Guide
from dualarm_sim.perception.eye import Eye
from dualarm_sim.physics.sensing import senses_for
from dualarm_sim.physics.simulation import PhysicsCell
from dualarm_sim.task import moves
from dualarm_sim.task.kinematics import wrap
from hardware.deploy.log import DeployLog
from hardware.deploy.rig import VirtualRig
from hardware.deploy.settings import _true_cell
from hardware.real_cell import CameraSenses, RealCell
from hardware.servo_arms import ServoArms

pytestmark = [pytest.mark.physics, pytest.mark.render]

PICK, PLACE = np.array([-0.06, 0.08]), np.array([0.0, 0.05])
TIME_SCALE = 8.0  # simulated seconds per second, as the other deploy tests run: a loaded machine keeps up


@contextlib.contextmanager
def _physics(cell, tmp_path):
    physics = PhysicsCell(cell)
    physics.senses = senses_for("rendered", physics, cell, None, 0)
    physics.reset(PICK, 0.3)
    yield physics
    physics.senses.close()


@contextlib.contextmanager
def _real(cell, tmp_path):
    """The real backend, unmodified, on the virtual cell's pty and rendered camera."""
    with VirtualRig(cell, time_scale=TIME_SCALE) as rig:
        log = DeployLog(tmp_path / "cell.jsonl")
        real = RealCell(
            ServoArms(cell, rig.port), CameraSenses(Eye(rig.camera, cell), log, hand=rig), log, rig.pause, hand=rig
        )
        real.start()
        real.place_block(PICK, 0.3)
        yield real
        real.finish()
        log.close()


@pytest.mark.parametrize("backend", [_physics, _real], ids=["mujoco", "real-on-virtual"])
def test_both_backends_move_the_block_guide_calibrate_and_see_alike(cell, tmp_path, backend):
    with backend(cell, tmp_path) as c:
        assert isinstance(c, Cell) and c.senses is not None
        c.place_goal(PLACE, 0.5)
        goal = c.senses.goal()
        assert goal is not None and np.linalg.norm(goal[0] - PLACE) < 2e-3
        seen = c.senses.block()
        assert seen is not None and np.linalg.norm(seen[0] - PICK) < 2e-3
        move = c.pick_and_place(0, seen[0], PLACE)  # open loop
        after = c.senses.block()
        assert move.looks == 0 and after is not None and np.linalg.norm(after[0] - PLACE) < 3e-3
        c.guide = Guide()
        c.pick_and_place(0, after[0], PICK)  # guided: it looks, and corrects what it sees off
        assert np.linalg.norm(c.senses.block()[0] - PICK) < 3e-3
        c.guide = None
        models = c.calibrate_hand_eye(3, np.random.default_rng(0))
        assert c.hand_eye is models and len(models) == 2
        # A nominal cell: the fit finds (almost) nothing to correct.
        for m in models:
            assert np.abs(m.shift).max() < 2e-3 and np.degrees(np.abs(m.joints)).max() < 1.0
        clear = moves.heights(cell)[2]
        c.hold(0, moves.grasp_pose(cell, 0, PLACE, clear), "held over the place point")
        c.still(0.2, "sighting")
        sighting = c.senses.gripper(0)  # the fiducial's reading of the grasp point, held still
        assert sighting is not None
        gripper, yaw = sighting
        assert np.linalg.norm(gripper[:2] - PLACE) < 2e-3
        # The card's yaw as read is about the arm's azimuth at the place point (the gripper points along it; a
        # sagging card, seen off the camera's axis, reads a degree or two off it).
        base = cell.bases[0]
        assert abs(math.degrees(wrap(yaw - math.atan2(PLACE[1] - base.y, PLACE[0] - base.x)))) < 3.0
        assert -6e-3 < gripper[2] - clear < 0.0  # the arm sags under its weight, a few millimetres
        c.park()


def test_the_simulated_cell_gives_each_segment_the_time_the_controller_gives_it(cell, tmp_path):
    """The SSC-32 controller sends a segment, waits out its move time T, then the segment's hold, then
    moves.SETTLE for the servos to catch up (hardware.real_cell): the MuJoCo backend waits the same, so the
    fingers have opened and the block settled as far before the arm lifts as on the cell it predicts. The
    controller's own account, from its log's T, against the simulated time of the same move."""
    with _real(cell, tmp_path) as real:
        real.pick_and_place(0, PICK, PLACE)
    records = [json.loads(line) for line in (tmp_path / "cell.jsonl").read_text().splitlines()]
    segments = moves.pick_and_place(cell, 0, PICK, PLACE)
    sent = [r for r in records if r["event"] == "command" and r["kind"] == "move"][: len(segments)]  # then parked
    assert [r["segment"] for r in sent] == [s.name for s in segments]
    controller = sum(1e-3 * r["time_ms"] + s.hold + moves.SETTLE for r, s in zip(sent, segments, strict=True))

    physics = PhysicsCell(cell)
    physics.reset(PICK, 0.3)
    start = physics.time
    physics.pick_and_place(0, PICK, PLACE)
    segments_time = physics.time - start - cell.physics.settle_time  # then the block is left to settle, and seen
    assert abs(segments_time - controller) < 0.05, (segments_time, controller)


def _off_by_three_degrees(cell, path):
    """A copy of the cell file whose base, shoulder and elbow servos are 3 deg off their calibration (the
    controller, believing cell.toml, does not know)."""
    text = open(cell.source).read()
    table = "[physics.servo.calibration_offset_deg]"
    head, tail = text.split(table)
    rest = tail.split("\n[", 1)[1]
    path.write_text(f"{head}{table}\nleft = [3.0, 3.0, 3.0, 0.0, 0.0]\nright = [3.0, 3.0, 3.0, 0.0, 0.0]\n\n[{rest}")
    return path


def _deploy(capsys, *flags):
    code = cli.main(
        [
            "deploy",
            "--policy",
            "planner",
            "--virtual",
            "--episodes",
            "1",
            "--seed",
            "0",
            "--json",
            "--time-scale",
            str(TIME_SCALE),
            *flags,
        ]
    )
    assert code == 0
    return json.loads(capsys.readouterr().out)


def test_a_virtual_cell_three_degrees_off_defeats_the_open_loop_and_the_camera_guided_deploy_succeeds(
    cell, tmp_path, capsys
):
    off = str(_off_by_three_degrees(cell, tmp_path / "off.toml"))
    log = str(tmp_path / "d.jsonl")
    open_loop = _deploy(capsys, "--virtual-cell", off, "--log", log)
    guided = _deploy(capsys, "--virtual-cell", off, "--log", log, "--closed-loop")
    calibrated = _deploy(capsys, "--virtual-cell", off, "--log", log, "--self-calibrate", "6")
    assert open_loop["success_rate"] == 0.0
    assert guided["success_rate"] == 1.0 and guided["results"][0]["final_position_error_mm"] < 5.0
    assert calibrated["success_rate"] == 1.0


def test_the_virtual_cell_is_the_drawn_variation_and_the_same_seed_draws_the_same_cell(cell):
    drawn, again, other = _true_cell("wide", 7), _true_cell("wide", 7), _true_cell("wide", 8)
    assert drawn == again and drawn != other
    with VirtualRig(cell, truth=drawn) as rig:
        truth = rig.physics.truth
        assert rig.differs and rig.physics.config is cell  # the controller still believes cell.toml
        offsets = np.concatenate(
            [truth.physics.servo.calibration_offset.left, truth.physics.servo.calibration_offset.right]
        )
        assert np.allclose(np.degrees(offsets), drawn["servo.calibration_offset_deg"])
        moved = np.array([truth.bases[0].x - cell.bases[0].x, truth.bases[0].y - cell.bases[0].y])
        assert np.allclose(1e3 * moved, drawn["geometry.base_offset_mm"][:2], atol=1e-9)
        assert not np.allclose(truth.camera.position, cell.camera.position)  # the camera hangs elsewhere too
    with VirtualRig(cell, truth=dataclasses.replace(cell)) as same_file:
        assert same_file.differs  # a file given is its own cell: its camera is calibrated first


def test_a_virtual_cell_drawn_around_its_true_cell_file_stays_when_the_controllers_file_changes(cell, tmp_path):
    from dualarm_sim.config import load_config
    from hardware.deploy.settings import DeploySettings

    text = open(cell.source).read()
    believed = tmp_path / "identified.toml"
    believed.write_text(text.replace("humerus = 0.095 ", "humerus = 0.0962").replace("x = -0.21\n", "x = -0.2085\n"))
    other = load_config(believed)
    assert other.arm.humerus != cell.arm.humerus and other.bases[0].x != cell.bases[0].x
    drawn = _true_cell("wide", 3)
    with VirtualRig(cell, truth=drawn) as around_nominal, VirtualRig(other, truth=drawn, true_base=cell) as kept:
        assert kept.physics.truth == around_nominal.physics.truth  # the same cell, whatever the controller believes
        assert kept.physics.config is other
    with VirtualRig(other, truth=drawn) as moved:  # without --true-cell the truth follows the controller's file
        assert moved.physics.truth.arm.humerus - kept.physics.truth.arm.humerus == pytest.approx(0.0012)
    settings = DeploySettings(virtual=True, preset="wide", seed=3, true_cell=cell)
    assert settings.truth() == drawn and settings.true_cell is cell
    with pytest.raises(Exception, match="--true-cell"):
        DeploySettings(virtual=True, virtual_cell=cell, true_cell=cell)
