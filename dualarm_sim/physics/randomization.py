"""Domain randomization of the physics cell: named parameters, presets, one variation per episode.

Every parameter has a unit, a nominal value, the physically possible range,
and a group (servos; geometry and calibration; contact and mass; sensing;
appearance). A preset (`assets/randomization/<name>.toml`) gives some of them
a distribution:

    [servo.deadband_us]
    dist = "uniform"        # or "normal" (mean, std, optional low/high to truncate) or "fixed" (value)
    low = 0.0
    high = 10.0

A normal's std, low and high may each be a list of one number per value drawn (one per servo, arm or
axis: an identified cell knows its base's zero better than its wrist's).

A variation is one draw of every parameter the preset names (the rest stay
nominal), from a seed alone. It describes the *true* cell; the controller
keeps believing the nominal `cell.toml` (its IK, its pulse map), which is
where sim-to-real errors come from. Geometry changes make a new CellConfig
and recompose the MJCF (`true_config`); the others change model fields in
place (`apply_to_model`), or the measurement (`sensing.*`, read by the env).

A preset that names an unknown parameter, a negative range, or a distribution
that can reach outside the parameter's physical range is a ConfigError.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

if TYPE_CHECKING:
    from dualarm_sim.physics.cell_scene import CellScene

from dualarm_sim.config import ASSETS_DIR, CellConfig, read_toml
from dualarm_sim.errors import ConfigError

PRESET_DIR = ASSETS_DIR / "randomization"
INF = math.inf


@dataclass(frozen=True)
class Parameter:
    name: str
    group: str
    unit: str
    nominal: float
    lo: float  # the physically possible range of one value
    hi: float
    count: int  # values per draw (one per servo, per arm, per axis ...)
    doc: str


def _p(name: str, group: str, unit: str, nominal: float, lo: float, hi: float, count: int, doc: str) -> Parameter:
    return Parameter(name, group, unit, nominal, lo, hi, count, doc)


PARAMETERS: dict[str, Parameter] = {
    p.name: p
    for p in (
        # servos (the true servos; the pulse map the controller uses stays nominal)
        _p(
            "servo.calibration_offset_deg",
            "servos",
            "deg",
            0.0,
            -45,
            45,
            10,
            "each servo's zero error, left base..wrist_roll then right",
        ),
        _p("servo.deadband_us", "servos", "us", 0.0, 0, 100, 1, "deadband of every servo"),
        _p("servo.speed_scale", "servos", "x", 1.0, 0.05, 20, 1, "servo speed against the nominal"),
        _p("servo.gain_scale", "servos", "x", 1.0, 0.05, 20, 1, "position-loop stiffness against the nominal"),
        _p("servo.backlash_deg", "servos", "deg", 0.0, 0, 10, 1, "gear lash of every servo"),
        _p("servo.torque_scale", "servos", "x", 1.0, 0.05, 20, 1, "torque limits against the nominal"),
        _p("servo.move_noise_deg", "servos", "deg", 0.0, 0, 10, 1, "random error per servo per move, 1 sigma"),
        # geometry and calibration (the true cell against what cell.toml says)
        _p(
            "geometry.link_error_mm",
            "geometry",
            "mm",
            0.0,
            -30,
            30,
            3,
            "humerus, forearm, wrist-to-grasp length errors (both arms)",
        ),
        _p("geometry.base_offset_mm", "geometry", "mm", 0.0, -50, 50, 4, "left x, y, right x, y base position errors"),
        _p("geometry.base_yaw_deg", "geometry", "deg", 0.0, -20, 20, 2, "left, right base yaw errors"),
        _p("geometry.table_height_mm", "geometry", "mm", 0.0, -15, 15, 1, "table top above where the bases think"),
        _p("geometry.camera_offset_mm", "geometry", "mm", 0.0, -100, 100, 3, "camera position error x, y, z"),
        _p("geometry.camera_fovy_deg", "geometry", "deg", 0.0, -10, 10, 1, "camera vertical field-of-view error"),
        # contact and mass
        _p("contact.finger_friction", "contact", "mu", 1.0, 0.0, 3, 1, "finger pads' sliding friction"),
        _p("contact.toothpick_friction", "contact", "mu", 1.0, 0.0, 3, 1, "toothpick's sliding friction"),
        _p("contact.table_friction", "contact", "mu", 1.0, 0.0, 3, 1, "table's sliding friction"),
        _p("contact.block_mass_scale", "contact", "x", 1.0, 0.1, 10, 1, "block mass against the nominal"),
        _p("contact.block_size_scale", "contact", "x", 1.0, 0.8, 1.2, 1, "block size against the nominal"),
        _p("contact.release_delay_s", "contact", "s", 0.0, 0, 2, 1, "extra wait before the gripper opens"),
        # sensing (applied by the env to what it observes)
        _p("sensing.position_noise_mm", "sensing", "mm", 0.0, 0, 50, 1, "pose measurement noise, 1 sigma per axis"),
        _p("sensing.yaw_noise_deg", "sensing", "deg", 0.0, 0, 45, 1, "yaw measurement noise, 1 sigma"),
        _p(
            "sensing.drop_probability",
            "sensing",
            "p",
            0.0,
            0,
            1,
            1,
            "chance that a look finds nothing: a vision fault, as on the real cell (the sensing model's refusals)",
        ),
        # appearance (rendered images only)
        _p("appearance.light_offset_m", "appearance", "m", 0.0, -2, 2, 3, "top light position offset"),
        _p("appearance.light_brightness", "appearance", "x", 1.0, 0, 3, 1, "top light intensity scale"),
        _p("appearance.block_rgb", "appearance", "rgb", 0.0, -1, 1, 3, "block colour shift"),
        _p("appearance.table_rgb", "appearance", "rgb", 0.0, -1, 1, 3, "table colour shift"),
        # Last, so that adding it left every earlier parameter's draws from a seed as they were.
        _p(
            "appearance.card_rgb",
            "appearance",
            "rgb",
            0.0,
            -1,
            0,
            3,
            "printed ArUco cards' colour shift: white paper greyed or yellowed (never whiter than white)",
        ),
        # The camera's own noise on a rendered frame (physics/rendering.py camera_noise), after the cards.
        _p("camera.pixel_noise", "camera", "DN", 0.0, 0, 40, 1, "sensor noise on each colour value, 1 sigma (0..255)"),
        _p("camera.blur_px", "camera", "px", 0.0, 0, 5, 1, "defocus: a Gaussian blur's sigma"),
        _p("camera.exposure_scale", "camera", "x", 1.0, 0.3, 3, 1, "exposure: every colour value times this"),
        _p("camera.depth_noise_mm", "camera", "mm", 0.0, 0, 20, 1, "depth frame noise per pixel, 1 sigma"),
        # A D435's published depth errors (paper_cell.toml); last, and 0 (off) by default, so the presets
        # that leave them out draw and render exactly as before they existed.
        _p(
            "camera.depth_rms_at_1m_mm",
            "camera",
            "mm",
            0.0,
            0,
            50,
            1,
            "depth noise growing as Z^2 (Intel's RMS = Z^2 s / (f B)): its 1 sigma at Z = 1 m",
        ),
        _p("camera.depth_unit_mm", "camera", "mm", 0.0, 0, 10, 1, "depth quantised to this unit (0: not quantised)"),
        _p(
            "camera.invalid_band_px",
            "camera",
            "px",
            0.0,
            0,
            200,
            1,
            "columns at the depth frame's left edge with no depth (0)",
        ),
        _p(
            "sensing.position_bias_mm",
            "sensing",
            "mm",
            0.0,
            0,
            50,
            1,
            "a cell's lasting pose error of every look, 1 sigma per axis (its camera's pose error), unfitted sensing",
        ),
        _p(
            "sensing.yaw_bias_deg",
            "sensing",
            "deg",
            0.0,
            0,
            45,
            1,
            "a cell's lasting yaw error of the block's and the goal's looks, 1 sigma, unfitted sensing only",
        ),
    )
}


Bound = float | tuple[float, ...]  # one number for every value drawn, or one per value (a normal's)
PER_VALUE = ("std", "low", "high")  # a normal's keys that may give one number per value


@dataclass(frozen=True)
class Distribution:
    kind: str  # fixed, uniform, normal
    value: float = 0.0
    low: Bound = -INF
    high: Bound = INF
    mean: float = 0.0
    std: Bound = 0.0

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.kind == "fixed":
            return np.full(n, self.value)
        if self.kind == "uniform":
            return rng.uniform(self.low, self.high, n)
        out = rng.normal(self.mean, self.std, n)
        return np.clip(out, self.low, self.high)  # a truncated normal: the declared bounds hold

    @property
    def support(self) -> tuple[float, float]:
        if self.kind == "fixed":
            return self.value, self.value
        return float(np.min(self.low)), float(np.max(self.high))


@dataclass(frozen=True)
class Preset:
    name: str
    distributions: dict  # parameter name -> Distribution

    def draw(self, rng: np.random.Generator) -> Variation:
        """One variation: every named parameter drawn, in the registry's order (so the seed fixes it)."""
        values = {}
        for name, param in PARAMETERS.items():
            dist = self.distributions.get(name)
            values[name] = tuple(dist.sample(rng, param.count)) if dist else (param.nominal,) * param.count
        return Variation(self.name, values)

    def with_fixed(self, name: str, value: float) -> Preset:
        """This preset with parameter `name` held at `value` (every servo, arm or axis alike): a sweep's point."""
        param = PARAMETERS.get(name)
        if param is None:
            raise ConfigError(f"unknown parameter '{name}' (known: {', '.join(PARAMETERS)})")
        if not param.lo <= value <= param.hi:
            raise ConfigError(
                f"{name} = {value:g} {param.unit} is outside what is physical ([{param.lo:g}, {param.hi:g}])"
            )
        return Preset(f"{self.name}, {name} = {value:g}", {**self.distributions, name: Distribution("fixed", value)})


