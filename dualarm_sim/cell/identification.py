"""System identification of a cell over the cell interface: the same routine on the virtual and the real cell.

`identify` drives a `Cell` (`dualarm_sim.cell.interface`): each arm in turn shows its gripper card to the camera at
`poses` poses chosen so that every error of `arm_fit` shows in the sightings (the base turned over 120 deg,
the shoulder and elbow over their reach and height, the gripper pitched and rolled off level: the card,
47 mm over the roll axis and 24 mm behind the grasp point, then reads off by what the wrist's zeros turn).
Each pose is visited four times, every joint coming from a random side, then from the other, then again
from each: the difference between sides is the joint's hysteresis (deadband plus lash), between visits from
the same side its repeatability; the first visit is looked at twice without moving (the camera's own
noise). Then the wrist alone comes to it twice more, from each side, the base, shoulder and elbow held
still: their move noise, ten times the wrist's effect on the card, stays out of those sightings, which
read the wrist's hysteresis. Then the block, where it lies, is looked at `block_looks` times (the sensing
noise).

Every command and sighting is a record (`records`: JSON-ready dicts); `fit_records` turns records into the
identified cell (`Identified`), the same from a live run and from its saved log. It knows from the visits
which sightings saw the same move of a joint (`draws`: a joint held still keeps its draw of the servo's
noise), and the fit weighs them so, by the repeatability the revisits measure.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dualarm_sim.cell import arm_fit
from dualarm_sim.cell.interface import Cell
from dualarm_sim.config import ARMS, JOINTS, CellConfig
from dualarm_sim.errors import ConfigError, DualarmError, UnreachableError
from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.markers import grasp_offset
from dualarm_sim.task import moves
from dualarm_sim.task.kinematics import Arm, collision_free, forward, within_limits

POSES = 40  # per arm: four visits, a repeat look and two wrist visits each, 280 sightings an arm; 7.5 min of cell time
VISITS = 4  # per pose: approached from one side, the other, then each again
WRIST_VISITS = 2  # then the wrist alone, from one side and the other (the other joints do not move)
WRIST = np.array([False, False, False, True, True])  # the joints a wrist visit moves: pitch and roll
APPROACH = math.radians(10.0)  # each joint comes from this far off: past a 16 us dead band, 3.3 deg of lash, noise
BLOCK_LOOKS = 6
HEIGHTS = (0.07, 0.20)  # m, the grasp point's height range over the table (the sweep's span in shoulder and elbow)
PITCH = math.radians(35.0)  # the gripper pitched and rolled up to this far off level
ROLL = math.radians(30.0)
KEEP_CLEAR = 0.06  # m: no pose over the block's spot closer than this
SIGHT_STILL = 0.2  # s held still before a sighting (the camera's frames)
# The servos' stiffness as a spread: the HS-422's stall torque varies about +-10 % over its 4.8-6 V supply
# (datasheet: 3.3 to 4.1 kg cm), a 1-sigma of about 0.05. The sag's standard error (about 0.3: a top camera
# barely sees a sag) is what the fit cannot tell, not servos that soft; drawn as it stood, it made cells
# with a tenth of the stiffness and a prediction 24 points low (docs/results.md section 12).
GAIN_SD_MAX = 0.05
IDENTIFY_STD = 0.0015  # m: a sighting's noise as the fit weighs it (a D435 at 0.75 m; the repeats measure it)
# A sighting sees a joint's hysteresis, dead band and lash together, and cannot part them; the closed loop's small
# corrections can: a dead band ignores a correction either way, a lash only one that turns back. The servos'
# datasheet gives the dead band (Hitec HS-422 and HS-645MG: 8 us), and the preset draws the rest as lash. All of
# it drawn as a dead band predicted seed 2's camera-guided deploy 13 points low on 300 tasks (docs/results.md
# section 12).
DATASHEET_DEADBAND_US = 8.0


@dataclass(frozen=True)
class Identified:
    """What the sightings say of the cell: the fit, each joint's repeatability, the camera's noise."""

    fit: arm_fit.Fit
    move_noise: float  # rad, 1 sigma per joint per move (the servos' repeatability)
    move_noise_se: float  # rad, how well the revisits know it (its standard error)
    sighting_noise: float  # m, 1 sigma per coordinate of one sighting held still
    block_noise: tuple[float, float]  # (m per axis, rad) of one look at the block, 1 sigma
    sightings: int

    @property
    def repeatability(self) -> float:
        """The servos' move noise, deg (1 sigma per joint per move)."""
        return math.degrees(self.move_noise)

    def cell(self, config: CellConfig, camera: CameraModel | None = None) -> dict[str, dict[str, object]]:
        """The cell file's corrected values, by table ({table: {key: value}}, the file's units): `config`'s
        links, shoulder height and bases with the fitted errors added, the servo zeros as fitted (the routine
        sends its angles uncorrected), and the camera where `camera` (its calibration) found it."""
        f, a = self.fit, config.arm
        out: dict[str, dict[str, object]] = {
            "arm": {
                key: round(getattr(a, key) + f.get(f"{key}_mm"), 6)
                for key in ("humerus", "forearm", "wrist_to_grasp", "shoulder_height")
            },
            "physics.servo.calibration_offset_deg": {
                side: [round(math.degrees(v), 4) for v in f.zeros(i)] for i, side in enumerate(ARMS)
            },
        }
        for i, side in enumerate(ARMS):
            b = config.bases[i]
            out[f"bases.{side}"] = {
                "x": round(b.x + f.get(f"{side}.base_x_mm"), 6),
                "y": round(b.y + f.get(f"{side}.base_y_mm"), 6),
            }
        if camera is not None:
            # Read 1 + k times too wide across, the camera's focal length is 1 + k times the model's.
            fovy = 2.0 * math.atan(math.tan(0.5 * camera.fovy) / (1.0 + f.get("camera_scale_pct")))
            out["camera"] = {
                "position": [round(float(v), 5) for v in camera.position],
                "fovy_deg": round(math.degrees(fovy), 4),
            }
        return out

    def preset(self, name: str, config: CellConfig) -> str:
        """A randomization preset centred on the identified cell (the loader's format, assets/randomization/):
        each identified error a normal of zero mean and its fitted standard error (each servo's zero its own),
        the servos' hysteresis (the datasheet's dead band in `config`'s pulse units, the rest as lash),
        repeatability and softness as measured, the camera's noise on the block as measured; what the routine
        does not identify (contact, light, the camera's frame noise) is left out: nominal."""
        f = self.fit.reported()
        se = self.fit.reported("stderr")

        def spread(keys: list[str]) -> float:
            return max(math.sqrt(float(np.mean([se[k] ** 2 for k in keys]))), 1e-3)

        def number(v: float | list[float]) -> str:
            return f"{v:.4f}" if isinstance(v, float) else "[" + ", ".join(f"{x:.4f}" for x in v) + "]"

        def normal(
            table: str,
            mean: float,
            std: float | list[float],
            low: float | list[float],
            high: float | list[float],
            why: str,
        ) -> str:
            return (
                f'# {why}\n[{table}]\ndist = "normal"\nmean = {mean:.4f}\nstd = {number(std)}\n'
                f"low = {number(low)}\nhigh = {number(high)}\n"
            )

        sides = [f"{s}." for s in ARMS]
        # Each zero's own error: a top camera knows a base's to a tenth of a degree, a wrist's pitch to half
        # a degree; one spread for all ten drew the bases' as loosely as the wrists' (a prediction 5 points low).
        zeros = [max(se[p + f"servo_zero_deg.{j}"], 1e-3) for p in sides for j in JOINTS]
        hysteresis_keys = [p + f"hysteresis_deg.{j}" for p in sides for j in JOINTS]
        hysteresis = float(np.mean([max(f[k], 0.0) for k in hysteresis_keys]))
        hysteresis_sd = max(float(np.std([f[k] for k in hysteresis_keys])), spread(hysteresis_keys))
        us_per_deg = (config.servos.pulse_max_us - config.servos.pulse_min_us) / math.degrees(config.servos.travel)
        band_us = min(DATASHEET_DEADBAND_US, hysteresis * us_per_deg)
        lash = hysteresis - band_us / us_per_deg
        noise, noise_se = math.degrees(self.move_noise), max(math.degrees(self.move_noise_se), 1e-3)
        softer = float(np.mean([f[p + "sag_scale"] for p in sides]))
        gain = 1.0 / (1.0 + softer)
        gain_sd = min(spread([p + "sag_scale" for p in sides]) / (1.0 + softer) ** 2, GAIN_SD_MAX)
        links = spread(["humerus_mm", "forearm_mm", "wrist_to_grasp_mm"])
        bases = spread([p + k for p in sides for k in ("base_x_mm", "base_y_mm")])
        table = spread(["shoulder_height_mm"])
        position, yaw = self.block_noise
        parts = [
            f"# {name}: identified by `dualarm identify` from {self.sightings} sightings of the grippers' cards.\n"
            "# Centred on the identified cell.toml beside it: each spread is what the fit leaves uncertain.\n",
            normal(
                "servo.calibration_offset_deg",
                0.0,
                zeros,
                [-3 * z for z in zeros],
                [3 * z for z in zeros],
                "each fitted zero's standard error (left base .. wrist roll, then right)",
            ),
            f"# hysteresis measured from both sides: the datasheet's dead band, the rest as lash\n"
            f'[servo.deadband_us]\ndist = "fixed"\nvalue = {band_us:.4f}\n',
            normal(
                "servo.backlash_deg",
                lash,
                hysteresis_sd,
                max(lash - 3 * hysteresis_sd, 0.0),
                lash + 3 * hysteresis_sd,
                "the rest of the hysteresis, as lash: its spread the joints' measured spread",
            ),
            normal(
                "servo.move_noise_deg",
                noise,
                noise_se,
                max(noise - 3 * noise_se, 0.0),
                noise + 3 * noise_se,
                "repeatability: revisits from the same side, its spread their standard error (a fifth, as\n"
                "# before, drew cells up to 1.4 times as noisy: a prediction 8 points low, docs/results.md section 12)",
            ),
            normal(
                "servo.gain_scale",
                gain,
                gain_sd,
                max(gain - 3 * gain_sd, 0.05),
                gain + 3 * gain_sd,
                "sag: the fitted stiffness, its spread at most the servos' own",
            ),
            normal("geometry.link_error_mm", 0.0, links, -3 * links, 3 * links, "the fitted links' standard error"),
            normal("geometry.base_offset_mm", 0.0, bases, -3 * bases, 3 * bases, "the fitted bases' standard error"),
            normal(
                "geometry.table_height_mm", 0.0, table, -3 * table, 3 * table, "the shoulders' height over the table"
            ),
            normal(
                "sensing.position_noise_mm",
                1e3 * position,
                0.3 * 1e3 * position + 1e-3,
                0.0,
                2.0 * 1e3 * position + 1e-2,
                "the block looked at again and again",
            ),
            normal(
                "sensing.yaw_noise_deg",
                math.degrees(yaw),
                0.3 * math.degrees(yaw) + 1e-3,
                0.0,
                2.0 * math.degrees(yaw) + 1e-2,
                "the block's yaw, looked at again and again",
            ),
        ]
        return "\n".join(parts)


