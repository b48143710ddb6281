"""What the controller sees of the cell through its camera: the block, each gripper, the goal card.

The one place where frames become poses, for the real cell (`hardware.deploy`) and the simulator's
rendered sensing (`physics.sensing`) alike. A look takes a few frames of a scene at rest, measures each
through the camera model the controller believes (cell.toml's, or the one calibration fitted) and
averages what it measured; a frame the object is not found in is left out, and a look in which no frame
shows it is the last frame's `VisionError` (with that frame, for a person to look at), never a guess.

`camera` is anything with `read()` -> an RGB frame and `read_with_depth()` -> (RGB, depth in metres
along the optical axis): the RealSense driver, the virtual cell's camera, the simulator's.

`on_look(look)`, when set, sees every look as a `Look`: the last frame the object was found in and what
perception found there in pixels (the block's fitted outline, a card's corners), beside what the look
measured; a recording draws it on the frame (`dualarm_sim.experiments.overlays`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.perception.block import BlockDetector, Detection, VisionError, circular_mean, mean_detection
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.markers import (
    CARD_THICKNESS,
    GOAL_ID,
    GRIPPER_IDS,
    MarkerDetector,
    Sighting,
    card_in_space,
    card_on_table,
    grasp_offset,
)

OBSERVATION_FRAMES = 8  # frames of the settled block (the arms parked) averaged into the pose a policy sees
SIGHTING_FRAMES = 6  # frames of a gripper held still, averaged into one sighting (the closed loop's, calibration's)


@dataclass(frozen=True)
class Look:
    """One look, for a person to check: `what` was looked at ("block", "gripper", "goal"; `arm` for a
    gripper), `frame` (RGB: the last one the object was found in, else the last taken), `found` (what
    perception found in that frame, in the camera model's pixels: a block's `Detection` with its
    `outline_px`, a card's `Sighting`; None: found in no frame, `error` says why), and what the look
    measured from all its frames (`pose`: the block's mean `Detection`, a gripper's (grasp point xyz m, yaw),
    the goal's (xy m, yaw); None when refused), through `model`."""

    what: str
    arm: int | None
    frame: np.ndarray
    found: Detection | Sighting | None
    pose: Any
    model: CameraModel
    error: str | None = None


class Eye:
    """The block, the grippers and the goal, measured in frames of `camera` through `model` (default: the
    camera's own, `camera.model`); `on_look` sees every look."""

    def __init__(
        self,
        camera: Any,
        config: CellConfig,
        model: CameraModel | None = None,
        on_look: Callable[[Look], None] | None = None,
    ) -> None:
        self.camera, self.config = camera, config
        self.model = model if model is not None else camera.model
        self.blocks = BlockDetector(self.model, config)
        self.cards = MarkerDetector(self.model)
        self.on_look = on_look
        self._fiducial_to_grasp = np.asarray(config.markers.fiducial_to_grasp, float)

    def block(self, frames: int = OBSERVATION_FRAMES) -> tuple[Detection, int]:
        """(the block's pose: the mean of the frames it was found in, how many frames it was not)."""
        seen, shown = self._look("block", None, frames, self.blocks.detect, lambda found, _: found, depth=False)
        pose = mean_detection(seen)
        self._show("block", None, shown, pose)
        return pose, frames - len(seen)

    def gripper(self, arm: int, frames: int = SIGHTING_FRAMES) -> tuple[np.ndarray, float]:
        """(the arm's grasp point, xyz with z over the table, m; the gripper's yaw, rad), from its fiducial
        (the card's pose in colour and depth) and where the grasp point lies from the card."""
        seen, shown = self._look(
            "gripper",
            arm,
            frames,
            lambda frame: self.cards.find(frame, GRIPPER_IDS[arm]),
            lambda sighting, depth: card_in_space(self.model, sighting, depth),  # type: ignore[arg-type]  # depth=True
            depth=True,
        )
        yaw = circular_mean([y for _, y in seen])
        centre = np.mean([p for p, _ in seen], axis=0)
        pose = centre + grasp_offset(self._fiducial_to_grasp, yaw), yaw
        self._show("gripper", arm, shown, pose)
        return pose

    def goal(self, frames: int = OBSERVATION_FRAMES) -> tuple[np.ndarray, float]:
        """(the goal card's centre on the table, xy m; the yaw its printed rows point along, rad)."""
        seen, shown = self._look(
            "goal",
            None,
            frames,
            lambda frame: self.cards.find(frame, GOAL_ID),
            lambda sighting, _: card_on_table(self.model, sighting, CARD_THICKNESS),
            depth=False,
        )
        pose = np.mean([xy for xy, _ in seen], axis=0), circular_mean([y for _, y in seen])
        self._show("goal", None, shown, pose)
        return pose

    def _look(
        self,
        what: str,
        arm: int | None,
        frames: int,
        find: Callable[[np.ndarray], Any],
        measure: Callable[[Any, np.ndarray | None], Any],
        depth: bool,
    ) -> tuple[list, tuple[np.ndarray, Any]]:
        """(what `measure` makes of what `find` found, in each of `frames` frames it was found in; the last of
        those frames and what was found in it). Found in none: `on_look` sees the last frame, and it raises."""
        if frames < 1:
            raise ValueError(f"a look takes at least one frame, got {frames}")
        seen: list = []
        failed: VisionError | None = None
        shown: tuple[np.ndarray, Any] | None = None
        for _ in range(frames):
            frame, depth_frame = self.camera.read_with_depth() if depth else (self.camera.read(), None)
            if depth and depth_frame is None:  # deploy refuses a camera without depth at start: never here
                raise ValueError("this camera gives no depth frame, and a gripper's sighting needs one")
            try:
                found = find(frame)
                seen.append(measure(found, depth_frame))
                shown = frame, found
            except VisionError as exc:
                failed, exc.frame = exc, frame  # type: ignore[attr-defined]  # the others may still see it
        if shown is None:
            assert failed is not None
            self._show(what, arm, (frame, None), None, str(failed))
            raise failed
        return seen, shown

    def _show(
        self, what: str, arm: int | None, shown: tuple[np.ndarray, Any], pose: Any, error: str | None = None
    ) -> None:
        if self.on_look is not None:
            self.on_look(Look(what, arm, shown[0], shown[1], pose, self.model, error))
