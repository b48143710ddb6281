"""The cell seen from above, for the envs' `render()`: drawn for the kinematic envs, shown in a window.

Matplotlib without pyplot for the drawing (its own Agg canvas: no backend, no global figure), so a
picture costs the same on a machine without a display; pyplot only for the "human" window.
"""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from dualarm_sim.config import CellConfig
from dualarm_sim.task.workspace import Workspace

WIDTH, HEIGHT, DPI = 640, 480, 100  # px: the default cell camera's frames, so both kinds of env draw alike
ARROW = 0.04  # m, the length of the block's and the goal's yaw arrows
_REGION_COLOURS = ("#9db8dd", "#e2a39e", "#f2c318")  # M'_L only, M'_R only, M'_m


class TopView:
    """M' (each arm's share and the mutual one), both bases, and the block's and the goal's poses as arrows."""

    def __init__(self, ws: Workspace, config: CellConfig):
        self._figure = Figure(figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI)
        self._canvas = FigureCanvasAgg(self._figure)
        ax = self._figure.add_axes((0, 0, 1, 1))
        reach = ws.reach.astype(bool)
        for points, colour in zip(
            (reach[0] & ~reach[1], reach[1] & ~reach[0], reach[0] & reach[1]), _REGION_COLOURS, strict=True
        ):
            ax.scatter(ws.points[points, 0], ws.points[points, 1], s=6, marker="s", linewidths=0, c=colour)
        for base in config.bases:
            ax.add_patch(Circle((base.x, base.y), config.arm.base_radius, color="0.35"))
            ax.quiver(
                base.x,
                base.y,
                np.cos(base.yaw),
                np.sin(base.yaw),
                angles="xy",
                scale_units="xy",
                scale=1 / ARROW,
                color="k",
                width=0.004,
            )
        pose = dict(angles="xy", scale_units="xy", scale=1 / ARROW, pivot="middle", width=0.008)
        self._block = ax.quiver(0, 0, 1, 0, color="k", label="block", **pose)
        self._goal = ax.quiver(0, 0, 1, 0, color="#1a9850", label="goal", **pose)
        ax.legend(loc="upper right", fontsize=8)
        ax.set_aspect("equal")
        ax.set_axis_off()

    def draw(self, block_xy: np.ndarray, block_yaw: float, goal_xy: np.ndarray, goal_yaw: float) -> np.ndarray:
        """The picture, (HEIGHT, WIDTH, 3) uint8, of the block at (xy m, yaw rad) and the goal pose."""
        for arrow, xy, yaw in ((self._block, block_xy, block_yaw), (self._goal, goal_xy, goal_yaw)):
            arrow.set_offsets([xy])
            arrow.set_UVC(np.cos(yaw), np.sin(yaw))
        self._canvas.draw()
        return np.asarray(self._canvas.buffer_rgba())[..., :3].copy()


class Window:
    """A window that shows each frame as the episode runs (render_mode "human")."""

    def __init__(self, title: str, fps: float):
        import matplotlib.pyplot as plt  # the GUI backend loads only where a window is asked for

        self._plt, self._pause = plt, 1.0 / fps
        self._figure, ax = plt.subplots(num=title, figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI)
        ax.set_axis_off()
        self._image = None

    def show(self, frame: np.ndarray) -> None:
        if self._image is None:
            self._image = self._figure.axes[0].imshow(frame)
        else:
            self._image.set_data(frame)
        self._plt.pause(self._pause)  # draws the frame and lets the window handle its events

    def close(self) -> None:
        self._plt.close(self._figure)