def plan(
    config: CellConfig, arm: int, n: int, rng: np.random.Generator, avoid: np.ndarray | None = None
) -> list[np.ndarray]:
    """n joint poses (5,) of `arm` that the camera can see its card at: a Latin hypercube over the base's
    turn, the reach, the height and the gripper's pitch and roll, each pose APPROACH inside the joints' travel,
    free of self-collision and clear of the block's spot `avoid` (xy)."""
    model = Arm.from_config(config, arm)
    poses: list[np.ndarray] = []
    for _ in range(40):  # rounds of candidates; each round fills what the last left
        k = max(2 * (n - len(poses)), 4)
        cube = (np.argsort(rng.random((5, k)), axis=1) + rng.random((5, k))) / k
        turn = model.facing + np.radians(-60.0 + 120.0 * cube[0])
        reach = 0.11 + 0.12 * cube[1]
        height = HEIGHTS[0] + (HEIGHTS[1] - HEIGHTS[0]) * cube[2]
        for t, r, z, p, w in zip(turn, reach, height, PITCH * (2 * cube[3] - 1), ROLL * (2 * cube[4] - 1), strict=True):
            xy = model.base_xy + r * np.array([math.cos(t), math.sin(t)])
            if avoid is not None and np.linalg.norm(xy - avoid) < KEEP_CLEAR:
                continue
            try:
                q = moves.grasp_pose(config, arm, xy, float(z))
            except UnreachableError:
                continue
            q = q + np.array([0.0, 0.0, 0.0, p, w])
            # Room to come to it from either side: each joint APPROACH inside its travel.
            room = within_limits(model, q - APPROACH) and within_limits(model, q + APPROACH)
            if not (room and collision_free(model, q)):
                continue
            if forward(model, q)["grasp"][2] < HEIGHTS[0] - 0.03:
                continue
            poses.append(q)
            if len(poses) == n:
                return poses
    raise DualarmError(f"the {ARMS[arm]} arm has no {n} poses its card can be shown at (found {len(poses)})")


