"""The one fit of an AL5A's errors from sightings of its gripper card: self-calibration's and identification's.

A sighting is the grasp point a top camera reads from a gripper's fiducial card (`perception.eye.Eye.gripper`,
which takes the card to lie level), the arm held at joint angles q sent to its servos. The model of a
sighting is the arm's kinematics with its errors added:

    q_true  = q + zero - approach * hysteresis / 2 + (1 + sag_scale) * sag(q)
    reading = the card's centre (true links, true base, q_true) + fiducial_to_grasp turned by the card's yaw

or, where the sightings give the card's centre itself (identification: the reading less fiducial_to_grasp
turned by the yaw the camera read), that centre alone. A card pitched and rolled, as identification's
poses hold it, reads its yaw degrees off the arm's azimuth (a tilted square through a perspective), and the
offset turned by that yaw moves the reading sideways: the way a base's zero and a wrist roll's zero move it.

`zero`: how far each servo turns past what it is sent (cell.toml's [physics.servo.calibration_offset_deg]);
`approach` (+1 / -1 per joint, 0: unknown): the side each joint came from, a servo stopping short by half
its deadband and its output trailing by half its gear lash (physics/servo.py), so `hysteresis` is deadband
plus lash; `sag`: the joints' deflection under the arm's own weight at cell.toml's servo stiffness
(`gravity_sag`), scaled by how much softer the true servos are. The card sits on the gripper servo's top,
47 mm over the roll axis: the wrist roll's zero moves the reading sideways, the wrist pitch's zero (with the
gripper pitched) along the arm.

Every parameter has a name (`left.servo_zero_deg.shoulder`, `humerus_mm`: the names `dualarm identify`
reports), a unit and a Gaussian prior of a badly calibrated hobby cell's scale. A fit frees a set of them
and solves the MAP least squares by Gauss-Newton; the prior holds a parameter the sightings say little
about near nominal, and the posterior covariance gives each parameter's standard error.

A sighting's error is mostly not the camera's: each servo lands within its repeatability of where it was
sent (about 1.1 deg, a hobby servo's), 3-5 mm at the card, and a joint held still between two sightings
keeps its error for both. Where the sightings say which move each joint last made (`draws`), the fit
weighs them by that covariance (`covariance`: generalised least squares), so that the sightings of one
held base count as one draw of its noise, not as many independent looks. Self-calibration
frees each arm's base position and its base, shoulder and elbow zeros; identification frees them all.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from dualarm_sim.config import ARMS, JOINTS, CellConfig
from dualarm_sim.perception.markers import grasp_offset
from dualarm_sim.task.kinematics import Arm, forward

MEASUREMENT_STD = 0.003  # m: the camera's noise on a sighting, with margin
# How far one joint's hysteresis may stray from the mean of the cell's joints (1 sigma): the cell's servos are
# one model bought together, their dead band one datasheet figure (an HS-422's 8 us), their gear lash alike.
# An assumption, not a published spread: at 1.1 deg of repeatability, ten minutes of sightings know each joint's
# own hysteresis to about 0.2 deg (docs/results.md section 12), and a joint 1 deg apart from the rest reads
# about half of it.
HYSTERESIS_ALIKE = math.radians(0.2)
_ITERATIONS = 20
_STEP = 1e-6  # the finite difference of the fit's Jacobian (SI units: m, rad)
_DEG, _MM = math.radians(1.0), 1e-3


@dataclass(frozen=True)
class Parameter:
    """One error the fit can free: its name, the factor from SI to the unit its name ends in, its prior sigma (SI)."""

    name: str
    unit: float  # SI per reported unit: 1e-3 for mm, pi/180 for deg, 1 for a scale
    prior: float


def _arm_parameters(side: str) -> list[Parameter]:
    zeros = [
        Parameter(f"{side}.servo_zero_deg.{j}", _DEG, s * _DEG)
        for j, s in zip(JOINTS, (2.5, 3.0, 3.0, 3.0, 3.0), strict=True)
    ]
    # Hysteresis: an HS-422's 8 us deadband is 0.72 deg (its datasheet); gear lash about as much again.
    lash = [Parameter(f"{side}.hysteresis_deg.{j}", _DEG, 1.5 * _DEG) for j in JOINTS]
    return [
        Parameter(f"{side}.base_x_mm", _MM, 0.006),
        Parameter(f"{side}.base_y_mm", _MM, 0.006),
        *zeros,
        *lash,
        Parameter(f"{side}.sag_scale", 1.0, 0.5),
    ]


# Both arms are one model (cell.toml has one [arm]): their link lengths and the shoulders' height over the
# table are the cell's, fitted from both arms' sightings at once.
# The camera's magnification across the table, about its optical axis: a calibration's focal length 1 % off
# reads a base 210 mm out 2 mm further out, and every link 1 % longer across but not in depth, which the
# depth camera measures on its own; so it parts from the links' lengths.
SHARED = [
    *(Parameter(f"{k}_mm", _MM, 0.004) for k in ("humerus", "forearm", "wrist_to_grasp", "shoulder_height")),
    Parameter("camera_scale_pct", 0.01, 0.01),
]
PARAMETERS: dict[str, Parameter] = {p.name: p for p in [*_arm_parameters(ARMS[0]), *_arm_parameters(ARMS[1]), *SHARED]}

# What `Cell.calibrate_hand_eye` fits per arm: the base's shift and the three servos that place the gripper.
HAND_EYE = ("base_x_mm", "base_y_mm", "servo_zero_deg.base", "servo_zero_deg.shoulder", "servo_zero_deg.elbow")


@dataclass(frozen=True)
class Sightings:
    """One arm's sightings: the joint angles sent (n, 5), the side each joint came from (n, 5: +1 from below,
    -1 from above, 0 not known), its joints' sag at nominal stiffness (n, 5 rad; zeros: not modelled) and the
    grasp points the camera read (n, 3: x, y, height over the table, m), or with `centres` the centres of
    the card it read them off."""

    arm: int
    sent: np.ndarray
    approach: np.ndarray
    sag: np.ndarray
    seen: np.ndarray
    centres: bool = False
    draws: np.ndarray | None = None  # (n, 5) which move of each joint a sighting saw: equal ids share its noise

    def read(self, arm: Arm, fiducial_to_grasp: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(..., 3) what these sightings read of `arm` at joint angles q: the card's centre, or the grasp point."""
        return (card_centre if self.centres else sighted)(arm, fiducial_to_grasp, q)

    @classmethod
    def bare(cls, arm: int, sent: np.ndarray, seen: np.ndarray) -> Sightings:
        """Sightings with no approach side and no sag known (self-calibration's)."""
        sent = np.reshape(np.asarray(sent, float), (-1, 5))
        return cls(arm, sent, np.zeros_like(sent), np.zeros_like(sent), np.reshape(np.asarray(seen, float), (-1, 3)))


