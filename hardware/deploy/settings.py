"""What a deploy run is told, checked once: `DeploySettings` (the policy's cell, the camera, the virtual
cell's truth, the loop), `Loop` (how each episode moves and sees), and the errors a run stops with.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dualarm_sim.config import CellConfig
from dualarm_sim.errors import DualarmError

if TYPE_CHECKING:
    from dualarm_sim.physics.randomization import Variation


class DeployError(DualarmError):
    """The deploy run stopped: what went wrong, whether the arms were parked, and where the log is."""


class DeployInterrupted(DeployError):
    """Ctrl-C stopped the run (the arms parked if the port still worked)."""


@dataclass(frozen=True)
class DeploySettings:
    """What a deploy run is, checked once, here: where it runs (a serial `port`, or the `virtual` cell; `dry`:
    nothing sent), which tasks (`episodes` of `evaluation_tasks(seed)`; `goal`, an (index into M', yaw) for
    every episode, or None: the goal card's), how the loop moves and reads (`closed_loop` camera-guided moves,
    `self_calibrate` hand-eye points per arm at the start, `perturb` the chance per step of a hand moving the
    block or the card; `keep_going`: on the virtual cell, a block or card the camera cannot read ends that
    episode as a vision fault and the run goes on), and the virtual cell's truth (`preset`, drawn with `seed`
    around `true_cell` or the controller's file, or `virtual_cell`, or `true_cell` alone)."""

    port: str | None = None
    virtual: bool = False
    goal: tuple[int, float] | None = None
    episodes: int = 1
    seed: int = 0
    dry: bool = False
    log_path: str | Path | None = None  # None: deploy_logs/deploy-<time>.jsonl
    # The camera: on the real cell realsense[:SERIAL] (None: the first RealSense) or opencv:N|PATH; on
    # the virtual cell None (the rendered camera) or realsense (its frames through a software D435).
    camera_spec: str | None = None
    camera_record: str | Path | None = None  # a RealSense camera's frames also written to this .db3
    time_scale: float = 4.0  # the virtual cell's simulated seconds per wall-clock second
    closed_loop: bool = False
    self_calibrate: int = 0
    perturb: float = 0.0
    keep_going: bool = False
    preset: str | None = None
    virtual_cell: CellConfig | None = None
    record: str | Path | None = None  # a Rerun recording (.rrd) of the run; None: none
    true_cell: CellConfig | None = None  # what the preset draws around (None: the controller's file)

    def __post_init__(self) -> None:
        if (self.port is None) == (not self.virtual):
            raise DeployError("deploy needs exactly one of a serial port and the virtual cell")
        if (self.preset is not None or self.virtual_cell is not None) and not self.virtual:
            raise DeployError("--preset and --virtual-cell draw the virtual cell: they need --virtual")
        if self.preset is not None and self.virtual_cell is not None:
            raise DeployError("give the virtual cell either as a preset (--preset) or as a file (--virtual-cell)")
        if self.true_cell is not None and not self.virtual:
            raise DeployError("--true-cell is the virtual cell's truth: it needs --virtual")
        if self.true_cell is not None and self.virtual_cell is not None:
            raise DeployError(
                "--virtual-cell is the whole true cell: --true-cell (what a --preset is drawn around) goes with "
                "--preset, or alone"
            )
        if self.self_calibrate < 0:
            raise DeployError(f"--self-calibrate is a number of points per arm, got {self.self_calibrate}")
        if not 0.0 <= self.perturb <= 1.0:
            raise DeployError(f"--perturb is a probability per step, got {self.perturb}")
        if self.perturb and not self.virtual:
            raise DeployError("--perturb needs the virtual cell: on the real cell a person moves the block themselves")
        if self.keep_going and not self.virtual:
            raise DeployError(
                "--keep-going needs the virtual cell: on the real cell a block the camera cannot read needs a "
                "person, and the run stops there"
            )
        if self.perturb and self.dry:
            raise DeployError("--perturb moves the block by hand; a dry run looks at it at each episode's start only")
        if self.virtual and self.camera_spec not in (None, "realsense"):
            raise DeployError(
                f"--camera {self.camera_spec} with --virtual: the virtual cell renders its own frames; "
                "--camera realsense streams them through librealsense's software D435, nothing else is used"
            )
        if self.camera_spec is not None and self.camera_spec.startswith("bag:"):
            raise DeployError(
                f"--camera {self.camera_spec} replays a recording, which cannot follow the arms: deploy needs a "
                "live camera (`dualarm look --camera bag:FILE` measures a recording)"
            )
        if self.virtual and self.camera_record is not None and self.camera_spec is None:
            raise DeployError("--camera-record with --virtual records the software D435: add --camera realsense")

    @property
    def loop(self) -> Loop:
        return Loop(
            self.closed_loop,
            self.self_calibrate,
            read_goal=self.goal is None,
            perturb=self.perturb,
            keep_going=self.keep_going,
        )

    @property
    def mode(self) -> str:
        return ("virtual" if self.virtual else "port") + (" dry-run" if self.dry else "")

    def truth(self) -> Variation | CellConfig | None:
        """The virtual cell as it really is (None: the controller's own cell.toml)."""
        return _true_cell(self.preset, self.seed) if self.preset is not None else self.virtual_cell


@dataclass(frozen=True)
class Loop:
    """How the deploy loop moves and what it reads (a part of `DeploySettings`, which checks it): camera-guided
    moves, hand-eye calibration (points per arm, once at the start), the goal from the goal card (followed when
    it is moved between steps), a person's perturbations (the virtual cell's rig makes them), and whether a
    vision fault ends only its episode (`keep_going`, the virtual cell's: its rig lays out the next task)."""

    closed_loop: bool = False
    self_calibrate: int = 0
    read_goal: bool = False
    perturb: float = 0.0
    keep_going: bool = False

    @property
    def sights_grippers(self) -> bool:
        """Whether the loop measures a gripper through its card (which needs the camera's depth)."""
        return self.closed_loop or self.self_calibrate > 0

    def env_options(self) -> dict:
        return {
            "closed_loop": self.closed_loop,
            "self_calibrate": self.self_calibrate,
            "read_goal": self.read_goal,
            "follow_goal": self.read_goal,
            "perturb": self.perturb,
        }


def _true_cell(preset: str, seed: int) -> Variation:
    """The virtual cell's truth: one variation of the preset, drawn from the seed (the same seed, the same cell)."""
    from dualarm_sim.physics.randomization import load_preset

    return load_preset(preset).draw(np.random.default_rng(seed))