def identify(
    cell: Cell,
    rng: np.random.Generator,
    poses: int = POSES,
    block_looks: int = BLOCK_LOOKS,
    record: Callable[[dict], object] | None = None,
    tick: Callable[[], None] | None = None,
) -> list[dict]:
    """Run the routine on `cell` (its arms parked, its senses the camera's); returns its records, each also
    handed to `record` as it is made. `tick()` after each sighting (a progress bar's)."""
    records: list[dict] = []
    assert cell.senses is not None  # identification is what the camera sees

    def note(event: str, **fields: object) -> None:
        entry = {"event": event, **fields}
        records.append(entry)
        if record is not None:
            record(entry)

    c = cell.config
    note(
        "identify",
        poses=poses,
        visits=VISITS,
        wrist_visits=WRIST_VISITS,
        approach_deg=math.degrees(APPROACH),
        cell=c.source,
    )
    block = _look(cell)
    note("block-look", look=0, **_block_fields(block))
    avoid = None if block is None else np.asarray(block[0], float)
    for arm in range(len(ARMS)):
        for i, q in enumerate(plan(c, arm, poses, rng, avoid)):
            for visit, side, moved in visits(rng.choice([-1.0, 1.0], size=5)):
                label = f"{ARMS[arm]} arm, identification pose {i + 1}/{poses}, visit {visit + 1}"
                # Came to from `side` in every joint moved: first past the pose by APPROACH on the other side.
                for target in (q - moved * side * APPROACH, q):
                    segment = moves.Segment("hold", target, c.arm.gripper_opening)
                    cell.check(arm, [segment])
                    cell.go(arm, segment, label)
                for look in range(2 if visit == 0 else 1):
                    cell.still(SIGHT_STILL, label)
                    seen = cell.senses.gripper(arm)
                    note(
                        "card",
                        arm=ARMS[arm],
                        pose=i,
                        visit=visit,
                        look=look,
                        sent_deg=[round(math.degrees(v), 6) for v in q],
                        approach=[int(s) for s in side],
                        seen_mm=None if seen is None else [round(1e3 * float(v), 4) for v in seen[0]],
                        yaw_deg=None if seen is None else round(math.degrees(seen[1]), 4),
                    )
                    if tick is not None:
                        tick()
        cell.hold(arm, moves.park_pose(c, arm), f"{ARMS[arm]} arm, identification done: park")
    for look in range(1, block_looks):
        cell.still(SIGHT_STILL, "looking at the block")
        note("block-look", look=look, **_block_fields(_look(cell)))
    return records


