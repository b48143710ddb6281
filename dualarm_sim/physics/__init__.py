"""The MuJoCo backend of the cell interface: arms, block and table composed from the CellConfig (`cell_scene`),
the servos, the randomized true cells (`randomization`), rendering and sensing, the `PhysicsCell`.

The cell's model (`cell_scene`, `servo`, `scene_file`, `randomization`) imports only the base, the task and
perception; the backend (`simulation`, `rendering`, `sensing`, `check`) also the cell interface and the
sensing model, never the envs, the experiments, training or hardware.
"""

import os


def headless_rendering() -> None:
    """Render with EGL, the headless backend that works here, unless MUJOCO_GL names another.

    Call it before mujoco is first imported: mujoco reads MUJOCO_GL once, at its import."""
    os.environ.setdefault("MUJOCO_GL", "egl")
