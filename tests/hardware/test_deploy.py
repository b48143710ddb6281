"""The deploy loop end to end on the virtual cell: the real driver on a pty, the rendered camera, vision, the
policy and the moves; and every fault the virtual cell can inject stops it with a clear error, a complete log
and (where the port still works) the arms parked."""

from __future__ import annotations

import io
import json
import math
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from rrd_file import Rrd

from dualarm_sim import cli
from dualarm_sim.config import ARMS
from dualarm_sim.envs.core import PolicyTerms
from dualarm_sim.task import moves
from dualarm_sim.task.planner import PlannerPolicy
from hardware import real_cell
from hardware.deploy.log import DeployLog
from hardware.deploy.rig import VirtualRig, visible_tasks
from hardware.deploy.run import run_deploy
from hardware.deploy.session import session
from hardware.deploy.settings import DeployError, DeployInterrupted, DeploySettings, Loop

pytestmark = [pytest.mark.physics, pytest.mark.render]

TIME_SCALE = 8.0  # simulated seconds per second: the virtual cell runs ahead of the wall clock
VIRTUAL = DeploySettings(virtual=True, time_scale=TIME_SCALE, seed=0)


def _pulses(record: dict) -> list[tuple[int, str]]:
    """(channel, pulse) of a logged group move's command: "#<channel>P<pulse>..." as the SSC-32 reads it."""
    return [(int(ch), p) for ch, p in re.findall(r"#(\d+)P(\d+)", record["command"])]


