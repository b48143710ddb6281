"""What the simulated controller knows of its cell: the block, the grippers and the goal, as a camera sees them.

Every decision of the simulated controller (the policy's observation, the closed loop's corrections,
hand-eye calibration, the goal) goes through a `SimulatedSenses` (the cell interface's `Senses`); the
truth only scores what it saw.

- `RenderedSenses` (sensing "rendered"): frames of the true (randomized) cell's camera, with the
  variation's camera noise, measured by the perception library (`perception.eye.Eye`, the same code the
  real cell's deploy runs) through the camera model the controller believes: cell.toml's, refined by
  calibrating the camera first as a user does (`calibrated_camera`, once per cell).
- `ModelSenses` (sensing "model"): the truth plus errors drawn from a `SensingModel` fitted to the
  rendered path: the fast way for large evaluations.

Both log each look's error against the truth (`errors`, per sense: (3,) SI vectors, None for a refused
look) and whether the true camera had the object inside its image (`in_view`), which `dualarm
fit-sensing` fits the model to and evaluations report. Outside the image nothing is seen, by either. As on
the real cell, a block not seen is a `VisionError` (the episode stops); a gripper or goal card not seen is None.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.perception.block import VisionError
from dualarm_sim.perception.camera_fit import calibrate, marks
from dualarm_sim.perception.camera_model import CameraModel, block_in_view
from dualarm_sim.perception.eye import Eye, Look
from dualarm_sim.perception.markers import card_corners, card_side
from dualarm_sim.physics.rendering import CellCamera
from dualarm_sim.sensing.sensing_model import SENSES, SENSING, SensingModel
from dualarm_sim.task.kinematics import wrap

if TYPE_CHECKING:
    from dualarm_sim.physics.randomization import Variation
    from dualarm_sim.physics.simulation import PhysicsCell

T = TypeVar("T")

CALIBRATION_MARKS = 9
_CALIBRATIONS: OrderedDict = OrderedDict()  # calibration_key -> the fitted camera: a cell is calibrated once
_MAX_CALIBRATIONS = 512


def check_sensing(sensing: str) -> str:
    if sensing not in SENSING:
        raise ValueError(f"unknown sensing {sensing!r}; choose one of {', '.join(SENSING)}")
    return sensing


class SimulatedSenses:
    """Looks at the physics cell `cell`; subclasses say how (`_block`, `_gripper`, `_goal`)."""

    renders = False  # does it look at frames (which show for themselves what is out of view)?

    def __init__(self, cell: PhysicsCell) -> None:
        self.cell = cell
        self.errors: dict[str, list[np.ndarray | None]] = {sense: [] for sense in SENSES}
        self.in_view: dict[str, list[bool]] = {sense: [] for sense in SENSES}
        self._truth_camera = CameraModel.from_config(cell.truth)  # where the camera really is, and its lens

    def block(self) -> tuple[np.ndarray, float]:
        """The block at rest on the table: (xy m, yaw rad). A block not seen is a `VisionError`, as on the real
        cell (`hardware.real_cell.CameraSenses`: the run stops)."""
        truth = self.cell.block_pose()
        inside = block_in_view(self._truth_camera, self.cell.truth.block.size, truth.xy)
        try:
            if not (inside or self.renders):
                raise VisionError("no block in the frame: it lies outside the camera's image")
            seen = self._block()
        except VisionError:
            self._log("block", None, (*truth.xy, truth.yaw), inside, yaw=True)
            raise
        self._log("block", (*seen[0], seen[1]), (*truth.xy, truth.yaw), inside, yaw=True)
        return seen

    def gripper(self, arm: int) -> tuple[np.ndarray, float] | None:
        """The arm's grasp point as the camera reads it off the fiducial card, held still, (x, y, height over the
        table) m, and the card's yaw as read; None when not seen. The error is against a perfect camera's
        reading of the card (`PhysicsCell.gripper_reading`): how a pitched gripper reads is geometry, not the
        camera's error."""
        truth = self.cell.gripper_reading(arm)
        centre, yaw = self.cell.fiducial_pose(arm)
        inside = self._card_in_view(centre[:2], yaw, self.cell.config.markers.gripper_size, centre[2])
        seen = self._gripper(arm) if inside or self.renders else None
        self._log("gripper", None if seen is None else seen[0], truth, inside, yaw=False)
        return seen

    def goal(self) -> tuple[np.ndarray, float] | None:
        """The goal card on the table: (xy m, yaw rad), or None when it is not seen."""
        xy, yaw = self.cell.goal_pose()
        inside = self._card_in_view(xy, yaw, self.cell.config.markers.goal_size, self.cell.goal_height())
        seen = self._goal() if inside or self.renders else None
        self._log("goal", None if seen is None else (*seen[0], seen[1]), (*xy, yaw), inside, yaw=True)
        return seen

    def _card_in_view(self, xy: np.ndarray, yaw: float, size: float, z: float) -> bool:
        camera = self._truth_camera
        return bool(camera.in_view(camera.project(card_corners(xy, yaw, card_side(size), z))).all())

    @property
    def rng(self) -> np.random.Generator:
        """What the looks draw their noise from (a move run again after a divergence restores it)."""
        raise NotImplementedError

    def close(self) -> None:
        """Free what the senses hold (a renderer)."""

    def _log(self, sense: str, seen: Any, truth: Any, inside: bool, yaw: bool) -> None:
        self.in_view[sense].append(bool(inside))
        if seen is None:
            self.errors[sense].append(None)
            return
        error = np.asarray(seen, float) - np.asarray(truth, float)
        if yaw:
            error[2] = float(wrap(error[2]))
        self.errors[sense].append(error)

    def _block(self) -> tuple[np.ndarray, float]:
        raise NotImplementedError

    def _gripper(self, arm: int) -> tuple[np.ndarray, float] | None:
        raise NotImplementedError

    def _goal(self) -> tuple[np.ndarray, float] | None:
        raise NotImplementedError


