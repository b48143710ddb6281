"""The fast sensing path: perception's errors as a statistical model fitted to rendered frames.

The simulator senses a cell in one of two ways (`physics.sensing`): `rendered` renders the true cell's
camera and runs perception on the frames; `model` takes the truth and adds errors drawn from this
model. The model is fitted to what `rendered` measured in the same preset (`dualarm fit-noise
--sensing`, written to assets/sensing/<preset>.toml), so its errors, bias included, are perception's:

- each sense (the block on the table, a gripper's grasp point, the goal card) has three error axes,
  x, y (mm) and the third (mm of height for the gripper, deg of yaw for the block and the goal);
- a cell's calibration leaves it a bias that lasts the cell's life, drawn once per cell; every look
  adds an error of its own. Perception's errors are not normal (a tilted gripper, a corner of the
  view), so both are drawn from the fitted distributions themselves, each axis by its quantiles
  (`bias_quantiles`, `within_quantiles`); `mean`, `between_std` and `within_std` summarise them (and
  are what a model without quantiles draws from, normally);
- a look at an object inside the camera's image is refused (not found: hidden by an arm, or too
  near the border) with probability `refused`; outside it, always.

A preset with no fitted file falls back to its own `sensing.*` parameters (unbiased, unfitted; its
refusals its `sensing.drop_probability`): `SensingModel.for_preset` says which it used.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from dualarm_sim.physics.randomization import Preset, Variation

from dualarm_sim.config import ASSETS_DIR, bounded, parse_table, read_toml
from dualarm_sim.errors import ConfigError

SENSING_DIR = ASSETS_DIR / "sensing"
SENSING = ("model", "rendered")  # how the simulated controller senses (physics.sensing)
SENSES = ("block", "gripper", "goal")
# The third axis of each sense, and how to read it in SI units (m, rad) from the file's mm / deg.
THIRD_AXIS = {"block": "yaw_deg", "gripper": "z_mm", "goal": "yaw_deg"}


def si_scale(sense: str) -> np.ndarray:
    """The file's units (mm, deg) to SI (m, rad), per axis of `sense`."""
    return np.array([1e-3, 1e-3, 1e-3 if THIRD_AXIS[sense] == "z_mm" else math.pi / 180.0])


QUANTILES = 41  # per axis: every 2.5 %, the extremes included


def _vector(lo: float, hi: float) -> Any:
    return bounded((0.0, 0.0, 0.0), lo, hi)


def _draw(quantiles: tuple[float, ...], rng: np.random.Generator) -> np.ndarray:
    """One value per axis from (3 x QUANTILES) quantiles, axis after axis: the inverse of their CDF."""
    table = np.asarray(quantiles, float).reshape(3, -1)
    at = rng.random(3) * (table.shape[1] - 1)
    low = np.minimum(at.astype(int), table.shape[1] - 2)
    weight = at - low
    rows = np.arange(3)
    return table[rows, low] * (1.0 - weight) + table[rows, low + 1] * weight


