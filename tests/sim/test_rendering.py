"""The camera renders a still scene once, and what it gives is what rendering every frame anew gives."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dualarm_sim.perception.camera_fit import calibrate, marks
from dualarm_sim.perception.eye import Eye
from dualarm_sim.physics.randomization import load_preset
from dualarm_sim.physics.rendering import _OFF, CellCamera, TopCamera, camera_noise
from dualarm_sim.physics.simulation import PhysicsCell, randomized_cell

pytestmark = [pytest.mark.physics, pytest.mark.render]


class _Rerendered:
    """The reference: every frame rendered anew by a plain `mujoco.Renderer` (no multisampling, as the cell's
    camera), the variation's whole camera noise drawn on each."""

    def __init__(self, camera: CellCamera, rng: np.random.Generator) -> None:
        self.model, self.physics, self.noise, self.rng = camera.model, camera.physics, camera.noise, rng
        model = self.physics.model
        samples, model.vis.quality.offsamples = model.vis.quality.offsamples, 0
        try:
            self.renderer = mujoco.Renderer(model, self.model.height, self.model.width)
        finally:
            model.vis.quality.offsamples = samples

    def read(self) -> np.ndarray:
        return self.read_with_depth(depth=False)[0]

    def read_with_depth(self, depth: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        r = self.renderer
        r.update_scene(self.physics.data, camera=self.physics.scene.camera)
        for flag in _OFF:
            r.scene.flags[flag] = False
        colour = r.render().copy()
        distance = None
        if depth:
            r.enable_depth_rendering()
            distance = r.render().copy()
            r.disable_depth_rendering()
        if self.noise is None:
            return colour, distance
        return camera_noise(colour, distance, self.noise, self.rng)

    def close(self) -> None:
        self.renderer.close()


def _wide_cell(config, seed: int = 3) -> tuple[PhysicsCell, object]:
    variation = load_preset("wide").draw(np.random.default_rng(seed))
    return randomized_cell(config, variation), variation


def test_a_still_scene_is_rendered_once_and_a_changed_one_again(cell):
    physics, _ = _wide_cell(cell)
    physics.reset((0.02, 0.12), 0.4)
    top = TopCamera(cell.camera.width, cell.camera.height)
    reference = _Rerendered(CellCamera(physics), np.random.default_rng(0))
    try:
        for _ in range(2):
            colour, depth = top.frames(physics.model, physics.data, physics.scene.camera, depth=True)
            assert depth is not None
            expected, expected_depth = reference.read_with_depth()
            assert np.array_equal(colour, expected) and np.array_equal(depth, expected_depth)
        assert top.renders == 1
        physics.place_block((-0.03, 0.15), 1.1)
        colour, _ = top.frames(physics.model, physics.data, physics.scene.camera)
        assert top.renders == 2 and np.array_equal(colour, reference.read())
    finally:
        top.close()
        reference.close()


def test_a_looks_frames_and_poses_are_those_of_frames_rendered_anew(cell):
    """Each frame of a still scene gets its own noise, drawn as before: the same frames, so the same poses."""
    physics, variation = _wide_cell(cell)
    physics.reset((0.02, 0.12), 0.4)
    camera = CellCamera(physics, cell, noise=variation, rng=np.random.default_rng(7))
    reference = _Rerendered(camera, np.random.default_rng(7))
    try:
        for depth in (False, True, True, False):
            frame, distance = camera.read_with_depth(depth)
            expected, expected_distance = reference.read_with_depth(depth)
            assert np.array_equal(frame, expected)
            assert (distance is None) == (expected_distance is None)
            assert distance is None or np.array_equal(distance, expected_distance)
        assert camera._top.renders == 1
        fast, plain = Eye(camera, cell), Eye(reference, cell)
        seen, expected_seen = fast.block(), plain.block()
        assert np.array_equal(seen[0].xy, expected_seen[0].xy) and seen[0].yaw == expected_seen[0].yaw
        grasp, yaw = fast.gripper(0)
        expected_grasp, expected_yaw = plain.gripper(0)
        assert np.array_equal(grasp, expected_grasp) and yaw == expected_yaw
    finally:
        camera.close()
        reference.close()


def test_a_calibration_on_still_frames_fits_the_camera_frames_rendered_anew_fit(cell):
    physics, variation = _wide_cell(cell)
    points = marks(cell, 4)
    fitted = []
    for make in (lambda c: c, lambda c: _Rerendered(c, np.random.default_rng(5))):
        physics.reset((0.0, 0.0), 0.0)
        camera = make(CellCamera(physics, cell, noise=variation, rng=np.random.default_rng(5)))
        try:
            fitted.append(calibrate(camera, cell, lambda k, xy: physics.place_block(xy, 0.7 * k), points, depth=True))
        finally:
            camera.close()
    (fast, fast_rms), (plain, plain_rms) = fitted
    assert np.array_equal(fast.position, plain.position) and fast.fovy == plain.fovy and fast_rms == plain_rms


def test_a_frames_sensor_noise_is_each_pixels_normal_rounded_and_clipped():
    """The compiled noise pass against numpy's float32 arithmetic: over- and under-exposed pixels clip, and a
    value half-way between two levels rounds to the even one."""
    from dualarm_sim.physics.rendering import _noisy

    rng = np.random.default_rng(5)
    image = rng.uniform(-30.0, 290.0, (48, 64, 3)).astype(np.float32)
    image[0, :4, 0] = [2.5, 3.5, -0.5, 255.5]
    normals = rng.standard_normal(image.shape, dtype=np.float32)
    normals[0, :4, 0] = 0.0
    for sigma in (np.float32(0.0), np.float32(2.7)):
        expected = np.clip(np.rint(normals * sigma + image), 0, 255).astype(np.uint8)
        assert np.array_equal(_noisy(image, normals, sigma), expected)
    assert list(_noisy(image, normals, np.float32(0.0))[0, :4, 0]) == [2, 4, 0, 255]