class RenderedSenses(SimulatedSenses):
    """Perception on rendered frames of the true cell (`camera`), through the camera model the controller
    believes (`camera_model`: cell.toml's by default, or what calibration found)."""

    renders = True

    def __init__(
        self, cell: PhysicsCell, camera: CellCamera, config: CellConfig, camera_model: CameraModel | None = None
    ) -> None:
        super().__init__(cell)
        self.camera = camera
        self.eye = Eye(camera, config, camera_model, on_look=self._show)

    def _show(self, look: Look) -> None:
        """A look, to the cell's recorder (`PhysicsCell.on_look`) if it has one."""
        if self.cell.on_look is not None:
            self.cell.on_look(look)

    @property
    def rng(self) -> np.random.Generator:
        return self.camera.rng

    def _block(self) -> tuple[np.ndarray, float]:
        seen, _ = self.eye.block()
        return seen.xy, seen.yaw

    def _gripper(self, arm: int) -> tuple[np.ndarray, float] | None:
        return _unless_refused(self.eye.gripper, arm)

    def _goal(self) -> tuple[np.ndarray, float] | None:
        return _unless_refused(self.eye.goal)

    def close(self) -> None:
        self.camera.close()


def _unless_refused(look: Callable[..., T], *args: Any) -> T | None:
    """What a look saw, or None where perception refused (the object not found)."""
    try:
        return look(*args)
    except VisionError:
        return None