# Set when the MJCF is composed (with geometry.*): the block's size, the actuators' gain and force range.
_COMPOSED = ("contact.block_size_scale", "servo.gain_scale", "servo.torque_scale")


@dataclass(frozen=True)
class Variation:
    preset: str
    values: dict  # parameter name -> tuple of floats

    def __getitem__(self, name: str) -> tuple:
        return self.values[name]

    def first(self, name: str) -> float:
        return float(self.values[name][0])

    def changed(self) -> dict:
        """The parameters away from nominal, rounded, for info and recordings."""
        return {
            k: [round(float(x), 4) for x in v]
            for k, v in self.values.items()
            if any(x != PARAMETERS[k].nominal for x in v)
        }

    def describe(self) -> str:
        lines = [f"{k} = {', '.join(f'{x:g}' for x in v)} {PARAMETERS[k].unit}" for k, v in self.changed().items()]
        return f"variation of preset '{self.preset}'" + ("".join(f"\n  {line}" for line in lines) or ": nominal")

    @property
    def recompose(self) -> bool:
        """Does the true cell differ in what the MJCF holds (a new one), or only in model fields?"""
        return any(k.startswith("geometry.") or k in _COMPOSED for k in self.changed())


def load_preset(name_or_path: str | Path) -> Preset:
    """A preset by name from assets/randomization/, or by path; validated."""
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        path = PRESET_DIR / f"{path}.toml"
    raw = read_toml(path, "randomization preset")
    dists = {}
    for group, table in raw.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: '{group}' must be a table of parameters")
        for key, spec in table.items():
            name = f"{group}.{key}"
            if name not in PARAMETERS:
                known = ", ".join(PARAMETERS)
                raise ConfigError(f"{path}: unknown parameter '{name}' (known: {known})")
            dists[name] = _distribution(spec, PARAMETERS[name], path)
    return Preset(path.stem, dists)