def visits(signs: np.ndarray) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """A pose's visits in turn: (visit, the side each joint comes from, the joints it moves). The whole arm from
    `signs`' sides, then from the others, then each again; then the wrist alone from each side in turn, the
    other joints keeping the side of their last move."""
    side = signs
    for visit in range(VISITS + WRIST_VISITS):
        if visit < VISITS:
            side = signs if visit % 2 == 0 else -signs
        else:
            side = np.where(WRIST, (-1.0) ** (visit - VISITS) * signs, side)
        yield visit, side, moved_joints(visit)


def moved_joints(visit: int) -> np.ndarray:
    """(5,) bool: the joints a pose's `visit` moves (a joint that moves lands with a fresh draw of its noise)."""
    return np.ones(5, bool) if visit < VISITS else WRIST


def draws(rows: Sequence[dict]) -> np.ndarray:
    """(n, 5) for each card record, which move each joint was last at: equal ids, the same draw of its noise
    (a look again without moving, and a wrist visit's held base, shoulder and elbow, share the last one's)."""
    per_pose = VISITS + WRIST_VISITS
    out = np.zeros((len(rows), 5), np.int64)
    for k, r in enumerate(rows):
        last = [max(u for u in range(r["visit"] + 1) if moved_joints(u)[j]) for j in range(5)]
        out[k] = r["pose"] * per_pose + np.array(last)
    return out


