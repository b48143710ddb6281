"""Frames of the cell's top camera, rendered headless: what a camera above the simulated table sees.

One renderer setup for every user of the images (the virtual camera of deploy, recordings, rendered
sensing): no multisampling, shadows, reflections or skybox. A software (Mesa) render is about 2.5x
faster without multisampling, and a third faster again without the rest, none of which a camera shows.
"""

from __future__ import annotations

import threading
from contextlib import nullcontext
from typing import TYPE_CHECKING, Self

from dualarm_sim.physics import headless_rendering

headless_rendering()  # before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from dualarm_sim.config import CellConfig  # noqa: E402
from dualarm_sim.perception.camera_model import CameraModel, block_hull, block_in_view  # noqa: E402

if TYPE_CHECKING:
    from dualarm_sim.physics.simulation import PhysicsCell
    from dualarm_sim.randomization import Variation

_OFF = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX)


class TopCamera:
    """RGB and depth frames of a cell's `top` camera at width x height pixels.

    The renderer belongs to the thread that made it (a GL context does) and to one compiled model; a
    recomposed cell (a randomized one) gets a new renderer at its first frame."""

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self._renderer: mujoco.Renderer | None = None
        self._model: mujoco.MjModel | None = None

    def frames(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        camera: int,
        depth: bool = False,
        lock: threading.Lock | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The colour frame, (height, width, 3) uint8, and with `depth` the aligned depth frame, (height, width)
        metres along the optical axis (else None). `lock` is held while the scene is read from `data`, when
        another thread steps it (the virtual SSC-32)."""
        with lock if lock is not None else nullcontext():
            renderer = self._scene(model, data, camera)
        colour = renderer.render().copy()
        if not depth:
            return colour, None
        renderer.enable_depth_rendering()
        try:
            return colour, renderer.render().copy()
        finally:
            renderer.disable_depth_rendering()

    def _scene(self, model: mujoco.MjModel, data: mujoco.MjData, camera: int) -> mujoco.Renderer:
        if self._renderer is None or self._model is not model:
            self.close()
            quality = model.vis.quality
            samples, quality.offsamples = quality.offsamples, 0  # the context reads it once, at creation
            try:
                self._renderer = mujoco.Renderer(model, self.height, self.width)
            finally:
                quality.offsamples = samples
            self._model = model
        self._renderer.update_scene(data, camera=camera)
        for flag in _OFF:
            self._renderer.scene.flags[flag] = False
        return self._renderer

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
            self._model = None


class CellCamera:
    """A physics cell's `top` camera with the pinhole the controller believes (`model`, cell.toml's by default):
    it renders the true (randomized) cell, and vision measures through `model`, as on a real cell.

    `lock`: held while the scene is read from the simulation, when another thread steps it
    (`hardware.virtual_cell.VirtualSSC32`). The renderer is made on the first `read`, in the
    thread that reads (a GL context belongs to one thread). `noise`: a randomization Variation whose
    camera.* parameters every frame gets (`camera_noise`), drawn from `rng`.
    """

    has_depth = True

    def __init__(
        self,
        physics: PhysicsCell,
        config: CellConfig | None = None,
        lock: threading.Lock | None = None,
        noise: Variation | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.physics = physics
        self.model = CameraModel.from_config(config if config is not None else physics.config)
        self._lock = lock
        self._top = TopCamera(self.model.width, self.model.height)
        self.noise, self.rng = noise, rng if rng is not None else np.random.default_rng()  # a Variation's camera

    def read(self) -> np.ndarray:
        return self.read_with_depth(depth=False)[0]

    def read_with_depth(self, depth: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """The colour frame and the aligned depth frame (m along the optical axis), as a D435 gives both."""
        p = self.physics
        frame, depth_frame = self._top.frames(p.model, p.data, p.scene.camera, depth=depth, lock=self._lock)
        return (frame, depth_frame) if self.noise is None else camera_noise(frame, depth_frame, self.noise, self.rng)

    def close(self) -> None:
        self._top.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def sees_block(
    physics: PhysicsCell, config: CellConfig, xy: np.ndarray, lock: threading.Lock | None = None, margin: float = 0.0
) -> bool:
    """Whether `config`'s camera sees a block at xy whole, `margin` px inside the image, no arm of
    `physics` (in its present pose) in the way."""
    camera = CameraModel.from_config(config)
    if not block_in_view(camera, config.block.size, xy, margin):
        return False
    corners = block_hull(xy, config.block.size)
    with lock if lock is not None else nullcontext():
        return unobstructed(physics, camera.position, corners[corners[:, 2] > 0], physics.scene.block_body)


def visible(physics: PhysicsCell, points: np.ndarray, body: int) -> bool:
    """Whether the true camera (the cell as it really is) sees `points` (n, 3) of `body`: all inside its
    image and nothing else in the way. The simulation's truth, for scoring what perception refused."""
    camera = CameraModel.from_config(physics.truth)
    if not camera.in_view(camera.project(points)).all():
        return False
    return unobstructed(physics, camera.position, points, body)


