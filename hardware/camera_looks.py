"""What perception sees through a camera, frame by frame: the block, the goal card and each gripper's card.

`dualarm look` runs it on a live camera, or offline on a recording of a real session (`deploy
--camera-record FILE`, replayed with `--camera bag:FILE`): every frame through the same perception the
deploy loop measures with (`Eye`), one frame per look, so that a failed run's frames can be looked at
again after the cell is packed away.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from itertools import count
from typing import Any

import numpy as np

from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.eye import Eye
from hardware.camera import Camera, RecordingEndedError

OBJECTS = ("block", "goal", *ARMS)


class _Still:
    """One frame (and its depth frame) as a camera that always gives it: a look at a single frame."""

    def __init__(self, colour: np.ndarray, depth: np.ndarray | None, model: CameraModel):
        self.colour, self.depth, self.model = colour, depth, model

    def read(self) -> np.ndarray:
        return self.colour

    def read_with_depth(self) -> tuple[np.ndarray, np.ndarray | None]:
        return self.colour, self.depth


def looks(camera: Camera, config: CellConfig, frames: int | None = None) -> Iterator[dict[str, Any]]:
    """Per frame: each object's pose (mm, deg) or why it was not measured; `frames` None: to a recording's end."""
    still = _Still(np.empty(0), None, camera.model)
    eye = Eye(still, config)  # its detectors made once, each frame shown to it in turn
    for index in count() if frames is None else range(frames):
        try:
            still.colour, still.depth = camera.read_with_depth()
        except RecordingEndedError:
            return
        yield {"frame": index, **{name: _measure(name, eye, still.depth is not None) for name in OBJECTS}}


def _measure(name: str, eye: Eye, depth: bool) -> dict[str, Any]:
    """One object's pose in the eye's one frame, or why it was not measured."""
    try:
        if name == "block":
            seen = eye.block(1)[0]
            return _pose(seen.xy, seen.yaw)
        if name == "goal":
            return _pose(*eye.goal(1))
        if not depth:
            return {"error": "the camera gives no depth (a gripper's card is measured in depth)"}
        return _pose(*eye.gripper(ARMS.index(name), 1))
    except VisionError as exc:
        return {"error": str(exc)}


def _pose(position: np.ndarray, yaw: float) -> dict[str, float]:
    names = ("x_mm", "y_mm", "z_mm")[: len(position)]
    return {
        **{k: round(1e3 * float(v), 3) for k, v in zip(names, position, strict=True)},
        "yaw_deg": round(math.degrees(yaw), 3),
    }