def sightings(poses: int) -> int:
    """How many sightings `identify` makes for `poses` poses per arm (a progress bar's total)."""
    return len(ARMS) * poses * (VISITS + 1 + WRIST_VISITS)


def _look(cell: Cell) -> tuple[np.ndarray, float] | None:
    """The block where it lies, or None where the camera does not find it (the real cell's senses raise)."""
    assert cell.senses is not None
    try:
        return cell.senses.block()
    except VisionError:
        return None


def _block_fields(block: tuple[np.ndarray, float] | None) -> dict:
    if block is None:
        return {"seen": False}
    xy, yaw = block
    return {"seen": True, "xy_mm": [round(1e3 * float(v), 4) for v in xy], "yaw_deg": round(math.degrees(yaw), 4)}


RECORDS = ("identify", "card", "block-look", "camera-model")  # the routine's own events in a log


def camera_record(model: CameraModel) -> dict:
    """The camera model the sightings were measured through, as a log record (a refit writes it again)."""
    return {
        "event": "camera-model",
        "position_m": [float(v) for v in model.position],
        "fovy_deg": math.degrees(model.fovy),
    }


def camera_of(config: CellConfig, records: Sequence[dict]) -> CameraModel | None:
    """The camera model a log's run measured through (None: the log does not say)."""
    for r in records:
        if r.get("event") == "camera-model":
            c = config.camera
            return CameraModel(int(c.width), int(c.height), math.radians(r["fovy_deg"]), np.array(r["position_m"]))
    return None


