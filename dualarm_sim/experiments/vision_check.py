"""`dualarm vision-check`: the perception library against the simulation's truth, on rendered frames.

Each drawn cell of a randomization preset (its camera off its nominal mount, its lens, light and
colours varied) is first calibrated as a user calibrates a real one (`perception.camera_fit.calibrate`,
the block put at marks, the depth camera's distance to the table), then shown random scenes: the
block somewhere on the table, the goal card somewhere else, each arm's gripper level over a random
point at a random height. Perception measures each through the calibrated camera; the truth only
scores it. An object that perception refuses is counted as refused where the truth says the camera
saw it whole (no arm in the way, inside the image), and otherwise is not counted at all.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dualarm_sim.config import ARMS, CellConfig
from dualarm_sim.errors import UnreachableError
from dualarm_sim.experiments.evaluation import median_p95
from dualarm_sim.perception.block import BlockDetector, VisionError
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.markers import (
    CARD_THICKNESS,
    GOAL_ID,
    GRIPPER_IDS,
    MarkerDetector,
    card_corners,
    card_in_space,
    card_on_table,
    card_side,
)
from dualarm_sim.physics.randomization import Preset
from dualarm_sim.physics.rendering import CellCamera, sees_block, visible
from dualarm_sim.physics.sensing import calibrated_camera
from dualarm_sim.physics.simulation import PhysicsCell, randomized_cell
from dualarm_sim.task import moves
from dualarm_sim.task.kinematics import angle_error
from dualarm_sim.task.workspace import Workspace, workspace_for

POSES_PER_CELL = 10  # scenes shown to each drawn cell: its composition and its calibration are the cost
GOAL_CLEARANCE = 0.07  # m between the goal card's centre and the block's: a card under the block is hidden


@dataclass
class Errors:
    """One object's errors over the scenes where the truth says it was seen whole."""

    position_mm: list[float] = field(default_factory=list)
    yaw_deg: list[float] = field(default_factory=list)
    refused: int = 0
    seen: int = 0  # scenes where the camera saw it whole
    where: list[tuple[float, float]] = field(default_factory=list)  # xy (m) of each measured pose, for the plot

    def summary(self, yaw: bool = True) -> dict:
        return {
            "position_mm": median_p95(self.position_mm),
            "yaw_deg": median_p95(self.yaw_deg) if yaw else None,
            "refused_rate": self.refused / self.seen if self.seen else None,
            "seen": self.seen,
        }


def vision_check(
    config: CellConfig, preset: Preset, poses: int, seed: int, on_pose: Callable[[], None] | None = None
) -> dict[str, Errors]:
    """Errors of the block, gripper and goal sightings over `poses` scenes of cells drawn from `preset`."""
    errors = {"block": Errors(), "gripper": Errors(), "goal": Errors()}
    rng = np.random.default_rng(seed)
    ws = workspace_for(config)
    pristine = PhysicsCell(config).scene  # compiled once: a variation that keeps the MJCF copies its model
    for first in range(0, poses, POSES_PER_CELL):
        variation = preset.draw(np.random.default_rng([seed, first]))
        cell = randomized_cell(config, variation, pristine)
        with CellCamera(cell, config, noise=variation, rng=np.random.default_rng([seed, first, 1])) as camera:
            believed = calibrated_camera(cell, config, camera)
            blocks, cards = BlockDetector(believed, config), MarkerDetector(believed)
            for _ in range(min(POSES_PER_CELL, poses - first)):
                _scene(cell, config, ws, rng)
                frame, depth = camera.read_with_depth()
                assert depth is not None  # asked for
                _score_block(cell, blocks, frame, errors["block"])
                _score_goal(cell, cards, believed, frame, errors["goal"])
                for arm in range(len(ARMS)):
                    _score_gripper(cell, cards, believed, frame, depth, arm, errors["gripper"])
                if on_pose is not None:
                    on_pose()
    return errors


def _scene(cell: PhysicsCell, config: CellConfig, ws: Workspace, rng: np.random.Generator) -> None:
    """The block, the goal card and both grippers at random poses (placed, not moved there: poses only)."""
    block = ws.points[rng.integers(ws.size)]
    cell.place_block(block, rng.uniform(-math.pi, math.pi))
    far = ws.points[np.linalg.norm(ws.points - block, axis=1) > GOAL_CLEARANCE]
    cell.place_goal(far[rng.integers(len(far))] + rng.uniform(-0.005, 0.005, 2), rng.uniform(-math.pi, math.pi))
    _, approach, clearance = moves.heights(config)
    low, high = approach, clearance + 0.05
    for arm in range(len(ARMS)):
        reach = ws.points[ws.reach[arm]]
        while True:  # a reachable level pose: a few draws at most
            try:
                q = moves.grasp_pose(config, arm, reach[rng.integers(len(reach))], rng.uniform(low, high))
                break
            except UnreachableError:
                continue
        cell.set_arm(arm, q)


def _score_block(cell: PhysicsCell, detector: BlockDetector, frame: np.ndarray, errors: Errors) -> None:
    truth = cell.block_pose()
    if not sees_block(cell, cell.truth, truth.xy):
        return
    errors.seen += 1
    try:
        seen = detector.detect(frame)
    except VisionError:
        errors.refused += 1
        return
    errors.position_mm.append(1e3 * float(np.linalg.norm(seen.xy - truth.xy)))
    errors.yaw_deg.append(math.degrees(float(angle_error(seen.yaw, truth.yaw, cell.config.task.block_symmetry))))
    errors.where.append(tuple(truth.xy))


def _score_goal(
    cell: PhysicsCell, detector: MarkerDetector, believed: CameraModel, frame: np.ndarray, errors: Errors
) -> None:
    xy, yaw = cell.goal_pose()
    side = card_side(cell.config.markers.goal_size)
    if not visible(cell, card_corners(xy, yaw, side, cell.goal_height()), cell.scene.goal_body):
        return
    errors.seen += 1
    try:
        found_xy, found_yaw = card_on_table(believed, detector.find(frame, GOAL_ID), CARD_THICKNESS)
    except VisionError:
        errors.refused += 1
        return
    errors.position_mm.append(1e3 * float(np.linalg.norm(found_xy - xy)))
    errors.yaw_deg.append(math.degrees(float(angle_error(found_yaw, yaw))))
    errors.where.append(tuple(xy))


def _score_gripper(
    cell: PhysicsCell,
    detector: MarkerDetector,
    believed: CameraModel,
    frame: np.ndarray,
    depth: np.ndarray,
    arm: int,
    errors: Errors,
) -> None:
    position, yaw = cell.fiducial_pose(arm)
    side = card_side(cell.config.markers.gripper_size)
    gripper = int(cell.model.geom_bodyid[cell.scene.fiducial_geoms[arm]])
    if not visible(cell, card_corners(position[:2], yaw, side, position[2]), gripper):
        return
    errors.seen += 1
    try:
        found, found_yaw = card_in_space(believed, detector.find(frame, GRIPPER_IDS[arm]), depth)
    except VisionError:
        errors.refused += 1
        return
    errors.position_mm.append(1e3 * float(np.linalg.norm(found - position)))
    errors.yaw_deg.append(math.degrees(float(angle_error(found_yaw, yaw))))
    errors.where.append(tuple(position[:2]))
