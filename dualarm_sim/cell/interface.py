"""One cell, two backends: what the controller drives, whether MuJoCo's cell or the real one.

A `Cell` is what the envs above it see of a cell: it makes one pick-and-place (open loop, or guided by
the camera when `guide` is set), corrects its moves by a hand-eye calibration (`calibrate_hand_eye`),
parks its arms, and looks through its `senses` (the block, a gripper, the goal card). Nothing above it
asks which cell it drives.

The moves are made here, once, for both backends: a backend only drives one arm to a segment's joint
targets and waits until it is still (`go`), holds still while the camera takes its frames (`still`),
and checks a planned move before its first segment is sent (`check`: the real cell's pulse limits).
The MuJoCo backend is `physics.simulation.PhysicsCell`; the real one, `hardware.real_cell.RealCell`
(the SSC-32 and the camera; the virtual cell is that same backend on a pty and a rendered camera).

The closed loop (`Guide`): the gripper hovers an approach height over the pick point; the camera sights its
fiducial (`Senses.gripper`) and the error is where the block was seen less the grasp point (over the place
point: the place point less the grasp point). The arm corrects by a joint-space step
(`kinematics.joint_correction`: damped least squares over base, shoulder and elbow, the wrist left alone)
computed on what the camera reads of the grasp point (`arm_fit.sighted`: the card of a pitched
gripper read as if level), and looks again just before the fingers close: at most `Guide.looks`
corrections at each end, none under `Guide.tolerance`. The step is in joint space, on those three joints
alone, because what is wrong on such an arm are its servos' zeros: turned back where they are, the
correction holds over every height of that end of the move, levels a gripper that shoulder and elbow
errors had pitched (a level-keeping step left it 6 deg nose up at 3 deg each, its card read 5 mm off),
and works past the edge of the nominal arm's reach, where a re-aimed IK target would not exist. The place
end starts from the pick end's correction (the same servos, off by the same), so a place point whose card
the camera cannot see is still corrected. What no top view can tell is a wrist pitch's zero error: the
card reads that tilt as a shift (3 deg: 2.5 mm). A correction the cell refuses ends that end's corrections.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from dualarm_sim.cell.arm_fit import sighted
from dualarm_sim.cell.self_calibration import HandEye, fit
from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.errors import DualarmError, RefusedMoveError, UnreachableError
from dualarm_sim.perception.eye import SIGHTING_FRAMES
from dualarm_sim.task import moves
from dualarm_sim.task.kinematics import Arm, base_yaw, joint_correction, wrap
from dualarm_sim.task.workspace import workspace_for

FRAME_RATE = 30.0  # Hz, the camera's frames that a sighting of a gripper held still averages


class Senses(Protocol):
    """What the controller can know of its cell: camera looks, each None where nothing was seen."""

    def block(self) -> tuple[np.ndarray, float] | None:
        """The block at rest on the table: (xy m, yaw rad)."""

    def gripper(self, arm: int) -> tuple[np.ndarray, float] | None:
        """The arm's gripper held still, read off its card: (the grasp point, x y and height over the table m;
        the card's yaw as read, rad). The grasp point is the card's centre plus cell.toml's fiducial_to_grasp
        turned by that yaw."""

    def goal(self) -> tuple[np.ndarray, float] | None:
        """The goal card on the table: (xy m, yaw rad)."""


@dataclass(frozen=True)
class Guide:
    """Camera-guided moves: the camera corrects the hovering gripper before it descends (`Cell.guide`)."""

    looks: int = 2  # sightings (and corrections) at most, over each end of a move
    tolerance: float = 0.002  # m: an error seen smaller than this is left alone


@dataclass(frozen=True)
class Move:
    """One pick-and-place as the controller made it (the MuJoCo backend adds what the block truly did)."""

    arm: int
    pick_xy: np.ndarray
    place_xy: np.ndarray  # where the block was sent
    turn: float  # rad the kinematic model says the move turns the block: phi_b(place) - phi_b(pick)
    looks: int  # corrections the guide made (0 when open loop)


class Cell(ABC):
    """A cell the controller drives. `config` is the cell it believes in (its IK, its pulse map); `senses`
    what it sees by; `guide` (None: open loop) and `hand_eye` (None: not calibrated) how it moves."""

    config: CellConfig
    senses: Senses | None = None
    guide: Guide | None = None
    hand_eye: list[HandEye] | None = None  # per arm, from calibrate_hand_eye

    # -- what a backend does -------------------------------------------------------------------

    @abstractmethod
    def go(self, arm: int, segment: moves.Segment, label: str) -> None:
        """Drive `arm` to the segment's joint targets and finger gap, and wait until it is still."""

    @abstractmethod
    def still(self, seconds: float, label: str) -> None:
        """Hold everything still for `seconds` (while the camera takes its frames)."""

    def check(self, arm: int, segments: list[moves.Segment]) -> None:  # noqa: B027  # most cells refuse nothing
        """Refuse a planned move before any of it is sent (the real cell: a pulse past a servo's limit)."""

    def place_block(self, xy: np.ndarray, yaw: float) -> None:
        """Put the block down at (xy, yaw) by hand, and let it settle (a person's perturbation)."""
        raise DualarmError("this cell cannot move the block by itself: a person puts it down")

    def place_goal(self, xy: np.ndarray, yaw: float) -> bool:
        """Lay the goal card at (xy, yaw): True where the cell lays it itself (a simulated cell), False where
        a person does (the real cell: the card lies where they put it)."""
        return False

    def true_block(self) -> tuple[np.ndarray, float] | None:
        """Where the block truly lies (xy, yaw), for scoring only; None where no one knows (the real cell)."""
        return None

    # -- what every cell does the same way -------------------------------------------------------

    def pick_and_place(self, arm: int, pick_xy: np.ndarray, place_xy: np.ndarray) -> Move:
        """One move of `arm` (the other parked): open loop, or guided by the camera over each end.

        UnreachableError: the exact IK has no pose for a point; a backend's own errors (a pulse past a
        limit, a serial fault, a diverging simulation) go through."""
        label = (
            f"{ARMS[arm]} arm, ({1e3 * pick_xy[0]:.0f}, {1e3 * pick_xy[1]:.0f}) -> "
            f"({1e3 * place_xy[0]:.0f}, {1e3 * place_xy[1]:.0f}) mm"
        )
        aims = (self._aimed(arm, pick_xy), self._aimed(arm, place_xy))
        known = self.known_zeros(arm)
        servos = -known if self.hand_eye is None else -known - self.hand_eye[arm].joints
        offsets = [servos, servos.copy()]  # hand-eye's, then the guide's joint corrections at each end

        def plan(corrections: list[np.ndarray]) -> list[moves.Segment]:
            return moves.pick_and_place(self.config, arm, *aims, corrections)

        segments = plan(offsets)
        try:
            self.check(arm, segments)
        except RefusedMoveError:
            if self.hand_eye is None and not known.any():
                raise
            # Corrected, a servo would go past its limit (an arm at the edge of its travel): move as the model
            # says, as past the edge of the reach.
            aims, offsets = (np.asarray(pick_xy, float), np.asarray(place_xy, float)), [np.zeros(5), np.zeros(5)]
            segments = plan(offsets)
            self.check(arm, segments)
        placing, looks = False, 0
        for k in range(len(segments)):
            segment = segments[k]  # by index: a correction re-plans the list, each segment keeping its place
            self.go(arm, segment, f"{label}, {segment.name}")
            placing = placing or segment.name == "close"
            if self.guide is not None and (segment.name == "lower" or (segment.name == "descend" and not placing)):
                # The camera looks before each descent, and once more before the fingers close: the
                # descent itself drifts when the shoulder and elbow are off. Placing, the block sits on
                # the table once down, so there is no second look.
                end = int(placing)
                looks += self._guide_end(
                    arm,
                    offsets,
                    end,
                    place_xy if placing else pick_xy,
                    segment,
                    f"{label}, looking over the {'place' if placing else 'pick'} point",
                    plan,
                )
                if segment.name == "descend":  # the pick end's last look: its servos' errors are the place end's too
                    offsets[1] = self._carried(arm, offsets, plan)
                segments = plan(offsets)  # re-aimed
                self.check(arm, segments)  # as the guide checked it: the move goes on with these
        base = np.array([self.config.bases[arm].x, self.config.bases[arm].y])  # where the controller thinks
        return Move(
            arm=arm,
            pick_xy=np.asarray(pick_xy, float),
            place_xy=np.asarray(place_xy, float),
            turn=float(wrap(base_yaw(base, place_xy) - base_yaw(base, pick_xy))),
            looks=looks,
        )

    def known_zeros(self, arm: int) -> np.ndarray:
        """(5,) rad each servo of `arm` turns past what it is sent, as the controller's cell file says (an
        identified cell's [physics.servo.calibration_offset_deg]; 0 in the nominal one): every move sends its
        joint angles less them."""
        return np.asarray(self.config.physics.servo.calibration_offset[arm], float)

    def hold(self, arm: int, q: np.ndarray, label: str) -> None:
        """Move `arm` to joint targets q, gripper open, and wait until it is still."""
        self.go(arm, self._held(arm, q), label)

    def _held(self, arm: int, q: np.ndarray) -> moves.Segment:
        """The segment `hold` sends for joint targets q: the angles less the cell file's known zeros."""
        return moves.Segment("hold", np.asarray(q, float) - self.known_zeros(arm), self.config.arm.gripper_opening)

    def park(self) -> None:
        """Both arms to the park pose, grippers open."""
        for arm in range(len(ARMS)):
            self.hold(arm, moves.park_pose(self.config, arm), f"{ARMS[arm]} arm, park")

    def calibrate_hand_eye(self, n: int, rng: np.random.Generator) -> list[HandEye]:
        """Hand-eye self-calibration: each arm holds its open gripper, level, at the clearance height over n
        points of its reach (drawn from rng); the camera sees where its grasp point really is;
        `self_calibration.fit` turns the joint angles and sightings into the arm's base shift and servo
        errors, and every later move is corrected by them (`hand_eye`). A point where the gripper is not
        seen is left out (the fit's prior holds an arm seen at few points, or none, near the nominal). The
        block stays where it lies: the gripper passes a clearance height above the toothpick's tip.
        Returns the two fitted models."""
        c = self.config
        ws = workspace_for(c)
        height = moves.heights(c)[2]  # the clearance height of every sweep
        assert self.senses is not None  # a cell that calibrates sees its grippers
        models = []
        for arm in range(len(ARMS)):
            points = ws.points[np.flatnonzero(ws.reach[arm])]
            held, seen = [], []
            for xy in points[rng.choice(len(points), size=min(n, len(points)), replace=False)]:
                pose = moves.grasp_pose(c, arm, xy, height)
                self.check(arm, [self._held(arm, pose)])  # what hold sends is what is checked
                self.hold(
                    arm, pose, f"{ARMS[arm]} arm, hand-eye calibration at ({1e3 * xy[0]:.0f}, {1e3 * xy[1]:.0f}) mm"
                )
                sighting = self.senses.gripper(arm)
                if sighting is not None:
                    held.append(pose)
                    seen.append(sighting[0])
            self.hold(arm, moves.park_pose(c, arm), "hand-eye calibration, back to park")
            models.append(
                fit(
                    Arm.from_config(c, arm),
                    np.asarray(c.markers.fiducial_to_grasp, float),
                    np.reshape(held, (-1, 5)),
                    np.reshape(seen, (-1, 3)),
                    arm,
                )
            )
        self.hand_eye = models
        return models

    # -- the guided move ------------------------------------------------------------------------

    def _aimed(self, arm: int, xy: np.ndarray) -> np.ndarray:
        """Where to aim the IK so the gripper reaches xy: the hand-eye calibration's base shift taken back when
        there is one and the corrected point is in reach, else xy itself."""
        xy = np.asarray(xy, float)
        if self.hand_eye is not None:
            aimed = self.hand_eye[arm].target(xy)
            try:
                for z in moves.heights(self.config):
                    moves.grasp_pose(self.config, arm, aimed, z)
                return aimed
            except UnreachableError:
                pass  # past the edge of the reach: aim where the model says
        return xy

    def _carried(
        self, arm: int, offsets: list[np.ndarray], plan: Callable[[list[np.ndarray]], list[moves.Segment]]
    ) -> np.ndarray:
        """The place end's joint correction: the pick end's (the same servos, off by the same), unless the move
        re-aimed with it is one the cell refuses; then the place end's own."""
        try:
            self.check(arm, plan([offsets[0], offsets[0]]))
        except RefusedMoveError:
            return offsets[1]
        return offsets[0].copy()

    def _guide_end(
        self,
        arm: int,
        offsets: list[np.ndarray],
        end: int,
        target: np.ndarray,
        segment: moves.Segment,
        label: str,
        plan: Callable[[list[np.ndarray]], list[moves.Segment]],
    ) -> int:
        """Visual servoing of one end of the move, the gripper where `segment` left it: up to `guide.looks`
        sightings of the gripper, each adding to that end's joint correction `offsets[end]` what moves it by
        the error seen, while the error exceeds `guide.tolerance`. Returns the corrections made.

        The camera (a depth camera, like the cell's RealSense) sights the grasp point in 3-D from the
        gripper's fiducial (`senses.gripper`). The error is `target` (the pick point where the block was
        seen, or the place point) less the grasp point: carried, the toothpick is in the fingers, under
        the grasp point; in height, where the gripper should be less where it is seen. A sighting that
        finds nothing ends the corrections. The step is `kinematics.joint_correction`'s over base, shoulder
        and elbow, the wrist left alone, on the camera's reading of the grasp point (`arm_fit.
        sighted`: a gripper pitched by shoulder and elbow zero errors reads 5 mm off at 6 deg). In joint
        space rather than a new target for the IK, it takes a servo's zero error back where it is: it holds
        over the heights of that end, levels the gripper again, and works past the nominal arm's reach.
        A correction the cell refuses (`check`: with the rest of the move it re-aims, past a
        servo's limits) is not made, and ends the corrections."""
        g, made = self.guide, 0
        assert g is not None and self.senses is not None  # called only with a guide, which needs senses
        meant = moves.heights(self.config)[0 if segment.name == "descend" else 1]
        model = Arm.from_config(self.config, arm)
        fiducial = np.asarray(self.config.markers.fiducial_to_grasp, float)

        known = self.known_zeros(arm)

        def reading(x: np.ndarray) -> np.ndarray:  # what the camera reads of the grasp point, x sent
            return sighted(model, fiducial, x + known)

        q = segment.q
        for _ in range(g.looks):
            self.still(SIGHTING_FRAMES / FRAME_RATE, label)  # still, while the camera takes its frames
            sighting = self.senses.gripper(arm)
            if sighting is None:
                break
            gripper = sighting[0]
            error = np.array([*(np.asarray(target, float) - gripper[:2]), meant - gripper[2]])
            if np.linalg.norm(error) <= g.tolerance:
                break
            dq = joint_correction(model, q, error, reading)
            correction = moves.Segment("correct", q + dq, segment.gap)
            corrected = [offsets[0] + dq * (end == 0), offsets[1] + dq * (end == 1)]
            try:
                self.check(arm, [correction])
                self.check(arm, plan(corrected))
            except RefusedMoveError:
                break
            offsets[end] = corrected[end]
            q = q + dq
            self.go(arm, correction, label)
            made += 1
        return made