@dataclass(frozen=True)
class Fit:
    """The fitted errors (SI, against the nominal arm), their standard errors, and the residual after the fit."""

    values: dict[str, float]
    stderr: dict[str, float]
    residual_rms: float  # m, over every coordinate of every sighting
    centre: tuple[float, float] = (0.0, 0.0)  # the camera's optical axis on the table (xy m): its scale's centre

    def get(self, name: str) -> float:
        return self.values.get(name, 0.0)

    def reported(self, which: str = "values") -> dict[str, float]:
        """The fitted values (or `stderr`) in the units their names end in (mm, deg, a scale)."""
        source = self.values if which == "values" else self.stderr
        return {k: v / PARAMETERS[k].unit for k, v in source.items()}

    def arm(self, nominal: Arm, arm: int) -> Arm:
        """The arm as the fit found it: its base moved, its links and shoulder height corrected."""
        side, g = ARMS[arm], self.get
        return replace(
            nominal,
            base_xy=nominal.base_xy + np.array([g(f"{side}.base_x_mm"), g(f"{side}.base_y_mm")]),
            humerus=nominal.humerus + g("humerus_mm"),
            forearm=nominal.forearm + g("forearm_mm"),
            wrist_to_grasp=nominal.wrist_to_grasp + g("wrist_to_grasp_mm"),
            shoulder_height=nominal.shoulder_height + g("shoulder_height_mm"),
        )

    def zeros(self, arm: int) -> np.ndarray:
        """(5,) rad each servo turns past what it is sent."""
        return np.array([self.get(f"{ARMS[arm]}.servo_zero_deg.{j}") for j in JOINTS])

    def hysteresis(self, arm: int) -> np.ndarray:
        """(5,) rad between a joint approached from below and from above."""
        return np.array([self.get(f"{ARMS[arm]}.hysteresis_deg.{j}") for j in JOINTS])

    def true_angles(self, s: Sightings) -> np.ndarray:
        """(n, 5) the joint angles the arm truly stood at, by the fit."""
        scale = 1.0 + self.get(f"{ARMS[s.arm]}.sag_scale")
        return s.sent + self.zeros(s.arm) - 0.5 * s.approach * self.hysteresis(s.arm) + scale * s.sag

    def predicted(self, nominal: Arm, fiducial_to_grasp: np.ndarray, s: Sightings) -> np.ndarray:
        """(n, 3) what the camera reads of the arm's gripper at the sightings' poses, by the fit."""
        seen = s.read(self.arm(nominal, s.arm), fiducial_to_grasp, self.true_angles(s))
        centre = np.asarray(self.centre, float)
        seen[..., :2] = centre + (seen[..., :2] - centre) * (1.0 + self.get("camera_scale_pct"))
        return seen