def _finite(v: object) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _distribution(spec: object, param: Parameter, path: Path) -> Distribution:
    where = f"{path}: [{param.name}]"
    if not isinstance(spec, dict) or "dist" not in spec:
        raise ConfigError(f'{where} must be a table with \'dist\' = "fixed", "uniform" or "normal"')
    kind = spec["dist"]
    allowed = {"fixed": {"value"}, "uniform": {"low", "high"}, "normal": {"mean", "std", "low", "high"}}
    if not isinstance(kind, str) or kind not in allowed:
        raise ConfigError(f"{where} dist must be fixed, uniform or normal, got {kind!r}")
    extra = set(spec) - allowed[kind] - {"dist"}
    if extra:
        raise ConfigError(f"{where} unknown key(s) {sorted(extra)} for dist = {kind!r}")
    numbers: dict = {}
    for key in allowed[kind] & set(spec):
        v = spec[key]
        if kind == "normal" and key in PER_VALUE and isinstance(v, list):
            if len(v) != param.count or not all(_finite(x) for x in v):
                raise ConfigError(f"{where} '{key}' must be a number or {param.count} finite numbers, got {v!r}")
            numbers[key] = tuple(float(x) for x in v)
            continue
        if not _finite(v):
            raise ConfigError(f"{where} '{key}' must be a finite number, got {v!r}")
        numbers[key] = float(v)
    needed = {"fixed": {"value"}, "uniform": {"low", "high"}, "normal": {"mean", "std"}}[kind]
    if not needed <= set(numbers):
        raise ConfigError(f"{where} dist = {kind!r} needs {sorted(needed)}")
    dist = Distribution(kind, **numbers)
    if kind == "uniform" and np.any(np.greater(dist.low, dist.high)):
        raise ConfigError(f"{where} low {dist.low:g} is above high {dist.high:g}")
    if kind == "normal" and np.min(dist.std) < 0:
        raise ConfigError(f"{where} std must not be negative, got {dist.std}")
    lo, hi = dist.support
    if lo < param.lo or hi > param.hi:
        raise ConfigError(
            f"{where} can draw values in [{lo:g}, {hi:g}] {param.unit}, outside what is physical "
            f"([{param.lo:g}, {param.hi:g}]); bound it (a normal takes low/high)"
        )
    return dist


