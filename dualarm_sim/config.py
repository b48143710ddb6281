"""The cell configuration: `assets/cell.toml` read into frozen dataclasses.

Validation happens once, here, at the edge: a missing, mistyped, unknown or
out-of-range field raises `ConfigError` naming the field and the file. Inside
the package every number is trusted and taken from these objects only.
Angles are degrees in the file (keys ending in `_deg`) and radians here.

The cell's content hash (`CellConfig.hash`) covers the kinematic world: workspaces are cached per hash
(`task.workspace`), checkpoints and calibration files record it and refuse another cell. The `[physics]`
table, `[markers]` (printed paper) and `[camera]` are left out of it, so changing them keeps trained
policies valid. Of `[physics]` every controller reads the servo zeros too (`Cell.known_zeros`: an
identified cell's), which therefore change the moves without changing the hash.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from dualarm_sim.errors import ConfigError

if typing.TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = typing.TypeVar("T", bound="DataclassInstance")


def data_dir(name: str) -> Path:
    """The distribution's data folder `name` (assets, checkpoints): inside the package where a wheel put it
    (setup.py maps the tree's folders there), else beside the package, in the checkout (an editable install)."""
    package = Path(__file__).resolve().parent
    installed = package / name
    return installed if installed.is_dir() else package.parent / name


ASSETS_DIR = data_dir("assets")
CHECKPOINTS_DIR = data_dir("checkpoints")  # the shipped policies
DEFAULT_CELL_PATH = ASSETS_DIR / "cell.toml"

ARMS = ("left", "right")
JOINTS = ("base", "shoulder", "elbow", "wrist_pitch", "wrist_roll")


# The field helpers return Any, as dataclasses.field does when it is given a default: the field's type is its own.
def _num(lo: float | None = None, hi: float | None = None, *, strict_lo: bool = False, deg: bool = False) -> typing.Any:
    """A numeric field and its allowed range in SI units (radians); `deg`: degrees in the file."""
    return field(metadata={"lo": lo, "hi": hi, "strict_lo": strict_lo, "deg": deg})


def _positive() -> typing.Any:
    return _num(0.0, strict_lo=True)


def _angle(lo: float, hi: float, *, strict_lo: bool = False) -> typing.Any:
    return _num(lo, hi, strict_lo=strict_lo, deg=True)


def _table(key: str | None = None) -> typing.Any:
    """A sub-table, filled by the loader; `key` when the file names it differently."""
    return field(default=None, metadata={"key": key, "table": True})


def choice(default: str, options: tuple[str, ...]) -> typing.Any:
    """A string field that must be one of `options`."""
    return field(default=default, metadata={"choices": options})


def bounded(
    default: float | tuple[float, ...], lo: float | None = None, hi: float | None = None, *, strict_lo: bool = False
) -> typing.Any:
    """A numeric field with a default and an allowed range."""
    return field(default=default, metadata={"lo": lo, "hi": hi, "strict_lo": strict_lo})


@dataclass(frozen=True)
class JointLimits:
    """(low, high) per joint in radians; the zero of each joint is described in cell.toml."""

    BARE_KEYS = True  # the file's table is named joint_limits_deg already: keys are the joint names

    base: tuple[float, float] = _angle(-math.pi, math.pi)
    shoulder: tuple[float, float] = _angle(-math.pi, math.pi)
    elbow: tuple[float, float] = _angle(-math.pi, math.pi)
    wrist_pitch: tuple[float, float] = _angle(-math.pi, math.pi)
    wrist_roll: tuple[float, float] = _angle(-math.pi, math.pi)

    def as_rows(self) -> tuple[tuple[float, float], ...]:
        """(low, high) of each joint, in JOINTS order."""
        return tuple(getattr(self, joint) for joint in JOINTS)


def _length(hi: float) -> typing.Any:
    """A length above zero and at most `hi` metres."""
    return _num(0.0, hi, strict_lo=True)


@dataclass(frozen=True)
class ArmGeometry:
    """A small desktop arm's dimensions (m). The upper bounds, about three times an AL5A's, are
    what the model, the grid and the servo figures are made for; a longer link is a typo (mm for m)."""

    shoulder_height: float = _length(0.3)
    shoulder_offset: float = _num(-0.1, 0.1)
    humerus: float = _length(0.3)
    forearm: float = _length(0.3)
    wrist_to_grasp: float = _length(0.2)
    gripper_opening: float = _length(0.1)
    base_radius: float = _length(0.2)
    link_radius: float = _length(0.05)
    joint_limits: JointLimits = _table("joint_limits_deg")


@dataclass(frozen=True)
class BasePose:
    x: float = _num(-2.0, 2.0)
    y: float = _num(-2.0, 2.0)
    yaw: float = _angle(-2 * math.pi, 2 * math.pi)  # the direction the arm faces at base angle 0


@dataclass(frozen=True)
class Bases:
    left: BasePose = _table()
    right: BasePose = _table()

    def __getitem__(self, arm: int) -> BasePose:
        return (self.left, self.right)[arm]

    def __iter__(self) -> typing.Iterator[BasePose]:
        return iter((self.left, self.right))


@dataclass(frozen=True)
class ServoChannels:
    left: tuple[int, ...] = _num(0, 31)
    right: tuple[int, ...] = _num(0, 31)


@dataclass(frozen=True)
class Servos:
    pulse_min_us: int = _num(0, 3000)
    pulse_max_us: int = _num(0, 3000)
    travel: float = _angle(0.0, 2 * math.pi, strict_lo=True)
    channels: ServoChannels = _table()


@dataclass(frozen=True)
class Task:
    grasp_height: float = _positive()
    approach_height: float = _num(0.0, 0.5)
    grid_spacing: float = _num(0.001, 0.1)
    orientation_tolerance: float = _angle(0.0, math.pi, strict_lo=True)
    block_symmetry: float = _angle(0.0, 2 * math.pi, strict_lo=True)
    max_steps: int = _num(1, 10_000)


@dataclass(frozen=True)
class Block:
    size: tuple[float, float, float] = _positive()
    mass: float = _positive()
    toothpick_diameter: float = _positive()
    toothpick_length: float = _positive()


@dataclass(frozen=True)
class Camera:
    width: int = _num(1, 10_000)
    height: int = _num(1, 10_000)
    # The vertical field alone: MuJoCo and the pinhole model take square pixels, the horizontal field follows.
    fovy: float = _angle(0.0, math.pi, strict_lo=True)
    position: tuple[float, float, float] = _num(-5.0, 5.0)


@dataclass(frozen=True)
class CalibrationOffsets:
    """Each servo's error of its zero (base .. wrist_roll), radians; zero in the nominal cell."""

    BARE_KEYS = True  # the file's table is named calibration_offset_deg already: keys are the arm names

    left: tuple[float, ...] = _angle(-math.pi / 4, math.pi / 4)
    right: tuple[float, ...] = _angle(-math.pi / 4, math.pi / 4)

    def __getitem__(self, arm: int) -> tuple[float, ...]:
        return (self.left, self.right)[arm]


@dataclass(frozen=True)
class ServoModel:
    """How a hobby servo turns (dualarm_sim.physics.servo); the nominal cell's are noise-free."""

    speed: float = field(
        metadata={"lo": 0.0, "hi": 100 * math.pi, "strict_lo": True, "deg": True, "key": "speed_deg_s"}
    )  # rad/s of the motor
    deadband_us: float = _num(0.0, 100.0)
    backlash: float = _angle(0.0, math.pi / 18)
    move_noise: float = _angle(0.0, math.pi / 18)  # random error of each servo per move, 1 sigma
    stiffness: tuple[float, ...] = _positive()  # N m / rad per joint: the position loop's gain at the joint
    torque_limit: tuple[float, ...] = _positive()  # N m per joint
    gripper_force: float = _positive()  # N, each finger pad's squeeze at the force limit
    calibration_offset: CalibrationOffsets = _table("calibration_offset_deg")


@dataclass(frozen=True)
class Physics:
    """The MuJoCo cell's numbers that are not geometry: the kinematic world does not depend on them."""

    timestep: float = _num(1e-4, 0.01)
    settle_time: float = _num(0.0, 10.0)  # s the cell is left to settle after each move's last segment
    servo: ServoModel = _table()


@dataclass(frozen=True)
class Markers:
    """The printed ArUco cards (dualarm_sim.perception.markers), each given by its black square's side (m).

    Printed at true size: the camera measures the goal's pose and the grippers' from these sides, so a
    card printed scaled must be measured and its side written here. The bounds are what the camera can
    read: a square under 5 mm is a few pixels from 0.6 m, one over 0.15 m covers much of the table."""

    goal_size: float = _num(0.005, 0.15)  # the goal card laid on the table
    gripper_size: float = _num(0.005, 0.03)  # each gripper's fiducial: at 0.03 its card is the servo top's 40 mm length
    # The grasp point (between the finger pads) from the fiducial's printed centre, in the gripper's frame (x
    # along its yaw, z up), m: measured on the gripper. A camera that sees the card knows where the hand is.
    fiducial_to_grasp: tuple[float, float, float] = _num(-0.2, 0.2)


@dataclass(frozen=True)
class CellConfig:
    """Everything the kinematic model, the physics cell and the hardware share."""

    arm: ArmGeometry = _table()
    bases: Bases = _table()
    servos: Servos = _table()
    task: Task = _table()
    block: Block = _table()
    camera: Camera = _table()
    physics: Physics = _table()
    markers: Markers = _table()
    source: str = field(default="<built-in>", compare=False)

    @property
    def hash(self) -> str:
        """Short content hash of every number the kinematic world depends on (not the file's path or comments).

        [physics] is left out: a policy learnt in the kinematic env, or a cached
        workspace, is as valid for a cell whose servos or timestep differ. So are
        [markers] (the cards are printed paper) and [camera] (where it hangs changes
        what is seen, not where the arms reach or how a move turns the block).
        """
        payload = dataclasses.asdict(self)
        for key in ("source", "physics", "markers", "camera"):
            payload.pop(key)
        text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# -- loading ------------------------------------------------------------------


def load_config(path: str | Path | None = None) -> CellConfig:
    """Read and validate a cell file (default: the shipped nominal cell)."""
    path = Path(path) if path is not None else DEFAULT_CELL_PATH
    raw = read_toml(path, "cell config")
    config = dataclasses.replace(parse_table(raw, CellConfig, path), source=str(path))
    _check_consistency(config, path)
    return config


def read_toml(path: Path, what: str) -> dict:
    """A TOML file as a dict; a missing or malformed file is a ConfigError naming it."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read {what}: {exc}") from None


def _file_key(cls: type, f: dataclasses.Field) -> str:
    if f.metadata.get("key"):
        return f.metadata["key"]
    bare = getattr(cls, "BARE_KEYS", False)
    return f.name + "_deg" if f.metadata.get("deg") and not bare else f.name


def parse_table(raw: dict, cls: type[T], path: Path, prefix: str = "") -> T:
    """Build dataclass `cls` from a TOML table, checking every key, type and range."""
    hints = typing.get_type_hints(cls)
    fields = {_file_key(cls, f): f for f in dataclasses.fields(cls) if f.name != "source"}
    where = f"[{prefix}] " if prefix else ""
    for key in raw:
        if key not in fields:
            raise ConfigError(f"{path}: {where}unknown key '{key}' (expected one of: {', '.join(fields)})")
    values = {}
    for key, f in fields.items():
        name = f"{prefix}.{key}" if prefix else key
        ftype = hints[f.name]
        if key not in raw:
            if f.default is dataclasses.MISSING or f.metadata.get("table"):
                raise ConfigError(f"{path}: missing field '{name}'")
            continue  # the dataclass default
        if isinstance(ftype, type) and dataclasses.is_dataclass(ftype):
            if not isinstance(raw[key], dict):
                raise ConfigError(f"{path}: '{name}' must be a table, got {type(raw[key]).__name__}")
            values[f.name] = parse_table(raw[key], ftype, path, name)
        else:
            values[f.name] = _parse_value(raw[key], ftype, f, name, path)
    return cls(**values)


def _parse_value(value: object, ftype: typing.Any, f: dataclasses.Field, name: str, path: Path) -> typing.Any:
    if typing.get_origin(ftype) is tuple:
        args = typing.get_args(ftype)
        if not isinstance(value, list):
            raise ConfigError(f"{path}: '{name}' must be a list, got {type(value).__name__} {value!r}")
        if args[-1] is not Ellipsis and len(value) != len(args):
            raise ConfigError(f"{path}: '{name}' must have {len(args)} entries, got {len(value)}")
        return tuple(_parse_scalar(v, args[0], f, f"{name}[{i}]", path) for i, v in enumerate(value))
    return _parse_scalar(value, ftype, f, name, path)


def _parse_scalar(value: object, ftype: typing.Any, f: dataclasses.Field, name: str, path: Path) -> typing.Any:
    if ftype is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: '{name}' must be true or false, got {value!r}")
        return value
    if ftype is str:
        options = f.metadata.get("choices")
        if not isinstance(value, str) or (options and value not in options):
            allowed = f"one of {', '.join(options)}" if options else "a string"
            raise ConfigError(f"{path}: '{name}' must be {allowed}, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path}: '{name}' must be a number, got {type(value).__name__} {value!r}")
    if ftype is int and not isinstance(value, int):
        raise ConfigError(f"{path}: '{name}' must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{path}: '{name}' must be finite, got {value!r}")
    deg = f.metadata.get("deg", False)
    unit = " deg" if deg else ""
    si = math.radians(value) if deg else value
    lo, hi, strict = f.metadata.get("lo"), f.metadata.get("hi"), f.metadata.get("strict_lo")

    def shown(bound: float) -> str:
        return f"{math.degrees(bound) if deg else bound:g}{unit}"

    if lo is not None and (si <= lo if strict else si < lo - 1e-12):
        raise ConfigError(f"{path}: '{name}' must be {'>' if strict else '>='} {shown(lo)}, got {value}{unit}")
    if hi is not None and si > hi + 1e-12:
        raise ConfigError(f"{path}: '{name}' must be <= {shown(hi)}, got {value}{unit}")
    return int(si) if ftype is int else float(si)


def _check_consistency(c: CellConfig, path: Path) -> None:
    """Relations between fields that no single range can express."""
    for joint in JOINTS:
        lo, hi = getattr(c.arm.joint_limits, joint)
        if lo >= hi:
            raise ConfigError(f"{path}: 'arm.joint_limits_deg.{joint}' must be [low, high] with low < high")
    if c.servos.pulse_min_us >= c.servos.pulse_max_us:
        raise ConfigError(f"{path}: 'servos.pulse_min_us' must be below 'servos.pulse_max_us'")
    for arm in ARMS:
        if len(getattr(c.servos.channels, arm)) != len(JOINTS) + 1:
            raise ConfigError(
                f"{path}: 'servos.channels.{arm}' must list {len(JOINTS) + 1} channels ({', '.join(JOINTS)}, gripper)"
            )
    if len(set(c.servos.channels.left + c.servos.channels.right)) != 2 * (len(JOINTS) + 1):
        raise ConfigError(f"{path}: 'servos.channels' gives one SSC-32 channel to two servos")
    for name in ("stiffness", "torque_limit"):
        if len(getattr(c.physics.servo, name)) != len(JOINTS):
            raise ConfigError(f"{path}: 'physics.servo.{name}' must list {len(JOINTS)} values ({', '.join(JOINTS)})")
    for arm in ARMS:
        if len(getattr(c.physics.servo.calibration_offset, arm)) != len(JOINTS):
            raise ConfigError(
                f"{path}: 'physics.servo.calibration_offset_deg.{arm}' must list {len(JOINTS)} "
                f"offsets ({', '.join(JOINTS)})"
            )
    if c.bases.left.x >= c.bases.right.x:
        raise ConfigError(f"{path}: 'bases.left.x' must be less than 'bases.right.x' (x runs left to right)")
    block_top = c.block.size[2]
    if not block_top < c.task.grasp_height < block_top + c.block.toothpick_length:
        raise ConfigError(
            f"{path}: 'task.grasp_height' must lie on the toothpick, between the block top "
            f"({block_top:g} m) and the toothpick tip ({block_top + c.block.toothpick_length:g} m)"
        )
    copies = 2 * math.pi / c.task.block_symmetry
    if abs(copies - round(copies)) > 1e-9:
        raise ConfigError(f"{path}: 'task.block_symmetry_deg' must divide 360")
