"""The real backend of the cell interface (`dualarm_sim.cell.interface.Cell`): the SSC-32's servos and the camera.

`RealCell` drives both arms through `ServoArms` (joint angles -> pulses through the calibration -> one
SSC-32 group move, waited for with Q, then given time to settle) and sees through `CameraSenses`
(`perception.eye.Eye` on the camera's frames, every look logged). The pick-and-place, its camera-guided
corrections and the hand-eye calibration are the interface's, the same code the simulator runs; a planned
move is checked whole against the calibrated pulse limits before its first segment is sent, and so is
every correction before it is sent.

Safety: the arms start from and end in the park pose (`start`, `finish`). After a fault
(`park_after_fault`) an arm caught in a move first goes up to the clearance height above the pick or place
point it was working at (keeping its grip), then both arms park, if the port still works; a park the
controller cannot confirm (no reply to Q) is waited out for its move time. While the arms park a further
Ctrl-C is deferred until they are parked, for up to PARK_TIMEOUT_S; past it one stops the park.

The virtual cell is this same backend on a pty and a rendered camera; its `hand` (the rig) puts the block
and the goal card down for a task, as a person does on the real cell, and its truth goes into the log.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from dualarm_sim.cell.interface import Cell, Move
from dualarm_sim.cell.self_calibration import HandEye
from dualarm_sim.config import ARMS
from dualarm_sim.perception.block import Detection, VisionError
from dualarm_sim.perception.eye import OBSERVATION_FRAMES, Eye
from dualarm_sim.task import moves
from dualarm_sim.task.kinematics import angle_error
from hardware.deploy.log import DeployLog, mm
from hardware.errors import HardwareError, MoveTimeoutError, ReplyError
from hardware.interrupts import deferred_interrupts
from hardware.servo_arms import ServoArms
from hardware.ssc32 import GroupMove

# s: a park (a rise, both arms home, each unconfirmed move waited out) takes seconds; one still going after a
# minute is stuck, and then a Ctrl-C must stop it again.
PARK_TIMEOUT_S = 60.0
PARK_DEFERRED = f"parking the arms: Ctrl-C deferred until they are parked (or {PARK_TIMEOUT_S:g} s have passed)"


class Hand(Protocol):
    """What stands in for the person at a virtual cell: it puts things down, and knows where they truly are."""

    def place_block(self, xy: np.ndarray, yaw: float) -> None: ...

    def place_goal(self, xy: np.ndarray, yaw: float) -> None: ...

    def truth(self) -> tuple[np.ndarray, float]: ...

    def grasp_truth(self, arm: int) -> np.ndarray: ...


# -- seeing ----------------------------------------------------------------------------------------


class Observer:
    """`average` frames of the block at rest -> its pose, through the perception the simulator senses with
    (`perception.eye.Eye.block`: the mean of the frames it is found in); each pose (or failure) logged, with
    the simulation's truth when known."""

    def __init__(
        self,
        eye: Eye,
        log: DeployLog,
        truth: Callable[[], tuple[np.ndarray, float]] | None = None,
        average: int = OBSERVATION_FRAMES,
    ):
        if average < 1:
            raise ValueError(f"an observation averages at least one frame, got {average}")
        self.eye, self.log, self.truth, self.average = eye, log, truth, average
        self.errors: list[tuple[float, float]] = []  # (position m, yaw rad) against the truth
        self.frames = self.observations = 0

    def __call__(self, what: str) -> Detection:
        self.observations += 1
        self.frames += self.average
        try:
            pose, refused = self.eye.block(self.average)
        except VisionError as exc:
            pose, failure = None, exc
        truth = self.truth() if self.truth is not None else None
        extra = (
            {}
            if truth is None
            else {
                "truth": {
                    "x_mm": round(1e3 * float(truth[0][0]), 3),
                    "y_mm": round(1e3 * float(truth[0][1]), 3),
                    "yaw_deg": round(math.degrees(truth[1]), 3),
                }
            }
        )
        if pose is None:
            self.log.write(
                "observe",
                what=what,
                ok=False,
                error=str(failure),
                frame=self._save(getattr(failure, "frame", None)),
                **extra,
            )
            raise failure
        if truth is not None:
            position = float(np.linalg.norm(pose.xy - truth[0]))
            yaw = float(angle_error(pose.yaw, truth[1], 2 * math.pi))
            self.errors.append((position, yaw))
            extra["error"] = {"position_mm": round(1e3 * position, 3), "yaw_deg": round(math.degrees(yaw), 3)}
        self.log.write(
            "observe",
            what=what,
            ok=True,
            frames=self.average - refused,
            failed_frames=refused,
            **pose.as_dict(),
            **extra,
        )
        return pose

    def _save(self, frame: np.ndarray | None) -> str | None:
        """The frame vision failed on, beside the log, for a person to look at."""
        if frame is None:
            return None
        try:
            from PIL import Image

            path = self.log.path.with_name(f"{self.log.path.stem}.frame{self.frames}.png")
            Image.fromarray(frame).save(path)
            return str(path)
        except (ImportError, OSError, ValueError):
            return None


