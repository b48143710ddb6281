"""`dualarm workspace`'s look at a cell: its spaces, their picture, and how much of them the camera sees.

Above the workspace, which it joins with a figure (`plots`) and the camera model (`perception`), so that
the workspace itself stays pure kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dualarm_sim.config import CellConfig
from dualarm_sim.experiments.plots import workspace_figure
from dualarm_sim.perception.camera_model import camera_coverage
from dualarm_sim.task.workspace import Workspace, load_or_compute, unusable


@dataclass(frozen=True)
class Survey:
    """What `dualarm workspace` shows: the spaces, why they are unusable (None: usable), the share of M'
    where the camera sees a block whole, the picture written, and the warnings for the user."""

    ws: Workspace
    problem: str | None
    camera_sees: float
    picture: Path
    warnings: list[str]


def survey(config: CellConfig, picture: Path) -> Survey:
    """The cell's spaces (computed even when too small for a task: this is how one sees why), their picture,
    and what the camera sees of them."""
    ws = load_or_compute(config)
    problem = unusable(ws)
    warnings = [f"{problem}; plan, eval, train and deploy refuse this cell"] if problem else []
    written = workspace_figure(ws, config, picture)
    seen = camera_coverage(ws, config)
    if seen < 1.0:
        warnings.append(
            f"the camera sees a block whole at only {100 * seen:.1f} % of M'; elsewhere the controller "
            f"cannot see it: mount it higher (cell.toml [camera] position)"
        )
    return Survey(ws, problem, seen, written, warnings)
