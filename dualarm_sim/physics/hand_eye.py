"""Hand-eye self-calibration in the physics cell: each arm shows its gripper to the camera at a few points.

The arm holds its open gripper, level, at the clearance height above each
point it aims at; the camera measures where the grasp point really is (the
cell's senses: the gripper's fiducial in rendered frames, or the fitted
model of it); `self_calibration.fit` turns the pairs into the arm's
correction, and the cell aims every later move through it (`PhysicsCell.aim`).
A point where the gripper is not seen is left out (the fit's prior
holds an arm seen at few points, or none, near the nominal). The block stays where it
lies: the gripper passes a clearance height above the toothpick's tip.
"""

from __future__ import annotations

import numpy as np

from dualarm_sim import moves
from dualarm_sim.config import ARMS
from dualarm_sim.physics.simulation import PhysicsCell
from dualarm_sim.self_calibration import ArmModel, fit
from dualarm_sim.workspace import workspace_for


def self_calibrate(cell: PhysicsCell, n: int, rng: np.random.Generator) -> list[ArmModel]:
    """Show each arm's gripper at n points of its reach (drawn from rng) to the cell's senses, fit both
    arms' corrections and aim the cell's moves through them; returns the two fitted models."""
    c = cell.config
    ws = workspace_for(c)
    height = moves.heights(c)[2]  # the clearance height of every sweep
    senses = cell.senses
    assert senses is not None  # the cell's senses show the grippers
    models = []
    for arm in (0, 1):
        points = ws.points[np.flatnonzero(ws.reach[arm])]
        aimed, seen = [], []
        for xy in points[rng.choice(len(points), size=min(n, len(points)), replace=False)]:
            pose = moves.grasp_pose(c, arm, xy, height)
            cell.hold(arm, pose, f"{ARMS[arm]} arm, self-calibration at ({1e3 * xy[0]:.0f}, {1e3 * xy[1]:.0f}) mm")
            sighting = senses.gripper(arm)
            if sighting is not None:
                aimed.append(xy)
                seen.append(sighting[:2])
        cell.hold(arm, moves.park_pose(c, arm), "self-calibration, back to park")
        models.append(fit(ws.base_xy[arm], np.array(aimed), np.array(seen)))
    cell.aim = lambda arm, w: models[arm].aim(w)
    return models
