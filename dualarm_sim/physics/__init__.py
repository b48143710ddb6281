"""The MuJoCo backend of the cell interface: arms, block and table composed from the CellConfig (`cell_scene`)."""

import os


def headless_rendering() -> None:
    """Render with EGL, the headless backend that works here, unless MUJOCO_GL names another.

    Call it before mujoco is first imported: mujoco reads MUJOCO_GL once, at its import."""
    os.environ.setdefault("MUJOCO_GL", "egl")