class ModelSenses(SimulatedSenses):
    """The truth plus a fitted model's errors: one bias per cell (its calibration's), noise per look; an
    object outside the true camera's image is not seen, one inside it refused at the model's rate."""

    def __init__(self, cell: PhysicsCell, model: SensingModel, rng: np.random.Generator) -> None:
        super().__init__(cell)
        self.model, self._rng = model, rng
        self._bias = {sense: model[sense].bias(sense, rng) for sense in SENSES}

    @property
    def rng(self) -> np.random.Generator:
        return self._rng

    def _error(self, sense: str) -> np.ndarray | None:
        return self.model[sense].look(sense, self._bias[sense], self._rng)

    def _block(self) -> tuple[np.ndarray, float]:
        error, truth = self._error("block"), self.cell.block_pose()
        if error is None:
            raise VisionError("no block found: the look was refused (at the sensing model's rate)")
        return truth.xy + error[:2], float(wrap(truth.yaw + error[2]))

    def _gripper(self, arm: int) -> tuple[np.ndarray, float] | None:
        # The fitted model errs in position only: the card's yaw is read as it is.
        error = self._error("gripper")
        return None if error is None else (self.cell.gripper_reading(arm) + error, self.cell.fiducial_pose(arm)[1])

    def _goal(self) -> tuple[np.ndarray, float] | None:
        error, (xy, yaw) = self._error("goal"), self.cell.goal_pose()
        return None if error is None else (xy + error[:2], float(wrap(yaw + error[2])))


def calibrated_camera(cell: PhysicsCell, config: CellConfig, camera: CellCamera, key: Hashable = None) -> CameraModel:
    """The camera model the cell's calibration finds, as a user finds it (`perception.camera_fit.calibrate`):
    the block put down at marks in the nominal camera's view, the depth camera's distance to the table.
    The block is left at the last mark. `key` (`calibration_key`: all the calibration depends on): a cell
    calibrated before is not calibrated again."""
    if key is not None and key in _CALIBRATIONS:
        _CALIBRATIONS.move_to_end(key)
        return _CALIBRATIONS[key]
    cell.reset((0.0, 0.0), 0.0)
    points = calibration_marks(config)
    fitted, _ = calibrate(camera, config, lambda k, xy: cell.place_block(xy, 0.7 * k), points, depth=True)
    if key is not None:
        _CALIBRATIONS[key] = fitted
        while len(_CALIBRATIONS) > _MAX_CALIBRATIONS:
            _CALIBRATIONS.popitem(last=False)
    return fitted


@functools.lru_cache(maxsize=8)
def calibration_marks(config: CellConfig) -> np.ndarray:
    """Where calibration puts the block down: the same for every cell believing `config` (60 ms to find)."""
    return marks(config, CALIBRATION_MARKS)


def calibration_key(cell: PhysicsCell, config: CellConfig, variation: Variation | None, seed: int) -> Hashable:
    """Everything a camera calibration of `cell` depends on, whole, so a cached one is only ever the same
    cell's: the cell the controller believes (the marks it puts the block at), the true cell's every field
    (where its camera hangs, its lens, its servo offsets: `CellConfig.hash` leaves those out on purpose; a
    config compares and hashes by its numbers, not the file it was read from), the variation's every drawn
    value (light, colours, the camera's noise) and, where that noise makes the frames the seed's (a
    variation), the seed of the calibration's frames."""
    drawn = None if variation is None else tuple(sorted((k, tuple(map(float, v))) for k, v in variation.values.items()))
    return config, cell.truth, drawn, None if variation is None else int(seed)


def senses_for(
    sensing: str,
    cell: PhysicsCell,
    config: CellConfig,
    variation: Variation | None,
    seed: int,
    model: SensingModel | None = None,
) -> SimulatedSenses:
    """The senses of one episode's cell. `rendered` calibrates the camera first (moving the block: call it
    before placing the episode's block); `model` draws the cell's biases from `model`."""
    check_sensing(sensing)
    if sensing == "model":
        return ModelSenses(cell, model if model is not None else SensingModel(), np.random.default_rng([seed, 3]))
    camera = CellCamera(cell, config, noise=variation, rng=np.random.default_rng([seed, 5]))
    believed = calibrated_camera(cell, config, camera, calibration_key(cell, config, variation, seed))
    camera.rng = np.random.default_rng([seed, 4])  # the episode's frames: the same, calibrated now or before
    return RenderedSenses(cell, camera, config, believed)
