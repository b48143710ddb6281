"""The hand-over task in the MuJoCo cell: the kinematic envs' spaces, every move simulated.

`HandoverPhysicsAEnv` / `HandoverPhysicsBEnv` (`dualarm/HandoverPhysicsA-v0`,
`-B-v0`) observe and act exactly as the kinematic envs, so any policy runs in
both. A step that asks for a feasible move runs the whole pick-and-place in
MuJoCo (`physics.simulation.PhysicsCell`, the MuJoCo backend of the cell
interface; the env is `envs.cell_env.CellEnv`, the one `dualarm deploy` runs
on the real cell); the next state is the block's pose once it settled, off
the grid (the task state's `offset` from the grid point it was sent to), and
the next pick is where the camera sees it. The task's rules (rewards,
outcomes, feasibility) are the kinematic env's.

`randomize=PRESET` (a name in assets/randomization/, a path, or a `Preset`)
draws one domain-randomization variation per episode from the env's seed,
the first whose camera sees the task's start and goal (a person lays out
only tasks before the camera): the true cell is recomposed and its fields
changed (the controller keeps believing the nominal cell).
`info["variation"]` holds it.

Everything the controller decides on comes from its senses (`physics.sensing`):
the block's pose it observes once the arms are parked, the goal (the goal
card, laid on the table at the task's goal and read at the start and after a
person changes it), the closed loop's and self-calibration's sightings of the
gripper. `sensing="rendered"` renders the true cell's camera and runs the
perception library on the frames, after calibrating the camera as a user
does (once per cell); `sensing="model"` (the default, fast) adds to the truth
the errors of a model fitted to the rendered path (`sensing_model`, from
assets/sensing/<preset>.toml). The pick is made where the block was seen.
A block not seen, or a goal card not seen at the start, is a `VisionError`,
as on the real cell (an evaluation counts a vision fault); a card missed later
leaves the goal last read. The truth only scores: a final move succeeds when
the block lies at the true goal's pose.

Beyond the rules, physics can drop the block: a block lying on its side, or,
before the final move, where no arm reaches it, ends the episode (`nf`); a
final move that leaves the block more than one grid spacing from the goal
does not count as reaching it (`crwa`) — `HandoverCore.settled_outcome`, as
`dualarm deploy` judges the real cell.

`self_calibrate=N`: before each episode, each arm shows its gripper to the
camera at N points and every move is aimed through the fitted correction
(`Cell.calibrate_hand_eye`): the cell calibrates itself as it is set up.

`closed_loop=True`: every move is guided by the camera (`cell.Guide`): the
gripper hovers over the pick and the place point, the camera sees how far off
it is, and the arm corrects before it descends. Off, the cell runs open loop,
as the paper's cell does. Both are the code `dualarm deploy --closed-loop` /
`--self-calibrate` runs.

`perturb=P`: after each step, with probability P, a person moves the block
to another point of M' or changes the goal (`info["perturbed"]`), and the
policy carries on from what it then observes.

`info` adds `placement_error_mm` (settled position against the commanded
point), `placement_yaw_error_deg` (measured turn against the kinematic
model's), `grasp_slip_mm`, `corrections` (the closed loop's, in the move),
`fell`, `sim_time_s` (simulated time of the episode so far) and `block_xy`.

`render_mode="rgb_array"`: `render()` returns the frame of the cell's top
camera (the true cell, the goal card laid at the goal pose), without the
camera's noise; "human" shows it in a window.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dualarm_sim.cell.interface import Move
from dualarm_sim.envs.cell_env import CellEnv
from dualarm_sim.envs.core import ConfigSource
from dualarm_sim.envs.tasks import task_points_in_view
from dualarm_sim.physics.randomization import Preset, Variation, load_preset, true_config
from dualarm_sim.physics.rendering import TopCamera
from dualarm_sim.physics.sensing import SimulatedSenses, check_sensing, senses_for
from dualarm_sim.physics.simulation import MoveResult, PhysicsCell, randomized_cell
from dualarm_sim.sensing.sensing_model import SensingModel

MAX_DRAWS = 100  # cells drawn for one task before it is judged beyond every camera the preset draws


class HandoverPhysicsEnv(CellEnv):
    cell: PhysicsCell

    def __init__(
        self,
        config: ConfigSource = None,
        encoding: str = "raw",
        max_steps: int | None = None,
        randomize: str | Preset | Variation | None = None,
        perturb: float = 0.0,
        self_calibrate: int = 0,
        closed_loop: bool = False,
        render_mode: str | None = None,
        sensing: str = "model",
        **core_options: Any,
    ) -> None:
        super().__init__(
            config,
            encoding,
            max_steps,
            perturb=perturb,
            self_calibrate=self_calibrate,
            closed_loop=closed_loop,
            render_mode=render_mode,
            **core_options,
        )
        self.sensing = check_sensing(sensing)
        # A Variation is one drawn cell for every episode (the cell `deploy --virtual --preset` draws).
        self.fixed = randomize if isinstance(randomize, Variation) else None
        self.preset = (
            randomize
            if isinstance(randomize, Preset) or randomize is None
            else load_preset(randomize)
            if isinstance(randomize, str)
            else None
        )
        self.sensing_model = SensingModel.for_preset(
            self.preset if self.fixed is None else load_preset(self.fixed.preset)
        )
        self.cell = PhysicsCell(self.core.cell)
        self._pristine = self.cell.scene  # the nominal cell compiled once; variations copy its model
        self.variation: Variation | None = None
        self.senses: SimulatedSenses | None = None
        self._sim_time = 0.0
        self._camera: TopCamera | None = None  # made at the first frame: a GL context costs

    def _prepare(self, seed: int) -> None:
        variation = self.fixed if self.preset is None else self._draw_seeing_task(np.random.default_rng(seed))
        if variation is not None:
            self.variation, self.cell = variation, randomized_cell(self.core.cell, variation, self._pristine)
        if self.senses is not None:
            self.senses.close()
        # Before the block is placed: rendered senses calibrate the camera with it first.
        self.senses = self.cell.senses = senses_for(
            self.sensing, self.cell, self.core.cell, self.variation, seed, self.sensing_model
        )
        self.cell.reset(self.core.ws.points[self._pos], self._theta, seed=seed)
        self.cell.hand_eye, self._sim_time = None, 0.0  # a cell set up anew calibrates anew

    def _draw_seeing_task(self, rng: np.random.Generator) -> Variation:
        """The episode's cell: the preset's first draw whose camera sees the task's start and goal whole.

        A person lays out only tasks before the camera (deploy's rig does, on its one drawn cell); a camera
        drawn some centimetres off misses M''s edge, and a task laid beyond it scored every policy's episode a
        vision fault no real cell has (13 of 200 tasks on `wide`). Where no draw's camera sees the task (a
        sweep's camera held far off), the first draw: the episode is the vision fault that cell makes of it."""
        assert self.preset is not None
        points = self.core.ws.points[[self._pos, self._goal]]
        first = variation = self.preset.draw(rng)
        for _ in range(MAX_DRAWS - 1):
            if task_points_in_view(true_config(self.core.cell, variation), points).all():
                return variation
            variation = self.preset.draw(rng)
        return first

    def _transition(self, action: int) -> Any:
        out = super()._transition(action)
        if isinstance(self._last, MoveResult):
            self._sim_time += self._last.sim_time
        return out

    def _fallen(self, result: Move) -> bool:
        assert isinstance(result, MoveResult)  # the MuJoCo cell's moves
        return result.fallen

    def _frame(self) -> np.ndarray:
        """The top camera's frame of the true cell, the goal card where the task laid it (it touches nothing)."""
        camera = self.cell.config.camera
        if self._camera is None:
            self._camera = TopCamera(camera.width, camera.height)
        return self._camera.frames(self.cell.model, self.cell.data, self.cell.scene.camera)[0]

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None
        if self.senses is not None:
            self.senses.close()
            self.senses = None
        super().close()

    def _info(self, outcome: int, moved: bool) -> dict:
        info = super()._info(outcome, moved)
        r = self._last if moved and isinstance(self._last, MoveResult) else None
        info.update(
            {
                "placement_error_mm": 1e3 * r.placement_error if r else 0.0,
                "placement_yaw_error_deg": math.degrees(r.yaw_error) if r else 0.0,
                "grasp_slip_mm": 1e3 * r.slip if r else 0.0,
                "fell": bool(r.fallen or not r.lifted) if r else False,
                "sim_time_s": self._sim_time,
            }
        )
        if self.variation is not None:
            info["variation"] = self.variation.changed()
        return info


class HandoverPhysicsAEnv(HandoverPhysicsEnv):
    """Architecture a in physics: the final robot fixed, the rule makes the final move (`final_margin`: as
    `HandoverAEnv`'s)."""

    arch = "a"

    def __init__(
        self,
        final_robot: str = "left",
        config: ConfigSource = None,
        encoding: str = "raw",
        max_steps: int | None = None,
        randomize: str | Preset | Variation | None = None,
        perturb: float = 0.0,
        self_calibrate: int = 0,
        closed_loop: bool = False,
        render_mode: str | None = None,
        sensing: str = "model",
        final_margin: float = 0.0,
    ) -> None:
        super().__init__(
            config,
            encoding,
            max_steps,
            randomize,
            perturb,
            self_calibrate,
            closed_loop,
            render_mode,
            sensing,
            final_robot=final_robot,
            final_margin=final_margin,
        )


class HandoverPhysicsBEnv(HandoverPhysicsEnv):
    """Architecture b in physics: the policy decides the final move too."""

    arch = "b"

    def __init__(
        self,
        config: ConfigSource = None,
        encoding: str = "raw",
        max_steps: int | None = None,
        orientation_cost: float | None = None,
        randomize: str | Preset | Variation | None = None,
        perturb: float = 0.0,
        self_calibrate: int = 0,
        closed_loop: bool = False,
        render_mode: str | None = None,
        sensing: str = "model",
    ) -> None:
        super().__init__(
            config,
            encoding,
            max_steps,
            randomize,
            perturb,
            self_calibrate,
            closed_loop,
            render_mode,
            sensing,
            orientation_cost=orientation_cost,
        )
