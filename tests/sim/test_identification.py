"""Identification over the cell interface: the routine on a MuJoCo cell drawn from `wide` recovers what was drawn,
and its records, written and read back, give the same fit."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dualarm_sim.cell import identification
from dualarm_sim.config import load_config
from dualarm_sim.perception.markers import grasp_offset
from dualarm_sim.physics.randomization import Variation, load_preset
from dualarm_sim.physics.sensing import senses_for
from dualarm_sim.physics.simulation import randomized_cell

pytestmark = pytest.mark.physics

# Distinct zeros per servo (deg), each too large for a dropped joint or a wrong sign to pass: left, then right.
ZEROS = (2.2, -1.8, 1.6, -2.0, 1.5, -2.4, 1.9, -1.7, 2.1, -1.6)
# The fit's algebra on 16 poses, with a servo a quarter as noisy as the published hobby servo's 1.1 deg (at that,
# 16 poses leave a zero a degree or two off): the routine at the published figure is measured on five cells of
# 40 poses (docs/results.md section 12) and in the slow tests.
MOVE_NOISE_DEG = 0.3


def _drawn_cell(cell, seed: int) -> tuple:
    drawn = load_preset("wide").draw(np.random.default_rng(seed))
    v = Variation(
        "wide", {**drawn.values, "servo.calibration_offset_deg": ZEROS, "servo.move_noise_deg": (MOVE_NOISE_DEG,)}
    )
    physics = randomized_cell(cell, v)
    physics.senses = senses_for("model", physics, cell, v, seed)  # the camera's fitted errors, no rendering
    physics.reset((0.0, 0.06), 0.0, seed=seed)
    return physics, v


@pytest.fixture(scope="module")
def run():
    cell = load_config()
    physics, v = _drawn_cell(cell, 4)
    records = identification.identify(physics, np.random.default_rng(4), poses=16)
    truth = identification.truth_of(cell, physics.truth, 1e-3 * v.first("geometry.table_height_mm"))
    return cell, records, identification.fit_records(cell, records), truth, physics.time


def test_identification_recovers_the_drawn_servo_zeros_links_and_bases(run):
    cell, records, found, truth, cell_time = run
    fitted = found.fit.reported()
    for side in ("left", "right"):
        for joint in ("base", "shoulder", "elbow"):
            key = f"{side}.servo_zero_deg.{joint}"
            assert abs(fitted[key] - truth[key]) < 0.5, (key, fitted[key], truth[key])
        for key in (f"{side}.base_x_mm", f"{side}.base_y_mm"):
            assert abs(fitted[key] - truth[key]) < 1.0, (key, fitted[key], truth[key])
        assert abs(fitted[f"{side}.servo_zero_deg.wrist_pitch"] - truth[f"{side}.servo_zero_deg.wrist_pitch"]) < 1.0
        hysteresis = [fitted[f"{side}.hysteresis_deg.{j}"] for j in ("base", "shoulder", "elbow")]
        assert np.allclose(hysteresis, truth[f"{side}.hysteresis_deg.base"], atol=0.3)
    for key in ("humerus_mm", "forearm_mm", "wrist_to_grasp_mm"):
        assert abs(fitted[key] - truth[key]) < 1.0, (key, fitted[key], truth[key])
    assert found.repeatability == pytest.approx(truth["move_noise_deg"], rel=0.3)
    assert cell_time < 600.0  # ten minutes of the cell's time at most


def test_the_fit_from_the_saved_records_is_the_live_fit(run, tmp_path):
    cell, records, found, _, _ = run
    log = tmp_path / "identify.jsonl"
    log.write_text("".join(json.dumps(r) + "\n" for r in records))
    again = identification.fit_records(cell, identification.read_log(log))
    assert again.fit.values == found.fit.values and again.move_noise == found.move_noise


def test_the_identified_files_load_as_a_cell_and_a_preset(run, tmp_path):
    from dualarm_sim.cell.cell_file import with_values

    cell, _, found, _, _ = run
    path = tmp_path / "cell.toml"
    path.write_text(with_values(open(cell.source).read(), found.cell(cell)))
    identified = load_config(path)
    assert identified.arm.humerus == pytest.approx(cell.arm.humerus + found.fit.get("humerus_mm"), abs=1e-6)
    assert np.allclose(identified.physics.servo.calibration_offset.left, found.fit.zeros(0), atol=1e-5)
    (tmp_path / "preset.toml").write_text(found.preset("identified", cell))
    preset = load_preset(tmp_path / "preset.toml")
    # The hysteresis both sides show, parted as a sighting cannot: the datasheet's dead band (8 us: 0.72 deg in
    # the cell's 2000 us over 180 deg), the rest as lash; all of it as a dead band, a camera-guided deploy's
    # small corrections were lost that a lash keeps, and the prediction fell 13 points low.
    hysteresis = np.mean([max(v, 0) for k, v in found.fit.reported().items() if "hysteresis" in k])
    band = preset.distributions["servo.deadband_us"]
    assert band.kind == "fixed" and band.value == identification.DATASHEET_DEADBAND_US
    lash = preset.distributions["servo.backlash_deg"]
    assert lash.mean == pytest.approx(hysteresis - 8.0 * 180 / 2000, abs=1e-3) and lash.low >= 0.0
    # The sag's standard error is what a top camera cannot see, not a spread of the servos: the drawn cells'
    # stiffness stays within the servos' own spread, however poorly the sag was fitted.
    # The repeatability is drawn within how well the revisits know it (16 poses: 64 pairs, 9 %): drawn a fifth
    # wide, cells up to 1.4 times as noisy predicted a deploy 8 points low.
    noise = preset.distributions["servo.move_noise_deg"]
    assert noise.mean == pytest.approx(found.repeatability, abs=1e-4) and noise.std < 0.1 * noise.mean
    gain = preset.distributions["servo.gain_scale"]
    assert gain.std <= identification.GAIN_SD_MAX and gain.low >= gain.mean - 3 * identification.GAIN_SD_MAX - 1e-9


def test_identify_from_log_writes_the_files_the_chain_takes_and_reports_the_live_fit(run, tmp_path, capsys):
    from dualarm_sim import cli

    cell, records, found, _, _ = run
    log = tmp_path / "identify.jsonl"
    log.write_text("".join(json.dumps(r) + "\n" for r in records))
    assert cli.main(["identify", "--from-log", str(log), "--out", str(tmp_path / "out"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["fitted"]["left.servo_zero_deg.elbow"] == round(found.fit.reported()["left.servo_zero_deg.elbow"], 4)
    assert "truth" not in report  # a log holds no truth
    assert load_config(tmp_path / "out" / "cell.toml").arm.forearm != cell.arm.forearm
    load_preset(tmp_path / "out" / "preset.toml")
    assert json.loads((tmp_path / "out" / "report.json").read_text())["fitted"] == report["fitted"]
    log.write_text('{"event": "command"}\n')
    assert cli.main(["identify", "--from-log", str(log), "--out", str(tmp_path / "out")]) == 2
    assert "no sighting of a gripper card" in capsys.readouterr().err


def test_a_cell_file_that_states_its_servo_zeros_is_moved_as_if_they_were_none(cell):
    import dataclasses

    from dualarm_sim.physics.check import check_move
    from dualarm_sim.physics.simulation import PhysicsCell

    s = cell.physics.servo
    zeros = dataclasses.replace(s.calibration_offset, left=tuple(np.radians([3.0, 2.0, -2.0, 1.0, 0.0])))
    stated = dataclasses.replace(
        cell, physics=dataclasses.replace(cell.physics, servo=dataclasses.replace(s, calibration_offset=zeros))
    )
    pick, place = np.array([-0.04, 0.04]), np.array([0.02, -0.01])
    known = check_move(PhysicsCell(stated), 0, pick, place, 0.0).result  # the controller knows its zeros
    unknown = check_move(PhysicsCell(cell, truth=stated), 0, pick, place, 0.0).result  # it believes them 0
    assert known.placement_error < 3e-3 < 8e-3 < unknown.placement_error, (
        known.placement_error,
        unknown.placement_error,
    )


def test_a_tilted_cards_misread_yaw_does_not_move_the_identified_zeros(run):
    """A pitched, rolled card reads its yaw off the arm's azimuth (a tilted square seen in perspective: 4.5 deg
    of scatter on identification's poses, rendered), and the grasp point read off it moves with the yaw. The fit
    takes the card's centre, the reading less the offset turned by the yaw read: a misread yaw leaves it."""
    cell, records, found, _, _ = run
    offset = np.asarray(cell.markers.fiducial_to_grasp, float)
    misread = []
    for r in records:
        if r.get("event") == "card" and r.get("seen_mm") is not None:
            yaw = math.radians(r["yaw_deg"])
            wrong = yaw + 0.15 * math.radians(r["sent_deg"][4])  # a misread growing with the card's roll
            seen = 1e-3 * np.array(r["seen_mm"]) - grasp_offset(offset, yaw) + grasp_offset(offset, wrong)
            r = {**r, "seen_mm": list(1e3 * seen), "yaw_deg": math.degrees(wrong)}
        misread.append(r)
    fitted, clean = identification.fit_records(cell, misread).fit.reported(), found.fit.reported()
    zeros = [k for k in clean if ".servo_zero_deg." in k]
    assert max(abs(fitted[k] - clean[k]) for k in zeros) < 1e-3
    # Read as grasp points with the offset turned by the azimuth (a log without the yaw), they do move.
    unturned = identification.fit_records(
        cell, [{k: v for k, v in r.items() if k != "yaw_deg" or r["event"] != "card"} for r in misread]
    )
    assert max(abs(unturned.fit.reported()[k] - clean[k]) for k in zeros) > 0.2


