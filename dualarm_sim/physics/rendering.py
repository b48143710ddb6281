"""Frames of the cell's top camera, rendered headless: what a camera above the simulated table sees.

One renderer setup for every user of the images (the virtual camera of deploy, recordings, rendered
sensing): no multisampling, shadows, reflections or skybox. A software (Mesa) render is about 2.5x
faster without multisampling, and a third faster again without the rest, none of which a camera shows;
without the shadow map (4096² texels, unused with shadows off) a renderer starts in 30 ms, not 0.7 s.

A scene at rest is rendered once: a camera's frames of a still cell differ by the sensor's noise alone
(`camera_noise`), so the frames of a look (perception averages several) and of a calibration mark
reuse one render, each with its own noise drawn, which is what rendering each anew gives, pixel for pixel.
"""

from __future__ import annotations

import threading
from contextlib import nullcontext
from typing import TYPE_CHECKING, Self

from dualarm_sim.physics import headless_rendering

headless_rendering()  # before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from dualarm_sim.config import CellConfig  # noqa: E402
from dualarm_sim.perception.camera_model import CameraModel, block_hull, block_in_view  # noqa: E402

if TYPE_CHECKING:
    from dualarm_sim.physics.randomization import Variation
    from dualarm_sim.physics.simulation import PhysicsCell

_OFF = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX)


class TopCamera:
    """RGB and depth frames of a cell's `top` camera at width x height pixels.

    The renderer belongs to the thread that made it (a GL context does) and to one compiled model; a
    recomposed cell (a randomized one) gets a new renderer at its first frame, in the thread's one GL
    context of this size (the first renderer in a context costs 0.8 s in Mesa, a later one 20 ms)."""

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self._renderer: _Renderer | None = None
        self._shown = b""  # `_scene_key` of the scene rendered last
        self._colour: np.ndarray | None = None
        self._depth: np.ndarray | None = None
        self.renders = 0  # the scenes rendered (a frame of a scene seen before is not one)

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
            shown = _scene_key(model, data, camera)
            if self._renderer is None or self._renderer.model is not model:
                self.close()  # and forgets the scene shown: the new renderer draws it
                self._renderer = _Renderer(model, self.width, self.height)
            if shown != self._shown:
                self._renderer.update(data, camera)
                self._shown, self._colour, self._depth = shown, None, None
        renderer = self._renderer
        if self._colour is None or (depth and self._depth is None):
            fresh = self._colour is None
            self._colour, distance = renderer.render(depth)
            self._depth = distance if depth else None
            self.renders += fresh
        if not depth:
            return self._colour.copy(), None
        assert self._depth is not None  # rendered above
        return self._colour.copy(), self._depth.copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
            self._shown, self._colour, self._depth = b"", None, None

    def __getstate__(self) -> dict:
        # A GL context belongs to its process and thread and cannot be pickled: a copy (an env sent to a
        # subprocess) makes its own at its first frame.
        return {**self.__dict__, "_renderer": None, "_shown": b"", "_colour": None, "_depth": None}


_GL = threading.local()  # this thread's GL contexts, one per frame size: kept for the thread's life


class _Renderer:
    """`mujoco.Renderer`'s colour and depth frames, in the thread's shared GL context of this size (made
    once), without multisampling or a shadow map (the context reads both once, at creation)."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        contexts: dict = _GL.__dict__.setdefault("contexts", {})
        if (width, height) not in contexts:
            contexts[width, height] = mujoco.GLContext(width, height)
        self._gl = contexts[width, height]
        self._gl.make_current()
        self.model = model
        self.scene = mujoco.MjvScene(model, maxgeom=1000)  # this cell draws about 80
        self._option, self._camera = mujoco.MjvOption(), mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        quality = model.vis.quality
        samples, shadows = quality.offsamples, quality.shadowsize
        quality.offsamples, quality.shadowsize = 0, 0
        try:
            self._context: mujoco.MjrContext | None = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        finally:
            quality.offsamples, quality.shadowsize = samples, shadows
        self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._size = (height, width)
        drawn = np.asarray(self._option.geomgroup, bool)[np.clip(model.geom_group, 0, 5)]
        alpha = np.where(model.geom_matid >= 0, model.mat_rgba[model.geom_matid, 3], model.geom_rgba[:, 3])
        self._opaque = bool(np.all(alpha[drawn] >= 1.0))

    def update(self, data: mujoco.MjData, camera: int) -> None:
        self._camera.fixedcamid = camera
        mujoco.mjv_updateScene(
            self.model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene
        )
        for flag in _OFF:
            self.scene.flags[flag] = False

    def render(self, depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The colour frame and with `depth` the depth frame (m along the optical axis), as mujoco.Renderer
        gives them. Where every drawn geom is opaque the colour pass's depth buffer is the depth pass's (that
        pass only recolours them for segmentation), and one pass gives both."""
        assert self._context is not None  # not closed
        self._gl.make_current()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)  # this cell's buffer
        mujoco.mjr_render(self._rect, self.scene, self._context)
        colour = np.empty((*self._size, 3), np.uint8)
        if not depth:
            mujoco.mjr_readPixels(colour, None, self._rect, self._context)
            return np.flipud(colour).copy(), None  # GL's rows run upwards
        buffer = np.empty(self._size, np.float32)
        if self._opaque:
            mujoco.mjr_readPixels(colour, buffer, self._rect, self._context)
        else:
            mujoco.mjr_readPixels(colour, None, self._rect, self._context)
            flags = self.scene.flags.copy()
            self.scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True  # as mujoco.Renderer's depth mode draws
            self.scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
            try:
                mujoco.mjr_render(self._rect, self.scene, self._context)
            finally:
                np.copyto(self.scene.flags, flags)
            mujoco.mjr_readPixels(None, buffer, self._rect, self._context)
        # The depth buffer's [0, 1] to metres, in mujoco.Renderer's arithmetic (its types, its order).
        extent = self.model.stat.extent
        far, near = np.float32(self.model.vis.map.zfar * extent), np.float32(self.model.vis.map.znear * extent)
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        return np.flipud(colour).copy(), np.flipud((d / (buffer.astype(np.float64) + c)).astype(np.float32)).copy()

    def close(self) -> None:
        if self._context is not None:
            self._gl.make_current()
            self._context.free()
            self._context = None