# -- applying a variation ---------------------------------------------------------------------------


def true_config(nominal: CellConfig, v: Variation) -> CellConfig:
    """The cell as it really is under `v`: geometry, servos and block size (what needs the MJCF or servo model)."""
    link = np.array(v["geometry.link_error_mm"]) * 1e-3
    arm = dataclasses.replace(
        nominal.arm,
        humerus=nominal.arm.humerus + link[0],
        forearm=nominal.arm.forearm + link[1],
        wrist_to_grasp=nominal.arm.wrist_to_grasp + link[2],
    )
    offset = np.array(v["geometry.base_offset_mm"]) * 1e-3
    yaw = np.radians(v["geometry.base_yaw_deg"])
    bases = dataclasses.replace(
        nominal.bases,
        **{
            side: dataclasses.replace(
                nominal.bases[i],
                x=nominal.bases[i].x + offset[2 * i],
                y=nominal.bases[i].y + offset[2 * i + 1],
                yaw=nominal.bases[i].yaw + yaw[i],
            )
            for i, side in enumerate(("left", "right"))
        },
    )
    s = nominal.physics.servo
    cal = np.radians(v["servo.calibration_offset_deg"])
    offsets = dataclasses.replace(
        s.calibration_offset,
        left=tuple(np.add(s.calibration_offset.left, cal[:5])),
        right=tuple(np.add(s.calibration_offset.right, cal[5:])),
    )
    servo = dataclasses.replace(
        s,
        calibration_offset=offsets,
        deadband_us=s.deadband_us + v.first("servo.deadband_us"),
        speed=s.speed * v.first("servo.speed_scale"),
        stiffness=tuple(k * v.first("servo.gain_scale") for k in s.stiffness),
        backlash=s.backlash + math.radians(v.first("servo.backlash_deg")),
        torque_limit=tuple(t * v.first("servo.torque_scale") for t in s.torque_limit),
        move_noise=s.move_noise + math.radians(v.first("servo.move_noise_deg")),
    )
    scale = v.first("contact.block_size_scale")
    size = (nominal.block.size[0] * scale, nominal.block.size[1] * scale, nominal.block.size[2] * scale)
    cam = nominal.camera
    camera = dataclasses.replace(
        cam,
        position=tuple(np.add(cam.position, np.array(v["geometry.camera_offset_mm"]) * 1e-3)),
        fovy=cam.fovy + math.radians(v.first("geometry.camera_fovy_deg")),
    )
    return dataclasses.replace(
        nominal,
        arm=arm,
        bases=bases,
        block=dataclasses.replace(nominal.block, size=size),
        camera=camera,
        physics=dataclasses.replace(nominal.physics, servo=servo),
    )


def apply_to_model(model: mujoco.MjModel, data: mujoco.MjData, cell: CellScene, v: Variation) -> None:
    """Change the compiled model's fields in place: friction, block mass, table height, appearance
    (the cards' tint multiplies their print: the black stays black, the white greys or yellows), and the
    constants that follow from them in `data`'s model.

    `cell` is the CellScene the model was compiled with (its ids)."""
    for geom in cell.finger_geoms.ravel():
        model.geom_friction[geom, 0] = v.first("contact.finger_friction")
    model.geom_friction[cell.toothpick_geom, 0] = v.first("contact.toothpick_friction")
    table = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    model.geom_friction[table, 0] = v.first("contact.table_friction")
    model.geom_pos[table, 2] = 1e-3 * v.first("geometry.table_height_mm")
    scale = v.first("contact.block_mass_scale")
    model.body_mass[cell.block_body] *= scale
    model.body_inertia[cell.block_body] *= scale
    light = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, "top_light")
    model.light_pos[light] += np.array(v["appearance.light_offset_m"])
    model.light_diffuse[light] *= v.first("appearance.light_brightness")
    cards = [(geom, "appearance.card_rgb") for geom in (cell.goal_geom, *cell.fiducial_geoms)]
    # The table's colour is its material's: a geom colour other than MuJoCo's default replaces it, so the
    # shift starts from the material's (from the geom's default grey, any shift turned the table grey).
    model.geom_rgba[table] = model.mat_rgba[model.geom_matid[table]]
    for geom, name in ((cell.block_geom, "appearance.block_rgb"), (table, "appearance.table_rgb"), *cards):
        model.geom_rgba[geom, :3] = np.clip(model.geom_rgba[geom, :3] + np.array(v[name]), 0.0, 1.0)
    # The world's geoms' poses (the table's), which no step recomputes, and the masses' inverse weights:
    # without this the block stood on, the goal card lay in, a table that was not there, and a light
    # block was solved with the nominal block's weights (it diverged at 2 ms).
    mujoco.mj_setConst(model, data)