def test_every_pose_leaves_room_to_come_to_it_from_either_side(cell):
    # A pose within APPROACH of a joint's end asks for a pulse past the servo's travel on one of its visits
    # (a 60-pose run stopped at a wrist pitched to 91.4 deg); the plan keeps every joint that far inside.
    from dualarm_sim.task.kinematics import Arm

    for arm in (0, 1):
        limits = Arm.from_config(cell, arm).limits
        poses = np.array(identification.plan(cell, arm, 120, np.random.default_rng(3)))
        assert np.all(poses - identification.APPROACH >= limits[:, 0] - 1e-9)
        assert np.all(poses + identification.APPROACH <= limits[:, 1] + 1e-9)


def _model_records(cell, seed: int) -> tuple[list[dict], dict[str, float]]:
    """The routine's card records on a cell made of the fit's own model, at the published 1.1 deg of servo
    repeatability (a hobby servo over repeated steps, Pololu forum; a fresh draw per move, kept by a joint held
    still): links and bases drawn with wide's 3 mm sigma, zeros with 2 deg (wider than wide's 1.2), and 3 deg of
    hysteresis (the HS-422's 0.72 deg dead band, datasheet, and about 2.3 deg of lash; docs/results.md section
    13); the truth for scoring."""
    from dataclasses import replace

    from dualarm_sim.cell import arm_fit
    from dualarm_sim.config import ARMS, JOINTS
    from dualarm_sim.task.kinematics import Arm

    rng = np.random.default_rng(seed)
    offset = np.asarray(cell.markers.fiducial_to_grasp, float)
    link = rng.normal(0.0, 0.003, 3)
    records, truth = [{"event": "identify"}], {}
    for arm, side in enumerate(ARMS):
        nominal = Arm.from_config(cell, arm)
        base, zeros = rng.normal(0.0, 0.003, 2), np.radians(rng.normal(0.0, 2.0, 5))
        true = replace(
            nominal,
            base_xy=nominal.base_xy + base,
            humerus=nominal.humerus + link[0],
            forearm=nominal.forearm + link[1],
            wrist_to_grasp=nominal.wrist_to_grasp + link[2],
        )
        truth.update({f"{side}.servo_zero_deg.{j}": math.degrees(z) for j, z in zip(JOINTS, zeros, strict=True)})
        truth[f"{side}.base_x_mm"], truth[f"{side}.base_y_mm"] = 1e3 * base
        rows = []
        for i, q in enumerate(identification.plan(cell, arm, identification.POSES, rng)):
            for visit, side_of, _ in identification.visits(rng.choice([-1.0, 1.0], size=5)):
                for look in range(2 if visit == 0 else 1):
                    rows.append(
                        {"event": "card", "arm": side, "pose": i, "visit": visit, "look": look}
                        | {"sent_deg": list(np.degrees(q)), "approach": [int(s) for s in side_of]}
                    )
        sent = np.radians([r["sent_deg"] for r in rows])
        sag = arm_fit.gravity_sag(cell, arm, sent)
        draws, noise = identification.draws(rows), {}
        for k, r in enumerate(rows):
            moved = [noise.setdefault((j, d), rng.normal(0.0, math.radians(1.1))) for j, d in enumerate(draws[k])]
            q = sent[k] + zeros - 0.5 * np.array(r["approach"]) * math.radians(3.0) + sag[k] + moved
            yaw = true.facing + q[0]
            seen = arm_fit.card_centre(true, offset, q) + rng.normal(0.0, 1e-4, 3) + grasp_offset(offset, yaw)
            r |= {"seen_mm": list(1e3 * seen), "yaw_deg": math.degrees(yaw)}
        records += rows
    return records, truth


def test_at_the_published_repeatability_the_fit_weighs_a_held_joint_as_one_draw_and_its_errors_are_honest(cell):
    # A sighting's error is mostly the servos' (1.1 deg a move, 3-5 mm at the card), shared by the sightings
    # between two moves of a joint. Weighed as independent looks, the zeros were twice as far off (median 0.4
    # deg on these cells) and the errors 1.6-1.9 of the standard errors it reported (RMS).
    errors, scores = [], []
    for seed in (0, 1, 2):
        records, truth = _model_records(cell, seed)
        found = identification.fit_records(cell, records)
        fitted, stderr = found.fit.reported(), found.fit.reported("stderr")
        errors += [abs(fitted[k] - truth[k]) for k in truth if k.split(".")[-1] in ("base", "shoulder", "elbow")]
        scores += [(fitted[k] - truth[k]) / stderr[k] for k in truth]
    assert np.median(errors) < 0.3, np.median(errors)
    assert np.sqrt(np.mean(np.square(scores))) < 1.3, np.sqrt(np.mean(np.square(scores)))