class CameraSenses:
    """The cell interface's senses on the camera. A block not found is a fault (`VisionError`: the run
    stops and parks); a gripper or a goal card not found is None (a correction not made, the typed goal).

    `predict` (a dry run, nothing moves): only each episode's first look at the block is made (`episode`
    starts one); after a move the controller takes the kinematic model's prediction, and sees no gripper."""

    def __init__(self, eye: Eye, log: DeployLog, hand: Hand | None = None, predict: bool = False) -> None:
        self.eye, self.log, self.hand, self.predict = eye, log, hand, predict
        self.observer = Observer(eye, log, truth=hand.truth if hand is not None else None)
        self._looks = 0  # at the block, this episode

    def episode(self) -> None:
        self._looks = 0

    def block(self) -> tuple[np.ndarray, float] | None:
        self._looks += 1
        if self.predict and self._looks > 1:
            self.log.write("observe", what="predicted (dry run)", ok=True)
            return None
        seen = self.observer("start" if self._looks == 1 else "after move")
        return seen.xy, seen.yaw

    def gripper(self, arm: int) -> tuple[np.ndarray, float] | None:
        if self.predict:
            return None
        try:
            xyz, yaw = self.eye.gripper(arm)
        except VisionError as exc:
            self.log.write("sighting", arm=ARMS[arm], ok=False, error=str(exc))
            return None
        extra = {}
        if self.hand is not None:
            extra["error_mm"] = round(1e3 * float(np.linalg.norm(xyz - self.hand.grasp_truth(arm))), 3)
        self.log.write("sighting", arm=ARMS[arm], ok=True, xyz_mm=mm(xyz), yaw_deg=round(math.degrees(yaw), 2), **extra)
        return xyz, yaw

    def goal(self) -> tuple[np.ndarray, float] | None:
        try:
            xy, yaw = self.eye.goal()
        except VisionError as exc:
            self.log.write("goal", ok=False, error=str(exc))
            return None
        self.log.write("goal", ok=True, xy_mm=mm(xy), yaw_deg=round(math.degrees(yaw), 2))
        return xy, yaw


# -- the cell --------------------------------------------------------------------------------------


