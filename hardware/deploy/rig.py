"""The virtual rig: a `VirtualSSC32` on a pty and a `VirtualCamera` on one `PhysicsCell`, whose true cell is
the controller's own, a randomization variation or a cell file; it calibrates its camera first, lays the goal
card at each task's goal and puts the block at its start, as a person would (`VirtualRig`). The tasks it can
show are `evaluation_tasks(seed)` less those whose start or goal the camera does not see whole
(`visible_tasks`).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.envs.tasks import Tasks, evaluation_tasks, first_tasks_where
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.markers import MarkerDetector
from hardware.camera import Camera
from hardware.deploy.settings import DeployError

if TYPE_CHECKING:
    from dualarm_sim.physics.randomization import Variation
    from hardware.calibration import Calibration


VIEW_MARGIN_PX = 4.0  # a task's block must lie this far inside the image, whole
# s a reply from the virtual SSC-32 may take: the real one starts it within 5 ms (the driver waits 0.1 s), the
# virtual one's thread shares two loaded cores with the renderer and the physics (it once took over 0.3 s).
VIRTUAL_REPLY_TIMEOUT_S = 1.0


# -- the virtual cell ------------------------------------------------------------------------------


class VirtualRig:
    """A VirtualSSC32 on a pty and a VirtualCamera on the same PhysicsCell; `port` is the driver's port.

    `truth`: the cell as it really is, a randomization `Variation` (its servo calibration, geometry,
    camera pose and lens, friction, light and colours, the camera's noise) or a `CellConfig`; None: the
    controller's own cell.toml. `true_base`: the cell file a variation is drawn around, or with no `truth`
    the truth itself (default `config`: then the true cell moves with the controller's file). The
    controller keeps believing `config` and its calibration files. The rig stands in for the person at the
    cell: it puts the block and the goal card down, and knows where everything truly is (for the log and
    the score, never for a decision)."""

    def __init__(
        self,
        config: CellConfig,
        calibration: Calibration | None = None,
        time_scale: float = 4.0,
        seed: int = 0,
        truth: Variation | CellConfig | None = None,
        baudrate: int | None = None,  # the virtual board's, the only rate it reads (None: any)
        true_base: CellConfig | None = None,
    ) -> None:
        from dualarm_sim.physics.randomization import Variation
        from dualarm_sim.physics.simulation import PhysicsCell, randomized_cell
        from hardware.virtual_cell import VirtualCamera, VirtualSSC32

        self.config = config
        self.variation = truth if isinstance(truth, Variation) else None
        if self.variation is not None:
            physics = randomized_cell(config, self.variation, base=true_base)
        else:
            physics = PhysicsCell(config, truth=truth if isinstance(truth, CellConfig) else true_base)
        self.ssc32 = VirtualSSC32(
            config, calibration, physics=physics, time_scale=time_scale, seed=seed, baudrate=baudrate
        )
        self.physics = self.ssc32.physics
        # The firmware thread steps the physics; the camera reads the scene under the same lock.
        self.camera = VirtualCamera(
            self.physics, config, lock=self.ssc32._lock, noise=self.variation, rng=np.random.default_rng([seed, 5])
        )
        self.port = self.ssc32.port
        self._cards = MarkerDetector(self.camera.model)  # the person's glance at a goal card (`sees_card`)

    def start(self) -> VirtualRig:
        self.ssc32.start()
        return self

    def close(self) -> None:
        self.camera.close()
        self.ssc32.stop()

    def __enter__(self) -> VirtualRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def differs(self) -> bool:
        """Whether the true cell differs from the controller's (then its camera wants calibrating first)."""
        return self.physics.truth is not self.config

    def pause(self, seconds: float) -> None:
        """Wait `seconds` of simulated time (returns at once if the virtual controller has stopped)."""
        until = self.physics.time + seconds
        while self.physics.time < until and self.ssc32.running:
            time.sleep(0.002)

    def truth(self) -> tuple[np.ndarray, float]:
        with self.ssc32._lock:
            pose = self.physics.block_pose()
        return pose.xy, pose.yaw

    def grasp_truth(self, arm: int) -> np.ndarray:
        with self.ssc32._lock:
            return self.physics.grasp_point(arm)

    def place_block(self, xy: np.ndarray, yaw: float) -> None:
        """Put the block down by hand, and let it settle."""
        with self.ssc32._lock:
            self.physics.place_block(xy, yaw)
        self.pause(self.config.physics.settle_time)

    def place_goal(self, xy: np.ndarray, yaw: float) -> None:
        """Lay the goal card on the table by hand."""
        with self.ssc32._lock:
            self.physics.place_goal(xy, yaw)

    def calibrate_camera(self, camera: Camera | None = None) -> CameraModel:
        """The camera (default: the rendered one) calibrated as a user calibrates it (`dualarm
        calibrate-camera`): the block put at marks in the camera's view by hand, its depth frames for the
        distance to the table."""
        from dualarm_sim.perception.camera_fit import calibrate
        from dualarm_sim.physics.sensing import calibration_marks  # as the simulator calibrates its cells

        fitted, _ = calibrate(
            camera if camera is not None else self.camera,
            self.config,
            lambda k, xy: self.place_block(xy, 0.7 * k),
            calibration_marks(self.config),
            depth=True,
        )
        return fitted

    def software_realsense(self, record_to: str | Path | None = None) -> Camera:
        """The RealSense driver on a software D435 streaming the rendered camera's frames, its lens the
        true cell's (as a real D435 reports its own factory calibration, here without that calibration's own
        error: this path measures through exact intrinsics, the rendered camera's through cell.toml's);
        `record_to`: a .db3 recording of them too."""
        from hardware.software_d435 import software_realsense

        lens = CameraModel.from_config(self.physics.truth)
        return software_realsense(self.config, self.camera.read_with_depth, lens, record_to)

    def visible(self, xy: np.ndarray) -> bool:
        """Whether the camera sees a block at xy whole: inside the image and not under a parked arm."""
        # The simulation's ray test, imported here: the real cell's path never imports MuJoCo.
        from dualarm_sim.physics.rendering import sees_block

        return sees_block(self.physics, self.config, xy, self.ssc32._lock, VIEW_MARGIN_PX)

    def sees_card(self, xy: np.ndarray, yaw: float, block: tuple[np.ndarray, float]) -> bool:
        """Whether the camera sees the goal card laid at (xy, yaw) whole with the block put down at `block`
        (moved there), and reads it: a person does not lay the card where the block covers it, and moves a
        card the camera's view shows unread (a block against its white margin, a glare)."""
        from dualarm_sim.perception.markers import GOAL_ID, MarkerError, card_side
        from dualarm_sim.physics.rendering import visible

        # A grid over the card's face, border to border, not its corners alone: the block is smaller than it.
        u = np.linspace(-0.5, 0.5, 7) * card_side(self.config.markers.goal_size)
        local = np.stack(np.meshgrid(u, u), axis=-1).reshape(-1, 2)
        c, s = math.cos(yaw), math.sin(yaw)
        face = np.asarray(xy, float) + local @ np.array([[c, s], [-s, c]])
        with self.ssc32._lock:
            self.physics.place_block(*block)
            points = np.column_stack([face, np.full(len(face), self.physics.goal_height())])
            if not visible(self.physics, points, self.physics.scene.goal_body):
                return False
            self.physics.place_goal(np.asarray(xy, float), yaw)
        try:
            self._cards.find(self.camera.read(), GOAL_ID)
        except MarkerError:
            return False
        return True


def with_goal(
    tasks: Tasks, final_arms: np.ndarray | None, goal: tuple[int, float, int | None] | None
) -> tuple[Tasks, np.ndarray | None]:
    """The tasks with every goal `goal` ((index into M', yaw, final arm or None): a user's --goal), or as drawn."""
    if goal is None:
        return tasks, final_arms
    n, (index, yaw, final) = len(tasks.start), goal
    return Tasks(tasks.start, tasks.theta, np.full(n, index), np.full(n, yaw)), (
        None if final is None else np.full(n, final)
    )


def visible_tasks(
    rig: VirtualRig, arch: str, seed: int, episodes: int, goal: tuple[int, float, int | None] | None
) -> tuple[Tasks, np.ndarray | None, int]:
    """The first `episodes` tasks of `evaluation_tasks(seed)` whose start and goal the camera sees whole, the
    goal card, where it is read, not covered by the block at the start.

    `goal`: (index into M', yaw, final arm or None) for every task instead of the drawn goals.
    Returns the tasks, their final arms (architecture a) and how many drawn tasks were passed over.
    """
    from dualarm_sim.task.workspace import workspace_for

    ws = workspace_for(rig.config)
    seen = {}

    def ok(i: int) -> bool:
        if i not in seen:
            seen[i] = rig.visible(ws.points[i])
        return seen[i]

    def card_seen(tasks: Tasks, i: int) -> bool:  # a typed goal reads no card
        start, theta = ws.points[int(tasks.start[i])], float(tasks.theta[i])
        return goal is not None or rig.sees_card(
            ws.points[int(tasks.goal[i])], float(tasks.goal_theta[i]), (start, theta)
        )

    tasks, final_arms, skipped, drawn = first_tasks_where(
        lambda n: with_goal(*evaluation_tasks(ws, arch, seed, n), goal),
        episodes,
        lambda t: np.array([ok(int(t.start[i])) and ok(int(t.goal[i])) and card_seen(t, i) for i in range(len(t))]),
    )
    if len(tasks) < episodes:
        raise DeployError(
            f"the camera sees the block whole at too few task points of seed {seed}: "
            f"{len(tasks)} of {drawn} tasks (is the goal in view?)"
        )
    return tasks, final_arms, skipped
