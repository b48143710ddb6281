"""Shared fixtures: the nominal cell, and a way to write variants of its file."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dualarm_sim.config import DEFAULT_CELL_PATH, load_config


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory):
    """Workspace cache in a temporary folder, so tests never read a stale user cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("DUALARM_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


@pytest.fixture(scope="session")
def cell():
    return load_config()


def write_cell(tmp_path: Path, **edits: str) -> Path:
    """A copy of the nominal cell.toml with `key = value` lines replaced (edits: key -> new line or '')."""
    text = DEFAULT_CELL_PATH.read_text()
    for key, line in edits.items():
        text, n = re.subn(rf"(?m)^{re.escape(key)}\s*=.*$", line, text, count=1)
        assert n == 1, f"no line for {key!r} in cell.toml"
    path = tmp_path / "cell.toml"
    path.write_text(text)
    return path


@pytest.fixture
def cell_file(tmp_path):
    return lambda **edits: write_cell(tmp_path, **edits)


@pytest.fixture(scope="session")
def coarse_cell(tmp_path_factory):
    """The nominal arms on a 30 mm grid: |M'_m| small enough for brute-force search."""
    path = write_cell(tmp_path_factory.mktemp("coarse"), grid_spacing="grid_spacing = 0.030")
    return load_config(path)


OUT_OF_VIEW = (0.6, 0.5)  # m: on the table's plane, beyond the camera's image


@pytest.fixture
def hide(monkeypatch):
    """hide("card") or hide("block"): from then on a person lays the goal card, or puts the block down,
    outside the camera's view, wherever a task or a hand says it goes (any MuJoCo cell, the virtual one's too)."""
    from dualarm_sim.physics.simulation import PhysicsCell

    def hide_(what: str) -> None:
        name = {"card": "place_goal", "block": "place_block"}[what]
        put = getattr(PhysicsCell, name)
        monkeypatch.setattr(PhysicsCell, name, lambda self, xy, yaw=0.0: put(self, OUT_OF_VIEW, 0.0))

    return hide_