def sighted(arm: Arm, fiducial_to_grasp: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The grasp point (..., 3: x, y, height over the table) that a sighting of the gripper's fiducial reports
    for joint angles q (..., 5): the card's centre plus `fiducial_to_grasp` turned by the card's yaw only,
    taken as the arm's azimuth (`Eye.gripper` reads it so off a level card); off the true grasp point where
    the gripper pitches or rolls off level."""
    azimuth = arm.facing + np.asarray(q, float)[..., 0]
    return card_centre(arm, fiducial_to_grasp, q) + grasp_offset(fiducial_to_grasp, azimuth)


def card_centre(arm: Arm, fiducial_to_grasp: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The centre of the gripper's card (..., 3: x, y, height over the table) for joint angles q (..., 5)."""
    q = np.asarray(q, float)
    grasp = forward(arm, q)["grasp"]
    pitch, roll = q[..., 1] + q[..., 2] + q[..., 3], q[..., 4]
    fx, fy, fz = np.asarray(fiducial_to_grasp, float)
    # The card sits at grasp - (fx, fy, fz) in the gripper's frame (x forward, z up), turned by the roll about
    # x, then by the pitch.
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    across = -(fy * cr - fz * sr)  # the card's offset across the gripper, rolled
    up = -(fy * sr + fz * cr)  # ... and up it
    radial = -fx * cp - up * sp  # pitched about the gripper's y axis: nose up is positive
    height = -fx * sp + up * cp
    azimuth = arm.facing + q[..., 0]
    c, s = np.cos(azimuth), np.sin(azimuth)
    return grasp + np.stack([radial * c - across * s, radial * s + across * c, height], -1)


def gravity_sag(config: CellConfig, arm: int, q: np.ndarray) -> np.ndarray:
    """(n, 5) rad each joint of `arm` gives way under the arm's weight, held at q (n, 5) by servos of cell.toml's
    stiffness: the position actuator's torque kp (setpoint - q) balancing gravity (the AL5A's masses in
    assets/al5a/al5a.xml)."""
    import mujoco

    from dualarm_sim.physics.cell_scene import compile_cell

    scene = compile_cell(config)
    data = mujoco.MjData(scene.model)
    kp = np.asarray(config.physics.servo.stiffness, float)
    out = []
    for row in np.reshape(np.asarray(q, float), (-1, 5)):
        data.qpos[scene.joint_qpos[arm]] = row
        mujoco.mj_forward(scene.model, data)
        out.append(-data.qfrc_bias[scene.joint_dof[arm]] / kp)
    return np.reshape(out, (-1, 5))


def _prior_rows(names: Sequence[str]) -> np.ndarray:
    """The prior as least-squares rows over the parameters `names`: each parameter's own sigma, and the
    hysteresis of every joint within HYSTERESIS_ALIKE of the joints' mean."""
    rows = np.diag([1.0 / PARAMETERS[n].prior for n in names])
    lash = np.array([".hysteresis_deg." in n for n in names], float)
    if lash.sum() > 1:
        rows = np.vstack([rows, (np.diag(lash) - np.outer(lash, lash) / lash.sum())[lash > 0] / HYSTERESIS_ALIKE])
    return rows


def covariance(
    arm: Arm, fiducial_to_grasp: np.ndarray, s: Sightings, camera_std: float, move_noise: float
) -> np.ndarray:
    """(3n, 3n) the covariance of one arm's n sightings (rows x, y, height of each in turn): the camera's
    `camera_std` on every coordinate, and each joint's `move_noise` (rad, 1 sigma per move) carried through
    the pose's Jacobian into every sighting that saw the same move of that joint (`s.draws`)."""
    n = len(s.sent)
    cov = camera_std**2 * np.eye(3 * n)
    if move_noise <= 0.0 or s.draws is None:
        return cov
    q = s.sent + s.sag  # near enough the true angles for a Jacobian: the errors are a few degrees
    at = s.read(arm, fiducial_to_grasp, q)
    for j, step in enumerate(_STEP * np.eye(5)):
        v = (s.read(arm, fiducial_to_grasp, q + step) - at) / _STEP  # (n, 3) the reading per radian of joint j
        same = s.draws[:, j, None] == s.draws[None, :, j]
        shared = same[:, None, :, None] * v[:, :, None, None] * v[None, None, :, :]  # (n, 3, n, 3)
        cov += move_noise**2 * shared.reshape(3 * n, 3 * n)
    return cov


def fit(
    arms: Sequence[Arm],
    fiducial_to_grasp: np.ndarray,
    sightings: Sequence[Sightings],
    free: Sequence[str],
    measurement_std: float = MEASUREMENT_STD,
    centre: tuple[float, float] = (0.0, 0.0),
    move_noise: float = 0.0,
) -> Fit:
    """The MAP fit of the `free` parameters (names in PARAMETERS) to every arm's sightings; the rest stay 0.

    `arms`: the nominal arms (left, right), as the controller believes them. Each arm's sightings are weighed
    by their `covariance`: the camera's `measurement_std`, and where `move_noise` (rad) is given and the
    sightings carry their `draws`, the servos' repeatability shared by the sightings of one move. The
    standard errors are the posterior's, scaled up where the weighed residual is larger than that
    covariance says (an honest spread when the model leaves something out). `centre`: where the camera's
    optical axis meets the table (xy m)."""
    names = list(free)
    prior = _prior_rows(names)
    fiducial = np.asarray(fiducial_to_grasp, float)
    used = [s for s in sightings if len(s.sent)]
    seen = np.concatenate([s.seen.ravel() for s in used]) if used else np.zeros(0)
    # Whitening each arm's rows by the inverse of its covariance's Cholesky factor turns the weighed fit into
    # ordinary least squares.
    whiten = [
        np.linalg.inv(np.linalg.cholesky(covariance(arms[s.arm], fiducial, s, measurement_std, move_noise)))
        for s in used
    ]
    rows = np.cumsum([0, *(s.seen.size for s in used)])

    def weighed(x: np.ndarray) -> np.ndarray:
        return np.concatenate([w @ x[rows[g] : rows[g + 1]] for g, w in enumerate(whiten)]) if used else x

    # An arm's own parameter moves only its sightings: its Jacobian column is zero over the other arm's.
    owners = [ARMS.index(n.split(".")[0]) if "." in n else None for n in names]

    def predicted(theta: np.ndarray, only: int | None = None) -> list[np.ndarray | None]:
        model = Fit(dict(zip(names, theta, strict=True)), {}, 0.0, centre)
        return [
            model.predicted(arms[s.arm], fiducial, s).ravel() if only is None or s.arm == only else None for s in used
        ]

    def whole(parts: list[np.ndarray | None]) -> np.ndarray:
        return np.concatenate([p for p in parts if p is not None]) if used else np.zeros(0)

    theta = np.zeros(len(names))
    jac = np.zeros((len(seen), len(names)))
    for _ in range(_ITERATIONS):
        base = predicted(theta)
        at = whole(base)
        jac = np.zeros((len(seen), len(names)))
        for k, e in enumerate(np.eye(len(names))):
            for g, moved in enumerate(predicted(theta + _STEP * e, owners[k])):
                if moved is not None:
                    jac[rows[g] : rows[g + 1], k] = (moved - base[g]) / _STEP
        a = np.vstack([weighed(jac), prior])
        b = np.concatenate([weighed(seen - at), -prior @ theta])
        step, *_ = np.linalg.lstsq(a, b, rcond=None)
        theta = theta + step
        if np.abs(step).max() < 1e-8:  # m or rad: far below anything a sighting shows
            break
    residual = seen - whole(predicted(theta))
    rms = float(np.sqrt(np.mean(residual**2))) if len(residual) else 0.0
    dof = max(len(residual) - len(names), 1)
    scale = max(1.0, float(np.sum(weighed(residual) ** 2) / dof)) if len(residual) else 1.0
    weighed_jac = weighed(jac)
    posterior = np.linalg.pinv(weighed_jac.T @ weighed_jac / scale + prior.T @ prior)
    stderr = np.sqrt(np.clip(np.diag(posterior), 0.0, None))
    return Fit(
        dict(zip(names, theta.tolist(), strict=True)),
        dict(zip(names, stderr.tolist(), strict=True)),
        rms,
        centre,
    )