@dataclass(frozen=True)
class ErrorModel:
    """One sense's errors (x mm, y mm, and z mm or yaw deg: `THIRD_AXIS`)."""

    refused: float = bounded(0.0, 0.0, 1.0)  # share of looks that find nothing
    mean: tuple[float, float, float] = _vector(-100.0, 100.0)
    between_std: tuple[float, float, float] = _vector(0.0, 100.0)  # of a cell's bias
    within_std: tuple[float, float, float] = _vector(0.0, 100.0)  # of one look about it
    looks: int = bounded(0, 0, 10**9)  # looks the fit saw (0: not fitted)
    # x, y, third axis, QUANTILES each; empty: normal
    bias_quantiles: tuple[float, ...] = bounded((), -1000.0, 1000.0)
    within_quantiles: tuple[float, ...] = bounded((), -1000.0, 1000.0)

    def __post_init__(self) -> None:
        for name in ("bias_quantiles", "within_quantiles"):
            n = len(getattr(self, name))
            if n and (n % 3 or n < 6):
                raise ConfigError(f"'{name}' holds three axes' quantiles, at least two each; got {n} numbers")

    def bias(self, sense: str, rng: np.random.Generator) -> np.ndarray:
        """A cell's lasting error, SI."""
        if self.bias_quantiles:
            return si_scale(sense) * _draw(self.bias_quantiles, rng)
        return si_scale(sense) * (np.array(self.mean) + np.array(self.between_std) * rng.standard_normal(3))

    def look(self, sense: str, bias: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
        """One look's error, SI; None when the look is refused."""
        if rng.random() < self.refused:
            return None
        if self.within_quantiles:
            return bias + si_scale(sense) * _draw(self.within_quantiles, rng)
        return bias + si_scale(sense) * np.array(self.within_std) * rng.standard_normal(3)


@dataclass(frozen=True)
class SensingModel:
    preset: str = ""
    fitted_by: str = ""  # the command that fitted it; "" for a preset's own, unfitted sensing numbers
    block: ErrorModel = ErrorModel()
    gripper: ErrorModel = ErrorModel()
    goal: ErrorModel = ErrorModel()

    def __getitem__(self, sense: str) -> ErrorModel:
        return getattr(self, sense)

    @property
    def fitted(self) -> bool:
        return bool(self.fitted_by)

    @classmethod
    def for_preset(cls, preset: Preset | None) -> SensingModel:
        """assets/sensing/<preset>.toml when it was fitted; else the preset's own sensing numbers, drawn at
        nominal (the mean of their distributions is not known here: the nominal value is the preset's
        centre for the presets shipped)."""
        if preset is None:
            return cls()
        path = SENSING_DIR / f"{preset.name}.toml"
        if path.exists():
            return load_sensing_model(path)
        return cls.unfitted(preset.draw(np.random.default_rng(0)))

    @classmethod
    def unfitted(cls, variation: Variation) -> SensingModel:
        """What the randomization's `sensing.*` parameters say of one frame, for a look of several."""
        from dualarm_sim.perception.eye import OBSERVATION_FRAMES, SIGHTING_FRAMES

        mm, deg = variation.first("sensing.position_noise_mm"), variation.first("sensing.yaw_noise_deg")
        drop = variation.first("sensing.drop_probability")
        observed = (mm / math.sqrt(OBSERVATION_FRAMES),) * 2
        # A cell's lasting error (its camera's pose error) is the same in every frame: averaging does not shrink it.
        bias_mm, bias_deg = variation.first("sensing.position_bias_mm"), variation.first("sensing.yaw_bias_deg")
        lasting = (bias_mm, bias_mm, bias_deg)
        block = ErrorModel(
            refused=drop, between_std=lasting, within_std=(*observed, deg / math.sqrt(OBSERVATION_FRAMES))
        )
        goal = ErrorModel(refused=drop, between_std=lasting, within_std=block.within_std)
        gripper = ErrorModel(between_std=(bias_mm,) * 3, within_std=(mm / math.sqrt(SIGHTING_FRAMES),) * 3)
        return cls(preset=variation.preset, block=block, gripper=gripper, goal=goal)


def load_sensing_model(path: str | Path) -> SensingModel:
    path = Path(path)
    return parse_table(read_toml(path, "sensing model"), SensingModel, path)


def save_sensing_model(model: SensingModel, path: str | Path) -> None:
    """The model as TOML, every number in the file's units (mm, deg), rounded to what a fit can tell."""
    lines = [
        "# Perception's errors in rendered frames, fitted (dualarm_sim/sensing/sensing_model.py).",
        f"# Refit with: {model.fitted_by}" if model.fitted_by else "# Not fitted.",
        f'preset = "{model.preset}"',
        f'fitted_by = "{model.fitted_by}"',
    ]
    for sense in SENSES:
        m = asdict(model[sense])
        lines += ["", f"[{sense}]  # x mm, y mm, {THIRD_AXIS[sense].replace('_', ' ')}"]
        for key, value in m.items():
            shown = (
                value
                if isinstance(value, int)
                else (f"[{', '.join(f'{v:.4f}' for v in value)}]" if isinstance(value, tuple) else f"{value:.4f}")
            )
            lines.append(f"{key} = {shown}")
    Path(path).write_text("\n".join(lines) + "\n")


def fit(cells: list[list[np.ndarray | None]], sense: str, in_view: list[list[bool]] | None = None) -> ErrorModel:
    """The error model of one sense from the errors rendered sensing made, one list per cell (each look's
    error in SI, None for a refused look): the pooled within-cell spread, the spread of the cells' means
    beyond what their looks' noise explains, and the share refused of the looks at an object inside the
    true camera's image (`in_view`, the same lists' shape; default: all)."""
    if not any(cells):
        raise ConfigError(f"no {sense} looks to fit a sensing model to")
    inside = in_view if in_view is not None else [[True] * len(c) for c in cells]
    to_file = 1.0 / si_scale(sense)
    seen = [np.array([to_file * e for e in cell if e is not None]) for cell in cells]
    seen = [c for c in seen if len(c)]
    visible = [
        e for cell, flags in zip(cells, inside, strict=True) for e, flag in zip(cell, flags, strict=True) if flag
    ]
    refused = sum(e is None for e in visible) / len(visible) if visible else 1.0
    looks = int(sum(len(c) for c in cells))
    if not seen:
        return ErrorModel(refused=refused, looks=looks)
    everything = np.concatenate(seen)
    # A cell's looks about their own mean spread less than about the cell's bias, by (n - 1) / n in variance.
    residuals = np.concatenate(
        [(c - c.mean(axis=0)) * math.sqrt(len(c) / (len(c) - 1)) for c in seen if len(c) > 1] or [np.zeros((1, 3))]
    )
    within = np.sqrt((residuals**2).mean(axis=0))
    means = np.array([c.mean(axis=0) for c in seen])
    spread = means.var(axis=0, ddof=1) if len(seen) > 1 else np.zeros(3)
    between = np.sqrt(np.maximum(0.0, spread - within**2 * np.mean([1.0 / len(c) for c in seen])))
    # The cells' means hold their looks' noise too: shrunk about the mean to the biases' own spread.
    shrink = np.where(spread > 0, between / np.sqrt(np.where(spread > 0, spread, 1.0)), 0.0)
    mean_of_all = everything.mean(axis=0)
    biases = mean_of_all + (means - mean_of_all) * shrink
    probabilities = np.linspace(0.0, 100.0, QUANTILES)

    def quantiles(values: np.ndarray) -> tuple[float, ...]:
        return tuple(float(v) for v in np.percentile(values, probabilities, axis=0).T.ravel())

    def xyz(v: np.ndarray) -> tuple[float, float, float]:
        return float(v[0]), float(v[1]), float(v[2])

    return ErrorModel(
        refused=float(refused),
        mean=xyz(mean_of_all),
        between_std=xyz(between),
        within_std=xyz(within),
        looks=looks,
        bias_quantiles=quantiles(biases),
        within_quantiles=quantiles(residuals),
    )


def sample(
    model: ErrorModel, sense: str, in_view: list[list[bool]], rng: np.random.Generator
) -> list[list[np.ndarray | None]]:
    """Errors the model makes over cells with these looks (whether each was at an object in view): what
    `fit` takes, for comparing with rendered sensing."""
    cells = []
    for flags in in_view:
        bias = model.bias(sense, rng)
        cells.append([model.look(sense, bias, rng) if flag else None for flag in flags])
    return cells
