"""The real cell's path imports no simulator: `dualarm deploy --port DEV --dry-run` runs where MuJoCo and
dm_control cannot be imported, as on the computer beside the cell."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image
from rrd_file import Rrd

from dualarm_sim.perception.eye import OBSERVATION_FRAMES
from hardware.camera import STALE_FRAMES

pytestmark = [pytest.mark.physics, pytest.mark.render]  # the camera's frame is rendered by the MuJoCo cell

ROOT = Path(__file__).resolve().parents[2]
START, START_YAW = (0.14, -0.11), 0.3  # only the right arm reaches it, only the left the goal: a hand-over
GOAL = "-140,110,45"

# A fresh interpreter whose first finder refuses the simulator's packages, as an environment without them
# would (ModuleNotFoundError), then `dualarm` with the arguments after -c.
WITHOUT_SIMULATOR = """
import importlib.abc, sys

class NoSimulator(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in ("mujoco", "dm_control"):
            raise ModuleNotFoundError(f"No module named {name!r} (not on the real cell)", name=name)
        return None

sys.meta_path.insert(0, NoSimulator())
from dualarm_sim import cli
sys.exit(cli.main(sys.argv[1:]))
"""


def _still_frames(cell, folder: Path) -> str:
    """An OpenCV image sequence of the block at rest at START, both arms parked, long enough for one
    observation (each read skips STALE_FRAMES); its --camera spec."""
    from dualarm_sim.physics.simulation import PhysicsCell
    from hardware.virtual_cell import VirtualCamera

    physics = PhysicsCell(cell)
    physics.reset(START, START_YAW)
    with VirtualCamera(physics) as camera:
        Image.fromarray(camera.read()).save(folder / "frame00.png")
    for i in range(1, (STALE_FRAMES + 1) * OBSERVATION_FRAMES):
        os.link(folder / "frame00.png", folder / f"frame{i:02d}.png")
    return f"opencv:{folder / 'frame%02d.png'}"


def test_a_dry_run_on_a_serial_port_runs_without_mujoco_or_dm_control(cell, tmp_path, scripted):
    camera = _still_frames(cell, tmp_path)
    log = tmp_path / "dry.jsonl"
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            WITHOUT_SIMULATOR,
            "deploy",
            "--policy",
            str(ROOT / "checkpoints" / "arch_b"),
            "--port",
            scripted.port,
            "--dry-run",
            "--camera",
            camera,
            "--goal",
            GOAL,
            "--json",
            "--log",
            str(log),
            "--record",
            str(tmp_path / "dry.rrd"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    records = [json.loads(line) for line in log.read_text().splitlines()]
    printed = [line for line in proc.stderr.splitlines() if line.startswith("#")]
    assert printed == [r["command"] for r in records if r["event"] == "command"] and len(printed) >= 2 + 13
    assert scripted.raw == b""  # a dry run sends nothing to the port
    start = next(r for r in records if r["event"] == "observe")
    assert start["ok"] and abs(start["x_mm"] - 1e3 * START[0]) < 2 and abs(start["y_mm"] - 1e3 * START[1]) < 2
    assert summary["mode"] == "port dry-run" and summary["results"][0]["judged_by"].startswith("kinematic")
    # --record on the real cell's path: the look's frame with the block drawn where perception found it.
    rrd = Rrd(tmp_path / "dry.rrd")
    assert len(rrd.series("/seen/image", "EncodedImage:blob", "deploy_time")[0]) == summary["recording"]["looks"] == 1
    assert len(rrd.series("/seen/found/block/outline", "LineStrips2D:strips", "deploy_time")[0]) == 1
    assert len(rrd.series("/pulses/left/base", "Scalars:scalars", "deploy_time")[0]) >= 2