class RealCell(Cell):
    """The cell on `arms` (the SSC-32) and `senses` (the camera). `pause(seconds)` waits (the wall clock;
    the simulated one in virtual mode); `echo` tells the person a line; `hand`: the virtual cell's rig."""

    senses: CameraSenses

    def __init__(
        self,
        arms: ServoArms,
        senses: CameraSenses,
        log: DeployLog,
        pause: Callable[[float], None] = time.sleep,
        settle: float = moves.SETTLE,
        echo: Callable[[str], None] = print,
        hand: Hand | None = None,
    ) -> None:
        self.arms, self.config, self.senses, self.log = arms, arms.config, senses, log
        self.pause, self.settle, self.echo, self.hand = pause, settle, echo, hand
        self._gap: list[float | None] = [None, None]  # the finger gap each arm was last sent
        self._plan: tuple[int, list[moves.Segment]] | None = None  # the move being made: arm, its segments
        self._in_move: tuple[int, list[moves.Segment], int] | None = None  # arm, segments, segment reached
        self._sent = False  # whether any move reached the controller
        self._stopped: str | None = None  # how a park that a Ctrl-C past PARK_TIMEOUT_S stopped was told

    @property
    def connected(self) -> bool:
        return self.arms.driver.is_connected

    # -- the interface -------------------------------------------------------------------------

    def check(self, arm: int, segments: list[moves.Segment]) -> None:
        """Every pulse of the segments within the calibrated limits (LimitError), before any is sent."""
        for s in segments:
            self.arms.calibration.pulses(arm, s.q, s.gap)
        if len(segments) > 1:
            self._plan = (arm, segments)

    def go(self, arm: int, segment: moves.Segment, label: str) -> None:
        plan = self._plan
        reached = next((k for k, s in enumerate(plan[1]) if s is segment), None) if plan and plan[0] == arm else None
        if reached is not None:
            assert plan is not None  # found in it
            self._in_move = (arm, plan[1], reached)
        elif segment.name != "correct":  # a correction keeps the move's place; a hold is no move
            self._in_move = None
        self._send(arm, segment.q, segment.gap, segment.name)
        self.arms.wait()
        self.pause(segment.hold + self.settle)
        if reached is not None and plan is not None and reached == len(plan[1]) - 1:
            self._in_move = self._plan = None  # back at the park pose

    def still(self, seconds: float, label: str) -> None:
        self.pause(seconds)

    def pick_and_place(self, arm: int, pick_xy: np.ndarray, place_xy: np.ndarray) -> Move:
        self.log.write(
            "move",
            arm=ARMS[arm],
            pick_mm=mm(pick_xy),
            place_mm=mm(place_xy),
            guided=self.guide is not None,
            hand_eye=self.hand_eye is not None,
        )
        move = super().pick_and_place(arm, pick_xy, place_xy)
        if move.looks:
            self.log.write("guided", arm=ARMS[arm], corrections=move.looks)
        return move

    def calibrate_hand_eye(self, n: int, rng: np.random.Generator) -> list[HandEye]:
        self.log.write("hand-eye", points=n, status="started")
        models = super().calibrate_hand_eye(n, rng)
        self.log.write(
            "hand-eye",
            points=n,
            status="fitted",
            fitted=[
                {
                    "arm": ARMS[a],
                    "base_shift_mm": mm(m.shift),
                    "servo_zero_deg": [round(math.degrees(float(v)), 3) for v in m.params[2:]],
                }
                for a, m in enumerate(models)
            ],
        )
        return models

    def place_block(self, xy: np.ndarray, yaw: float) -> None:
        if self.hand is None:
            super().place_block(xy, yaw)
        else:
            self.hand.place_block(xy, yaw)

    def place_goal(self, xy: np.ndarray, yaw: float) -> bool:
        if self.hand is None:
            return False
        self.hand.place_goal(xy, yaw)
        return True

    # -- the park --------------------------------------------------------------------------------

    def park_pose(self, arm: int) -> np.ndarray:
        return moves.park_pose(self.config, arm)

    def start(self) -> None:
        """Connect and bring both arms to the park pose, gripper open."""
        self.arms.connect()
        driver = self.arms.driver
        self.log.write("connected", port=driver.config.port, firmware=driver.firmware)
        opened = self.config.arm.gripper_opening
        for arm in range(len(ARMS)):
            channels = self.arms.calibration.channels[arm]
            if all(driver.position(ch) is not None for ch in channels):
                self._send(arm, self.park_pose(arm), opened, "park")
            else:  # a servo without pulses: its first one moves it at its own speed (SSC32.home)
                move = self.arms.home(arm, self.park_pose(arm), opened)
                self._gap[arm], self._sent = opened, True
                self.log.write(
                    "command", kind="home", arm=ARMS[arm], segment="park", command=move.command.strip(), time_ms=None
                )
        self.arms.wait()
        self.pause(self.settle)

    def _send(self, arm: int, q: np.ndarray, gap: float, what: str) -> GroupMove:
        move = self.arms.write(arm, q, gap)
        self._gap[arm] = gap
        self._sent = True
        self.log.write(
            "command", kind="move", arm=ARMS[arm], segment=what, command=move.command.strip(), time_ms=move.time_ms
        )
        return move

    def park_after_fault(self) -> str:
        """Bring the arms to the park pose after a fault, if the port still works; a sentence on how it went.

        A park a Ctrl-C stopped is not started again: the person wants the arms left where they are."""
        if self._stopped is not None:
            return self._stopped
        if not self._sent:
            self.log.write("park", parked=False, reason="no move was sent")
            return "no move was sent"
        if not self.connected:
            self.log.write("park", parked=False, reason="the serial port is gone")
            return "the arms were NOT parked: the serial port is gone (check them before powering the servos again)"
        confirmed = True
        with deferred_interrupts(PARK_TIMEOUT_S, self._defer):
            try:
                for arm, q, what in self._park_steps():
                    last_gap = self._gap[arm]
                    gap = last_gap if last_gap is not None else self.config.arm.gripper_opening
                    move = self._send(arm, q, gap, what)
                    try:
                        self.arms.wait()
                    except (ReplyError, MoveTimeoutError) as exc:  # the move was sent: give it its time
                        confirmed = False
                        self.log.write("park", confirmed=False, reason=str(exc))
                        self.pause((move.time_ms or 0) / 1000.0 + 1.0)
                    self.pause(self.settle)
            except HardwareError as exc:
                self.log.write("park", parked=False, reason=str(exc))
                return f"parking the arms failed too ({exc})"
            except KeyboardInterrupt:  # past PARK_TIMEOUT_S: deferred_interrupts lets a Ctrl-C through
                return self._stop()
            self._in_move = self._plan = None
            holding = [
                ARMS[a] for a, g in enumerate(self._gap) if g is not None and g < 0.5 * self.config.arm.gripper_opening
            ]
            self.log.write("park", parked=True, confirmed=confirmed, holding=holding)
        return (
            "the arms were parked"
            + ("" if confirmed else " (the controller did not confirm the end of the moves)")
            + "".join(f"; the {arm} arm still holds the block, its gripper closed" for arm in holding)
        )

    def _park_steps(self) -> list[tuple[int, np.ndarray, str]]:
        """(arm, joint targets, what) of the park after a fault: an arm caught in a move first rises to the
        clearance height above the point it was working at, then both arms park, the moving one first."""
        steps = []
        if self._in_move is not None:
            arm, segments, reached = self._in_move
            names = [s.name for s in segments]
            if reached < len(segments) - 1:  # not already on its way back to the park pose
                # The segments that end at the clearance height above the pick and the place point.
                side = "pick" if reached < names.index("transfer") else "place"
                clear = segments[names.index("approach" if side == "pick" else "transfer")]
                steps.append((arm, clear.q, f"rise above the {side} point"))
        moving = [self._in_move[0]] if self._in_move is not None else []
        for arm in moving + [a for a in range(len(ARMS)) if a not in moving]:
            steps.append((arm, self.park_pose(arm), "park"))
        return steps

    def finish(self) -> str:
        """Park both arms (they normally are already), grippers open, and close the port; the park's sentence.

        A Ctrl-C past PARK_TIMEOUT_S stops the park: it is logged and the KeyboardInterrupt goes on."""
        with deferred_interrupts(PARK_TIMEOUT_S, self._defer):
            try:
                for arm in range(len(ARMS)):
                    self._send(arm, self.park_pose(arm), self.config.arm.gripper_opening, "park")
                self.arms.wait()
                self.pause(self.settle)
            except KeyboardInterrupt:
                self._stop()
                raise
            self.log.write("park", parked=True, confirmed=True, holding=[])
        self.arms.disconnect()
        return "the arms were parked"

    def _defer(self) -> None:
        self.log.write("interrupt", deferred=True, message=PARK_DEFERRED)
        self.echo(PARK_DEFERRED)

    def _stop(self) -> str:
        """A Ctrl-C past PARK_TIMEOUT_S stopped the park: logged; the sentence that tells it."""
        reason = f"a Ctrl-C after {PARK_TIMEOUT_S:g} s of parking stopped the park"
        self.log.write("park", parked=False, reason=reason)
        self._stopped = f"the arms were NOT parked: {reason} (check them before powering the servos again)"
        return self._stopped