def unobstructed(physics: PhysicsCell, eye: np.ndarray, points: np.ndarray, body: int) -> bool:
    """No geom but the table's and `body`'s on the rays from `eye` to `points` (what the renderer draws)."""
    m, d = physics.model, physics.data
    groups = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)  # what the renderer draws by default
    geom = np.zeros(1, dtype=np.int32)
    for target in np.asarray(points, float):
        ray = target - eye
        hit = mujoco.mj_ray(m, d, eye, ray / np.linalg.norm(ray), groups, 1, body, geom)
        if 0 <= hit < np.linalg.norm(ray) - 1e-4 and geom[0] >= 0 and m.geom_bodyid[geom[0]] != 0:
            return False  # something other than the table (an arm) is in the way
    return True


def camera_noise(
    frame: np.ndarray, depth: np.ndarray | None, v: Variation, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray | None]:
    """A rendered frame (and depth frame) as the variation `v`'s camera takes it: exposure, defocus, sensor
    noise on the colours, noise on the depth. A render is exact; a camera is not, and perception must
    hold on what a camera gives."""
    import cv2

    image = frame.astype(np.float32) * np.float32(v.first("camera.exposure_scale"))
    blur = v.first("camera.blur_px")
    if blur > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur)
    image += _normals(image.shape, rng) * np.float32(v.first("camera.pixel_noise"))
    noisy = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    if depth is None:
        return noisy, None
    return noisy, _depth_noise(depth, v, rng)


def _depth_noise(depth: np.ndarray, v: Variation, rng: np.random.Generator) -> np.ndarray:
    """The depth frame as a D435 gives it: white noise the same at every distance (`depth_noise_mm`), then
    Intel's stereo error, RMS = Z^2 s / (f B), whose 1 sigma at 1 m is `depth_rms_at_1m_mm`; depth in whole
    depth units; no depth (0) in the band at the left edge that the left imager sees and the right does not
    (about f B / Z px). The last three are 0 (off) unless a preset names them."""
    noisy = depth + _normals(depth.shape, rng) * np.float32(1e-3 * v.first("camera.depth_noise_mm"))
    at_1m = v.first("camera.depth_rms_at_1m_mm")
    if at_1m > 0:
        noisy += _normals(depth.shape, rng) * (np.float32(1e-3 * at_1m) * np.square(depth))
    unit = v.first("camera.depth_unit_mm")
    if unit > 0:
        noisy = np.rint(noisy / np.float32(1e-3 * unit)) * np.float32(1e-3 * unit)
    band = round(v.first("camera.invalid_band_px"))
    if band > 0:
        noisy[:, :band] = 0.0
    return noisy


_NORMALS = np.random.default_rng(20261216).standard_normal(4 * 640 * 480 * 3, dtype=np.float32)  # 15 MB


def _normals(shape: tuple, rng: np.random.Generator) -> np.ndarray:
    """Standard normals for one frame: a window of a fixed table at a random start. Each pixel's value is
    a normal independent of its neighbours' and of the same pixel's in other frames (the windows of two
    frames start apart), which is what a sensor's noise is; drawing a frame's worth afresh would cost
    ten times as much as the rest of the frame's noise."""
    n = int(np.prod(shape))
    table = (
        _NORMALS
        if 2 * n <= len(_NORMALS)
        else np.random.default_rng(rng.integers(2**32)).standard_normal(4 * n, dtype=np.float32)
    )
    start = int(rng.integers(len(table) - n))
    return table[start : start + n].reshape(shape)