def _scene_key(model: mujoco.MjModel, data: mujoco.MjData, camera: int) -> bytes:
    """What a frame of `camera` shows, as bytes: where every drawn thing and light is, and its colour."""
    shown = (data.geom_xpos, data.geom_xmat, data.site_xpos, data.site_xmat, data.cam_xpos, data.cam_xmat)
    lit = (data.light_xpos, data.light_xdir, model.light_diffuse, model.light_ambient, model.light_specular)
    looks = (model.geom_rgba, model.geom_size, model.mat_rgba, model.site_rgba, model.site_size)
    return camera.to_bytes(4, "little") + b"".join(a.tobytes() for a in (*shown, *lit, *looks))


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
        self._exposed: tuple[int, np.ndarray] | None = None  # (renders, the last scene's frame through the lens)
        self.noise, self.rng = noise, rng if rng is not None else np.random.default_rng()  # a Variation's camera

    def read(self) -> np.ndarray:
        return self.read_with_depth(depth=False)[0]

    def read_with_depth(self, depth: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """The colour frame and the aligned depth frame (m along the optical axis), as a D435 gives both."""
        p = self.physics
        frame, depth_frame = self._top.frames(p.model, p.data, p.scene.camera, depth=depth, lock=self._lock)
        if self.noise is None:
            return frame, depth_frame
        if self._exposed is None or self._exposed[0] != self._top.renders:  # the lens's part: the same each frame
            self._exposed = (self._top.renders, exposed(frame, self.noise))
        return sensor_noise(self._exposed[1], depth_frame, self.noise, self.rng)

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
    return sensor_noise(exposed(frame, v), depth, v, rng)


def exposed(frame: np.ndarray, v: Variation) -> np.ndarray:
    """A rendered frame through `v`'s lens: its exposure and defocus (float32), the same for every frame of a
    still scene."""
    import cv2

    image = frame.astype(np.float32) * np.float32(v.first("camera.exposure_scale"))
    blur = v.first("camera.blur_px")
    return cv2.GaussianBlur(image, (0, 0), blur) if blur > 0 else image


def sensor_noise(
    image: np.ndarray, depth: np.ndarray | None, v: Variation, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray | None]:
    """One frame's sensor noise on an `exposed` image (left as it is) and on the depth frame, drawn from `rng`."""
    frame = _noisy(image, _normals(image.shape, rng), np.float32(v.first("camera.pixel_noise")))
    if depth is None:
        return frame, None
    return frame, _depth_noise(depth, v, rng)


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


@njit(cache=True)
def _noisy(image: np.ndarray, normals: np.ndarray, sigma: np.float32) -> np.ndarray:
    """uint8 of `image` + `sigma` `normals`, rounded half to even and clipped: numpy's float32 arithmetic in
    one pass instead of four over the frame (a fifth of the time)."""
    flat, noise = image.reshape(-1), normals.reshape(-1)
    out = np.empty(flat.shape[0], np.uint8)
    for i in range(flat.shape[0]):
        value = np.rint(np.float32(noise[i] * sigma) + flat[i])
        out[i] = 0 if value < 0 else (255 if value > 255 else np.uint8(value))
    return out.reshape(image.shape)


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