def read_log(path: str | Path) -> list[dict]:
    """The routine's records from a saved log (`identify.jsonl`: JSON lines, the cell's own events among them).

    ConfigError when the file is not there, a line is not JSON, or it holds no identification."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the identification log ({exc.strerror})") from None
    records = []
    for number, line in enumerate(lines, 1):
        try:
            record = json.loads(line) if line.strip() else None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}:{number}: not a JSON line ({exc.msg})") from None
        if isinstance(record, dict) and record.get("event") in RECORDS:
            records.append(record)
    if not any(r["event"] == "card" for r in records):
        raise ConfigError(f"{path}: no sighting of a gripper card (is it a `dualarm identify` log?)")
    return records


def fit_records(config: CellConfig, records: Sequence[dict]) -> Identified:
    """The identified cell from a run's records (live or read back from its log): `arm_fit.fit` of every
    parameter to every sighting, then the repeatability of the servos and the noise of the camera from the
    repeats. `config`: the cell the controller believed while it ran (the sent angles are its)."""
    by_arm: dict[int, list[dict]] = {0: [], 1: []}
    for r in records:
        if r.get("event") == "card" and r.get("seen_mm") is not None:
            by_arm[ARMS.index(r["arm"])].append(r)
    if sum(len(v) for v in by_arm.values()) < 8:
        raise DualarmError("identification needs sightings of the grippers: the camera saw fewer than 8")
    # The fit compares the card's centres: the reading less fiducial_to_grasp turned by the yaw the camera
    # read (a pitched, rolled card's read yaw strays from the arm's azimuth, and the offset with it).
    fiducial = np.asarray(config.markers.fiducial_to_grasp, float)
    data = []
    for arm, rows in by_arm.items():
        if not rows:
            continue
        sent = np.radians([r["sent_deg"] for r in rows])
        seen = 1e-3 * np.array([r["seen_mm"] for r in rows], float)
        centres = all(r.get("yaw_deg") is not None for r in rows)  # a log of before the yaw was kept: readings
        if centres:
            seen = seen - grasp_offset(fiducial, np.radians([r["yaw_deg"] for r in rows]))
        data.append(
            arm_fit.Sightings(
                arm=arm,
                sent=sent,
                approach=np.array([r["approach"] for r in rows], float),
                sag=arm_fit.gravity_sag(config, arm, sent),
                seen=seen,
                centres=centres,
                draws=draws(rows),
            )
        )
    seen_arms = {s.arm for s in data}
    free = [n for n in arm_fit.PARAMETERS if "." not in n or ARMS.index(n.split(".")[0]) in seen_arms]
    arms = [Arm.from_config(config, a) for a in range(len(ARMS))]
    centre = (float(config.camera.position[0]), float(config.camera.position[1]))
    # The repeats measure the servos' repeatability before the fit (the nominal arm's Jacobian is near enough
    # the fitted one's), and the fit weighs the sightings by it.
    camera, moved, pairs = _repeats(by_arm, arm_fit.Fit({}, {}, 0.0), arms, fiducial, data)
    fitted = arm_fit.fit(arms, fiducial, data, free, IDENTIFY_STD, centre, moved)
    return Identified(
        fit=fitted,
        move_noise=moved,
        # Each revisit pair is at least one degree of freedom of the noise's variance: a relative standard error
        # of at most 1 / sqrt(2 n) on its SD (5.6 % on 40 poses' 160 pairs; the fitted were 1.4-3.9 % off the drawn).
        move_noise_se=moved / math.sqrt(2 * max(pairs, 1)),
        sighting_noise=camera,
        block_noise=_block_noise(records),
        sightings=sum(len(s.sent) for s in data),
    )


def _repeats(
    by_arm: dict[int, list[dict]], fitted: arm_fit.Fit, arms: list[Arm], fiducial: np.ndarray, data: list
) -> tuple[float, float, int]:
    """(the camera's sighting noise, m per coordinate; the servos' repeatability, rad per joint per move; the
    revisit pairs that measured it).

    Two looks without a move differ by the camera's noise alone; two visits from the same side differ by
    it and by each joint's move noise, which the pose's Jacobian carries into the reading:
    E|d|^2 = 2 (sigma_move^2 trace(J J^T) + 3 sigma_cam^2)."""
    still, moved, gains = [], [], []
    for arm, rows in by_arm.items():
        if not rows:  # an arm whose card was never seen: the fit leaves its parameters out, and so does this
            continue
        by_key = {(r["pose"], r["visit"], r["look"]): np.array(r["seen_mm"]) * 1e-3 for r in rows}
        angles = fitted.true_angles(next(s for s in data if s.arm == arm))
        model = fitted.arm(arms[arm], arm)
        for r, q in zip(rows, angles, strict=True):
            if r["look"] == 1 and (r["pose"], 0, 0) in by_key:
                still.append(by_key[(r["pose"], 0, 1)] - by_key[(r["pose"], 0, 0)])
            # Revisits of the whole arm from the same side (a wrist visit moves two joints: not one of them).
            if 2 <= r["visit"] < VISITS and r["look"] == 0 and (r["pose"], r["visit"] - 2, 0) in by_key:
                moved.append(by_key[(r["pose"], r["visit"], 0)] - by_key[(r["pose"], r["visit"] - 2, 0)])
                at = arm_fit.sighted(model, fiducial, q)
                jac = np.stack([(arm_fit.sighted(model, fiducial, q + 1e-6 * e) - at) / 1e-6 for e in np.eye(5)], -1)
                gains.append(float(np.trace(jac @ jac.T)))
    camera = math.sqrt(np.mean(np.square(still)) / 2.0) if still else IDENTIFY_STD
    if not moved:
        return camera, 0.0, 0
    excess = np.mean(np.sum(np.square(moved), axis=1)) / 2.0 - 3.0 * camera**2
    return camera, math.sqrt(max(excess, 0.0) / np.mean(gains)), len(moved)


def _block_noise(records: Sequence[dict]) -> tuple[float, float]:
    looks = [r for r in records if r.get("event") == "block-look" and r.get("seen")]
    if len(looks) < 2:
        return 0.0, 0.0
    xy = 1e-3 * np.array([r["xy_mm"] for r in looks])
    yaw = np.radians([r["yaw_deg"] for r in looks])
    yaw = np.angle(np.exp(1j * (yaw - yaw[0])))
    return float(np.sqrt(np.mean(np.var(xy, axis=0, ddof=1)))), float(np.std(yaw, ddof=1))


def truth_of(believed: CellConfig, truth: CellConfig, table_height: float = 0.0) -> dict[str, float]:
    """The true values of the fit's parameters, reported units, for scoring a fit (never for making one):
    `truth` (the virtual cell as it is) against `believed` (the controller's file); `table_height` m, the
    table top above where the bases think (a preset's geometry.table_height_mm). The base's turn and the
    base servo's zero turn the arm about the same axis: the base zero's truth is their sum."""
    out: dict[str, float] = {}
    s, b = truth.physics.servo, believed.physics.servo
    us_per_rad = (truth.servos.pulse_max_us - truth.servos.pulse_min_us) / truth.servos.travel
    hysteresis = math.degrees(s.deadband_us / us_per_rad + s.backlash)
    for i, side in enumerate(ARMS):
        out[f"{side}.base_x_mm"] = 1e3 * (truth.bases[i].x - believed.bases[i].x)
        out[f"{side}.base_y_mm"] = 1e3 * (truth.bases[i].y - believed.bases[i].y)
        zeros = np.degrees(s.calibration_offset[i])  # absolute: the routine sends its angles uncorrected
        zeros[0] += math.degrees(truth.bases[i].yaw - believed.bases[i].yaw)
        for j, name in enumerate(JOINTS):
            out[f"{side}.servo_zero_deg.{name}"] = float(zeros[j])
            out[f"{side}.hysteresis_deg.{name}"] = hysteresis
        out[f"{side}.sag_scale"] = b.stiffness[1] / s.stiffness[1] - 1.0
    out["move_noise_deg"] = math.degrees(s.move_noise)
    for key in ("humerus", "forearm", "wrist_to_grasp"):
        out[f"{key}_mm"] = 1e3 * (getattr(truth.arm, key) - getattr(believed.arm, key))
    out["shoulder_height_mm"] = 1e3 * (truth.arm.shoulder_height - believed.arm.shoulder_height - table_height)
    return out


def write(
    out: Path, config: CellConfig, found: Identified, camera: CameraModel | None, truth: dict[str, float] | None
) -> dict:
    """DIR/cell.toml (`config`'s file with the identified values), DIR/preset.toml and DIR/report.json; the
    report: `fitted`, `stderr` (and `truth`, for scoring only, on a virtual cell) in reported units."""
    from dualarm_sim.cell.cell_file import with_values

    out.mkdir(parents=True, exist_ok=True)
    source = Path(config.source)
    try:
        text = source.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read the cell file to write the identified one from ({exc})") from None
    (out / "cell.toml").write_text(
        f"# Identified by `dualarm identify` from {found.sightings} sightings, on {source}.\n"
        + with_values(text, found.cell(config, camera), str(source)),
        encoding="utf-8",
    )
    (out / "preset.toml").write_text(found.preset(out.name or "identified", config), encoding="utf-8")
    fitted = {**found.fit.reported(), "move_noise_deg": found.repeatability}
    stderr = {**found.fit.reported("stderr"), "move_noise_deg": math.degrees(found.move_noise_se)}
    report: dict = {
        "fitted": {k: round(v, 4) for k, v in fitted.items()},
        "stderr": {k: round(v, 4) for k, v in stderr.items()},
        "sightings": found.sightings,
        "residual_rms_mm": round(1e3 * found.fit.residual_rms, 3),
        "sighting_noise_mm": round(1e3 * found.sighting_noise, 4),
        "block_noise": {
            "position_mm": round(1e3 * found.block_noise[0], 4),
            "yaw_deg": round(math.degrees(found.block_noise[1]), 4),
        },
        "files": {
            k: str(out / f) for k, f in (("cell", "cell.toml"), ("preset", "preset.toml"), ("log", "identify.jsonl"))
        },
    }
    if truth is not None:
        report["truth"] = {k: round(v, 4) for k, v in truth.items()}
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    return report
