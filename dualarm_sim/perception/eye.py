"""What the controller sees of the cell through its camera: the block, each gripper, the goal card.

The one place where frames become poses, for the real cell (`hardware.deploy`) and the simulator's
rendered sensing (`physics.sensing`) alike. A look takes a few frames of a scene at rest, measures each
through the camera model the controller believes (cell.toml's, or the one calibration fitted) and
averages what it measured; a frame the object is not found in is left out, and a look in which no frame
shows it is the last frame's `VisionError` (with that frame, for a person to look at), never a guess.

`camera` is anything with `read()` -> an RGB frame and `read_with_depth()` -> (RGB, depth in metres
along the optical axis): the RealSense driver, the virtual cell's camera, the simulator's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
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
    card_in_space,
    card_on_table,
)

OBSERVATION_FRAMES = 8  # frames of the settled block (the arms parked) averaged into the pose a policy sees
SIGHTING_FRAMES = 6  # frames of a gripper held still, averaged into one sighting (the closed loop's, calibration's)


class Eye:
    """The block, the grippers and the goal, measured in frames of `camera` through `model` (default: the
    camera's own, `camera.model`)."""

    def __init__(self, camera: Any, config: CellConfig, model: CameraModel | None = None) -> None:
        self.camera, self.config = camera, config
        self.model = model if model is not None else camera.model
        self.blocks = BlockDetector(self.model, config)
        self.cards = MarkerDetector(self.model)
        self._fiducial_to_grasp = np.asarray(config.markers.fiducial_to_grasp, float)

    def block(self, frames: int = OBSERVATION_FRAMES) -> tuple[Detection, int]:
        """(the block's pose: the mean of the frames it was found in, how many frames it was not)."""
        seen = self._look(frames, lambda frame, _: self.blocks.detect(frame), depth=False)
        return mean_detection(seen), frames - len(seen)

    def gripper(self, arm: int, frames: int = SIGHTING_FRAMES) -> tuple[np.ndarray, float]:
        """(the arm's grasp point, xyz with z over the table, m; the gripper's yaw, rad), from its fiducial
        (the card's pose in colour and depth) and where the grasp point lies from the card."""
        seen = self._look(
            frames,
            lambda frame, depth: card_in_space(self.model, self.cards.find(frame, GRIPPER_IDS[arm]), depth),
            depth=True,
        )
        yaw = circular_mean([y for _, y in seen])
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy, dz = self._fiducial_to_grasp
        centre = np.mean([p for p, _ in seen], axis=0)
        return centre + np.array([c * dx - s * dy, s * dx + c * dy, dz]), yaw

    def goal(self, frames: int = OBSERVATION_FRAMES) -> tuple[np.ndarray, float]:
        """(the goal card's centre on the table, xy m; the yaw its printed rows point along, rad)."""
        seen = self._look(
            frames,
            lambda frame, _: card_on_table(self.model, self.cards.find(frame, GOAL_ID), CARD_THICKNESS),
            depth=False,
        )
        return np.mean([xy for xy, _ in seen], axis=0), circular_mean([y for _, y in seen])

    def _look(self, frames: int, measure: Callable[..., Any], depth: bool) -> list:
        if frames < 1:
            raise ValueError(f"a look takes at least one frame, got {frames}")
        seen: list = []
        failed: VisionError | None = None
        for _ in range(frames):
            frame, depth_frame = self.camera.read_with_depth() if depth else (self.camera.read(), None)
            if depth and depth_frame is None:  # deploy refuses a camera without depth at start: never here
                raise ValueError("this camera gives no depth frame, and a gripper's sighting needs one")
            try:
                seen.append(measure(frame, depth_frame))
            except VisionError as exc:
                failed, exc.frame = exc, frame  # type: ignore[attr-defined]  # the others may still see it
        if not seen:
            assert failed is not None
            raise failed
        return seen