def _records(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _sent_moves(ssc32) -> list[str]:
    """The group moves the virtual controller received, as text."""
    return [line.decode() for line in ssc32.lines if line.startswith(b"#")]


@pytest.fixture
def captured_rigs(monkeypatch):
    """The virtual rigs the CLI makes, with what their controller received before it was closed."""
    rigs = []
    close = VirtualRig.close

    def keep(rig):
        rigs.append((rig, _sent_moves(rig.ssc32)))
        close(rig)

    monkeypatch.setattr(VirtualRig, "close", keep)
    return rigs


def test_a_virtual_deploy_of_the_planner_through_the_pty_reaches_both_goals(tmp_path, capsys, captured_rigs, cell):
    log = tmp_path / "deploy.jsonl"
    code = cli.main(
        [
            "deploy",
            "--policy",
            "planner",
            "--virtual",
            "--episodes",
            "2",
            "--seed",
            "0",
            "--json",
            "--log",
            str(log),
            "--time-scale",
            str(TIME_SCALE),
            "--record",
            str(tmp_path / "deploy.rrd"),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    summary = json.loads(out)  # one JSON object and nothing else on stdout
    assert summary["episodes"] == 2 and summary["success_rate"] == 1.0
    assert summary["mean_moves"] >= 1
    assert summary["vision_error"]["position_mm_median"] <= 2.0 and summary["vision_error"]["yaw_deg_median"] <= 1.5
    for result in summary["results"]:
        assert result["judged_by"] == "simulation truth"
        assert result["final_position_error_mm"] <= 1e3 * cell.task.grid_spacing
        assert result["final_yaw_error_deg"] <= math.degrees(cell.task.orientation_tolerance)
    records = _records(log)
    assert records[0]["event"] == "start" and records[-1]["event"] == "end" and records[-1]["status"] == "ok"
    # Every command logged is what the controller received through the pty, in order.
    ((rig, received),) = captured_rigs
    logged = [r["command"] for r in records if r["event"] == "command"]
    assert logged == received and len(logged) > 4
    # Closed loop: one observation per move and one at each start, each against the truth.
    n_moves = sum(1 for r in records if r["event"] == "move")
    observed = [r for r in records if r["event"] == "observe"]
    assert n_moves == sum(r["moves"] for r in summary["results"]) and len(observed) == n_moves + 2
    assert all(r["ok"] and r["error"]["position_mm"] < 2.0 for r in observed)
    # The arms end parked: the last commands are each arm's park pose, open.
    calibration = rig.ssc32.calibration
    for arm in (0, 1):
        park = calibration.pulses(arm, moves.park_pose(cell, arm), cell.arm.gripper_opening)
        assert all(rig.ssc32.pulse(ch) == p for ch, p in park.items())
    # --record: the decisions and observed poses, a file Rerun accepts.
    verify = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(tmp_path / "deploy.rrd")], capture_output=True, text=True
    )
    assert verify.returncode == 0, verify.stderr
    assert summary["recording"]["out"] == str(tmp_path / "deploy.rrd")
    rrd = Rrd(tmp_path / "deploy.rrd")
    assert all(rrd.timelines(e) == {"deploy_time"} for e in rrd.temporal_entities)  # the log's clock only
    looks = [r for r in records if r["event"] in ("observe", "goal", "sighting")]
    images_t, _ = rrd.series("/seen/image", "EncodedImage:blob", "deploy_time")
    assert len(images_t) == len(looks) == summary["recording"]["looks"]  # every look's frame
    # The block drawn where perception found it in each look, and believed beside the simulation's truth.
    assert len(rrd.series("/seen/found/block/outline", "LineStrips2D:strips", "deploy_time")[0]) == len(observed)
    belief_t, believed = rrd.series("/world/belief/block", "Boxes3D:centers", "deploy_time")
    truth_t, true = rrd.series("/world/truth/block", "Boxes3D:centers", "deploy_time")
    assert list(belief_t) == list(truth_t) == [r["t"] for r in observed]
    for r, b, t in zip(observed, believed, true, strict=True):
        np.testing.assert_allclose(1e3 * np.array(b[0][:2]), [r["x_mm"], r["y_mm"]], atol=1e-3)
        np.testing.assert_allclose(1e3 * np.array(t[0][:2]), [r["truth"]["x_mm"], r["truth"]["y_mm"]], atol=1e-3)
    # Every pulse sent, per servo, at the time its command was logged.
    base = cell.servos.channels.left[0]
    sent = [(r["t"], int(p)) for r in records if r["event"] == "command" for ch, p in _pulses(r) if ch == base]
    pulses_t, pulses = rrd.series("/pulses/left/base", "Scalars:scalars", "deploy_time")
    assert [(t, int(p[0])) for t, p in zip(pulses_t, pulses, strict=True)] == sent
    _, decisions = rrd.series("/log/decisions", "TextLog:text", "deploy_time")
    assert len(decisions) == n_moves and all(d[0].startswith("episode ") for d in decisions)
    assert len(rrd.series("/log/outcomes", "TextLog:text", "deploy_time")[0]) == 2 * 2  # the env's and the truth's


def test_a_dry_run_prints_the_commands_and_sends_none(tmp_path, capsys, captured_rigs, cell):
    log = tmp_path / "dry.jsonl"
    code = cli.main(
        [
            "deploy",
            "--policy",
            "planner",
            "--virtual",
            "--dry-run",
            "--goal",
            "-140,110,45",
            "--seed",
            "1",
            "--json",
            "--log",
            str(log),
            "--time-scale",
            str(TIME_SCALE),
        ]
    )
    captured = capsys.readouterr()
    assert code == 0
    summary = json.loads(captured.out)
    printed = [line for line in captured.err.splitlines() if line.startswith("#")]
    logged = [r["command"] for r in _records(log) if r["event"] == "command"]
    assert printed == logged and len(printed) >= 2 + 13  # home both arms, then at least one move
    ((_, received),) = captured_rigs
    assert received == []  # the virtual controller got no move at all
    assert summary["mode"] == "virtual dry-run" and summary["results"][0]["judged_by"].startswith("kinematic")


def _planner_deploy(cell, opened, log_path, trigger, loop: Loop | None = None, episodes: int = 1):
    """The planner deployed on the first `episodes` tasks of seed 0 the rig sees, in an open session's
    (hardware, camera, rig); its log's on_record hook is `trigger(record, rig)`. -> the run's result."""
    hardware, camera, rig = opened
    tasks, final_arms, _ = visible_tasks(rig, "b", 0, episodes, None)
    return run_deploy(
        cell,
        PlannerPolicy,
        "b",
        PolicyTerms(),
        tasks,
        final_arms,
        hardware=hardware,
        camera=camera,
        log=DeployLog(log_path, on_record=lambda record: trigger(record, rig)),
        rig=rig,
        loop=loop or Loop(),
    )


def _fault_run(cell, tmp_path, trigger, loop: Loop | None = None):
    """A virtual deploy whose on_record hook `trigger(record, rig)` injects a fault; -> (error, records, rig)."""
    log_path = tmp_path / "fault.jsonl"
    with session(cell, VIRTUAL) as opened:  # the virtual cell's reply timeout: load-proof
        rig = opened[2]
        with pytest.raises(DeployError) as caught:
            try:
                _planner_deploy(cell, opened, log_path, trigger, loop)
            except KeyboardInterrupt:  # one that got out would stop the whole test session: fail this test
                pytest.fail("a Ctrl-C got out of the deploy loop")
        rig.pause(1.0)  # the park's last move has time to end
        state = {
            "running": rig.ssc32.running,
            "received": _sent_moves(rig.ssc32),
            "pulses": {ch: rig.ssc32.pulse(ch) for ch in range(32)},
            "joints": [rig.ssc32.joint_angles(arm) for arm in (0, 1)],
        }
    return caught.value, _records(log_path), state


def _at_command(n: int, action):
    """A trigger that runs action(rig) once, when the n-th command has been logged."""
    seen = {"commands": 0}

    def trigger(record, rig):
        if record["event"] == "command":
            seen["commands"] += 1
            if seen["commands"] == n:
                action(rig)

    return trigger


def _assert_log_complete(records, received):
    assert records[0]["event"] == "start"
    assert records[-1]["event"] == "end" and records[-1]["status"] in ("error", "interrupted")
    assert [r["command"] for r in records if r["event"] == "command"] == received  # nothing sent unlogged
    assert any(r["event"] == "park" for r in records)


def _assert_parked(cell, state, holding: int | None = None):
    """Each arm's servos hold its park pose; the gripper open, or closed on the block for the arm `holding` it."""
    from hardware.calibration import load_calibration

    calibration = load_calibration(cell)
    for arm in (0, 1):
        gap = 0.0 if arm == holding else cell.arm.gripper_opening
        park = calibration.pulses(arm, moves.park_pose(cell, arm), gap)
        assert {ch: state["pulses"][ch] for ch in park} == park, f"the {ARMS[arm]} arm is not parked"
        assert np.allclose(state["joints"][arm], moves.park_pose(cell, arm), atol=math.radians(5.0))


@pytest.mark.parametrize("fault, message", [("garble", "garbled reply to Q"), ("no_reply", "no reply to Q")])
def test_a_reply_fault_mid_move_stops_the_run_and_parks_the_arms(cell, tmp_path, fault, message):
    # The 5th command is the first move's descent onto the toothpick: the arm is low when the fault hits.
    error, records, state = _fault_run(cell, tmp_path, _at_command(5, lambda rig: rig.ssc32.inject(fault)))
    assert message in str(error) and "the arms were parked" in str(error) and "log:" in str(error)
    _assert_log_complete(records, state["received"])
    errors = [r for r in records if r["event"] == "error"]
    assert len(errors) == 1 and message in errors[0]["message"]
    # The caught arm rose straight up above the pick point before it parked.
    after = [r["segment"] for r in records[records.index(errors[0]) :] if r["event"] == "command"]
    assert after[0] == "rise above the pick point" and after[1:] == ["park", "park"]
    assert state["running"]
    _assert_parked(cell, state)


def _at_event(event: str, n: int, action):
    """A trigger that runs action(rig) once, when the n-th record of `event` has been logged."""
    seen = {"records": 0}

    def trigger(record, rig):
        if record["event"] == event:
            seen["records"] += 1
            if seen["records"] == n:
                action(rig)

    return trigger


@pytest.mark.parametrize(
    "during, loop, trigger",
    [
        # The 3rd command holds the left gripper over its first hand-eye calibration point.
        ("hand-eye calibration", Loop(self_calibrate=3), _at_command(3, lambda rig: rig.ssc32.inject("garble"))),
        # The first sighting of a guided move: the gripper hovers over the pick point, about to be corrected.
        ("a guided move", Loop(closed_loop=True), _at_event("sighting", 1, lambda rig: rig.ssc32.inject("no_reply"))),
    ],
)
def test_a_reply_fault_during_calibration_or_a_guided_move_parks_the_arms(cell, tmp_path, during, loop, trigger):
    error, records, state = _fault_run(cell, tmp_path, trigger, loop)
    assert "the arms were parked" in str(error) and "log:" in str(error), during
    events = [r["event"] for r in records[: [r["event"] for r in records].index("error")]]
    if loop.self_calibrate:  # the fault came while the arm was held for the camera, before any fit
        assert "hand-eye" in events and not any(r.get("status") == "fitted" for r in records)
    else:  # ... while the camera guided the first move, before it ended
        assert "sighting" in events and events.count("move") == 1
        assert "observe" not in events[events.index("move") :]  # the move had not ended
    _assert_log_complete(records, state["received"])
    assert [r for r in records if r["event"] == "park"][-1]["parked"] is True
    _assert_parked(cell, state)


def test_the_port_closing_mid_move_stops_the_run_and_says_the_arms_are_not_parked(cell, tmp_path):
    error, records, state = _fault_run(cell, tmp_path, _at_command(4, lambda rig: rig.ssc32.inject("close_mid_move")))
    assert "lost the SSC-32" in str(error) and "NOT parked" in str(error)
    _assert_log_complete(records, state["received"])
    park = [r for r in records if r["event"] == "park"]
    assert park[-1]["parked"] is False
    assert not state["running"]


def test_a_vision_failure_after_a_move_parks_the_arms(cell, tmp_path):
    def take_the_block_away(rig):
        with rig.ssc32._lock:
            rig.physics.place_block((0.6, 0.5), 0.0)  # someone takes the block off the table

    # The 13th command is the first move's retreat: the block is placed, the arm leaves.
    error, records, state = _fault_run(cell, tmp_path, _at_command(13, take_the_block_away))
    assert "no block in the frame" in str(error) and "the arms were parked" in str(error)
    _assert_log_complete(records, state["received"])
    failed = [r for r in records if r["event"] == "observe" and not r["ok"]]
    assert len(failed) == 1 and failed[0]["frame"].endswith(".png")
    _assert_parked(cell, state)


def test_keep_going_scores_a_vision_fault_as_its_episode_and_lays_out_the_next_task(cell, tmp_path):
    """--keep-going (the virtual cell's): the block the camera lost after the first move ends that episode as
    nf, as the simulator's evaluation counts a vision fault, the arms are parked, and the next task is run."""

    def take_the_block_away(rig):
        with rig.ssc32._lock:
            rig.physics.place_block((0.6, 0.5), 0.0)

    trigger = _at_command(13, take_the_block_away)  # the first move's retreat, as above
    with session(cell, VIRTUAL) as opened:
        result = _planner_deploy(cell, opened, tmp_path / "keep.jsonl", trigger, Loop(keep_going=True), episodes=2)
    first, second = result.episodes
    # Its moves are those of the steps that ended, as the simulator's evaluation counts a vision fault's.
    assert (first.outcome, first.success, first.vision_fault, first.moves) == ("nf", False, True, 0)
    assert "no block in the frame" in first.judged_by
    assert not second.vision_fault and second.moves >= 1 and result.summary()["vision_faults"] == 1
    records = _records(tmp_path / "keep.jsonl")
    events = [r["event"] for r in records]
    fault = events.index("error")
    park = events.index("park", fault)
    assert records[park]["parked"] is True and park < events.index("episode", fault)  # parked before the next
    assert records[-1]["status"] == "ok"


def test_keep_going_is_refused_on_the_real_cell():
    with pytest.raises(DeployError, match="--keep-going needs the virtual cell"):
        DeploySettings(port="/dev/ttyUSB0", keep_going=True)


def test_ctrl_c_mid_move_parks_the_arms(cell, tmp_path):
    def interrupt(rig):
        raise KeyboardInterrupt

    # The 7th command lifts the block off the table: the arm rises and parks with it.
    error, records, state = _fault_run(cell, tmp_path, _at_command(7, interrupt))
    assert isinstance(error, DeployInterrupted) and "the arms were parked" in str(error)
    moving = next(r["arm"] for r in records if r["event"] == "move")
    assert f"the {moving} arm still holds the block" in str(error)
    _assert_log_complete(records, state["received"])
    assert records[-1]["status"] == "interrupted"
    _assert_parked(cell, state, holding=ARMS.index(moving))


@pytest.fixture
def ctrl_c_raises():
    """SIGINT raises KeyboardInterrupt, as at a terminal: a shell that starts a job in the background (CI,
    `make test &`) has it ignored, and Python then installs no handler of its own."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _ctrl_c_twice(pressed: list):
    """A trigger that sends this process a real SIGINT at the first decision, and again as the park that
    follows sends its first move."""

    def trigger(record, rig):
        if (record["event"] == "decision" and not pressed) or (record["event"] == "command" and len(pressed) == 1):
            pressed.append(record)
            os.kill(os.getpid(), signal.SIGINT)

    return trigger


def test_a_second_ctrl_c_waits_until_the_arms_are_parked(cell, tmp_path, ctrl_c_raises):
    handler = signal.getsignal(signal.SIGINT)
    ctrl_c = []
    error, records, state = _fault_run(cell, tmp_path, _ctrl_c_twice(ctrl_c))
    assert len(ctrl_c) == 2 and ctrl_c[1]["segment"] == "park"
    assert isinstance(error, DeployInterrupted) and "interrupted (Ctrl-C); the arms were parked" in str(error)
    _assert_log_complete(records, state["received"])
    deferred = [r for r in records if r["event"] == "interrupt"]
    assert len(deferred) == 1 and deferred[0]["deferred"] and "deferred until they are parked" in deferred[0]["message"]
    park, end = records[-2:]
    assert park["event"] == "park" and park["parked"] is True
    assert end["status"] == "interrupted" and end["reason"] == "interrupted (Ctrl-C)"
    assert end["park"] == "the arms were parked"
    assert signal.getsignal(signal.SIGINT) is handler  # Ctrl-C works again
    _assert_parked(cell, state)


def test_a_ctrl_c_during_the_parking_at_the_end_of_a_run_waits_for_the_park(cell, tmp_path):
    pressed = []

    def ctrl_c_in_the_last_park(record, rig):
        # The episode's result, then the first move of the park that ends the run: a real SIGINT there.
        if record["event"] == "result":
            pressed.append("result")
        elif record["event"] == "command" and pressed == ["result"]:
            pressed.append("SIGINT")
            os.kill(os.getpid(), signal.SIGINT)

    with session(cell, VIRTUAL) as opened:
        result = _planner_deploy(cell, opened, tmp_path / "end.jsonl", ctrl_c_in_the_last_park)
    records = _records(tmp_path / "end.jsonl")
    assert pressed[-1] == "SIGINT" and len(result.episodes) == 1
    assert [r["event"] for r in records[-5:]] == ["command", "interrupt", "command", "park", "end"]
    assert records[-2]["parked"] is True
    assert records[-1]["status"] == "ok" and records[-1]["reason"] == "finished"
    assert records[-1]["park"] == "the arms were parked"


def test_a_ctrl_c_past_the_park_timeout_stops_the_park_and_says_so(cell, tmp_path, monkeypatch, ctrl_c_raises):
    monkeypatch.setattr(real_cell, "PARK_TIMEOUT_S", 0.0)  # the park has used up its time at once
    error, records, state = _fault_run(cell, tmp_path, _ctrl_c_twice([]))
    assert isinstance(error, DeployInterrupted)
    assert "the arms were NOT parked: a Ctrl-C after 0 s of parking stopped the park" in str(error)
    _assert_log_complete(records, state["received"])
    park, end = records[-2:]
    assert park["event"] == "park" and park["parked"] is False and "stopped the park" in park["reason"]
    assert end["reason"] == "interrupted (Ctrl-C)" and end["park"].startswith("the arms were NOT parked")


def test_a_missing_serial_port_stops_the_run_before_anything_is_sent(cell, tmp_path):
    from dualarm_sim.envs.tasks import evaluation_tasks
    from dualarm_sim.physics.simulation import PhysicsCell
    from dualarm_sim.task.workspace import workspace_for
    from hardware.servo_arms import ServoArms
    from hardware.virtual_cell import VirtualCamera

    tasks, _ = evaluation_tasks(workspace_for(cell), "b", 0, 1)
    log = DeployLog(tmp_path / "x.jsonl")
    with pytest.raises(DeployError, match=r"no such serial port.*no move was sent"):
        run_deploy(
            cell,
            PlannerPolicy,
            "b",
            PolicyTerms(),
            tasks,
            None,
            hardware=ServoArms(cell, str(tmp_path / "tty9")),
            camera=VirtualCamera(PhysicsCell(cell)),
            log=log,
        )
    records = _records(tmp_path / "x.jsonl")
    assert [r["event"] for r in records] == ["start", "error", "park", "end"]


def test_deploy_needs_a_port_or_the_virtual_cell(capsys):
    assert cli.main(["deploy", "--policy", "planner"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "one of the arguments --port --virtual is required" in err


@pytest.mark.parametrize(
    "settings, message",
    [
        ({}, "exactly one of a serial port and the virtual cell"),
        ({"port": "/dev/ttyUSB0", "virtual": True}, "exactly one of a serial port and the virtual cell"),
        ({"port": "/dev/ttyUSB0", "preset": "wide"}, "they need --virtual"),
        ({"virtual": True, "preset": "wide", "virtual_cell": "cell"}, "either as a preset"),
        ({"virtual": True, "self_calibrate": -1}, "--self-calibrate is a number of points per arm, got -1"),
        ({"virtual": True, "perturb": 1.5}, "--perturb is a probability per step, got 1.5"),
        ({"port": "/dev/ttyUSB0", "perturb": 0.2}, "--perturb needs the virtual cell"),
        ({"virtual": True, "camera_spec": "bogus:1"}, "--camera bogus:1 with --virtual: the virtual cell renders"),
        ({"virtual": True, "camera_spec": "opencv:0"}, "--camera opencv:0 with --virtual"),
        ({"virtual": True, "camera_record": "x.db3"}, "--camera-record with --virtual records the software D435"),
        ({"port": "/dev/ttyUSB0", "camera_spec": "bag:x.db3"}, "replays a recording, which cannot follow the arms"),
    ],
)
def test_deploy_settings_refuse_a_run_that_cannot_be(cell, settings, message):
    if settings.get("virtual_cell") == "cell":
        settings = {**settings, "virtual_cell": cell}
    with pytest.raises(DeployError, match=message):
        DeploySettings(**settings)


def test_a_missing_camera_is_one_line_and_exit_code_2(tmp_path, capsys):
    code = cli.main(
        [
            "deploy",
            "--policy",
            "planner",
            "--port",
            str(tmp_path / "ttyUSB9"),
            "--camera",
            "opencv:" + str(tmp_path / "video9"),
            "--log",
            str(tmp_path / "x.jsonl"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "deploy could not start" in err and "no camera" in err


@pytest.mark.parametrize("spec", ["bogus:1", "opencv:0", "bag:run.db3"])
def test_a_real_cells_camera_with_the_virtual_cell_is_refused_not_ignored(tmp_path, capsys, spec):
    argv = ["deploy", "--policy", "planner", "--virtual", "--camera", spec, "--log", str(tmp_path / "x.jsonl")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--camera {spec} with --virtual" in err
    assert not (tmp_path / "x.jsonl").exists()  # refused before the rig was built


@pytest.mark.parametrize(
    ("command", "flags", "stopped"),
    [
        ("deploy", ["--policy", "planner", "--closed-loop"], "deploy could not start"),
        ("deploy", ["--policy", "planner", "--self-calibrate", "4"], "deploy could not start"),
        ("identify", ["--out", "id"], "identification could not start"),
    ],
)
def test_a_camera_without_depth_is_refused_at_start_by_what_sights_a_gripper(
    cell, scripted, tmp_path, capsys, monkeypatch, command, flags, stopped
):
    """An OpenCV camera (here a video file OpenCV plays as one) has no depth: one line, exit 2, before any move."""
    import cv2

    monkeypatch.chdir(tmp_path)
    video = tmp_path / "table.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (cell.camera.width, cell.camera.height))
    for _ in range(5):
        writer.write(np.full((cell.camera.height, cell.camera.width, 3), 90, np.uint8))
    writer.release()
    argv = [command, *flags, "--port", scripted.port, "--camera", f"opencv:{video}"]
    assert cli.main(argv if command == "identify" else [*argv, "--log", str(tmp_path / "x.jsonl")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and stopped in err and "nothing was sent" in err
    assert f"--camera opencv:{video} gives no depth" in err
    assert bytes(scripted.raw) == b""  # the port was never opened: no byte reached the controller


def test_dualarm_calibrate_jogs_the_virtual_servos_and_writes_a_calibration_deploy_can_use(
    cell, tmp_path, monkeypatch, capsys
):
    from hardware.calibration import load_calibration
    from hardware.virtual_cell import VirtualSSC32

    monkeypatch.setattr("sys.stdin", io.StringIO("\n" * 24))  # Enter: accept every pose as it is first shown
    out = tmp_path / "cal.toml"
    with VirtualSSC32(cell, time_scale=TIME_SCALE) as virtual:
        code = cli.main(["calibrate", "--port", virtual.port, "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0 and f"--calibration {out}" in printed
    assert printed.count(" us] > ") == 2 * 12  # every reference pose of both arms was asked for
    measured, nominal = load_calibration(cell, out), load_calibration(cell)
    q = moves.park_pose(cell, 1)
    assert measured.pulses(1, q) == nominal.pulses(1, q)  # accepted at the nominal guesses: the same map


def test_calibrate_on_a_missing_port_is_one_line_and_exit_code_2(tmp_path, capsys):
    code = cli.main(["calibrate", "--port", str(tmp_path / "ttyUSB9"), "--out", str(tmp_path / "cal.toml")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "no such serial port" in err
    assert not (tmp_path / "cal.toml").exists()


def test_runs_started_in_the_same_second_keep_a_log_each(tmp_path, monkeypatch):
    """The default log is named for the second a run starts: a second run in that second gets its own file
    (its -2), never the first one's, which it would overwrite."""
    from hardware.deploy.session import _log_path

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("time.gmtime", lambda *_: time.struct_time((2026, 12, 24, 13, 27, 25, 3, 358, 0)))
    paths = [_log_path(None) for _ in range(3)]
    assert [p.name for p in paths] == [
        "deploy-20261224-132725.jsonl",
        "deploy-20261224-132725-2.jsonl",
        "deploy-20261224-132725-3.jsonl",
    ]
    assert all((tmp_path / p).is_file() for p in paths)
