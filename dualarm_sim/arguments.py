"""What a command-line value may be: one argparse type per kind of value, checked where it is parsed.

Every option of `dualarm` takes one of these (the CLI's property test holds it to that), so a wrong
value is one line on stderr and exit code 2 before any work starts, never a traceback after it. An
output path is checked for a known kind and a writable place before the work, so none is lost.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

SEED_MAX = 2**32 - 1  # numpy's SeedSequence and torch.manual_seed both take it
PICTURE_SUFFIXES = (".png", ".pdf", ".svg")  # what matplotlib writes without extra packages
SSC32_BAUD_RATES = (2400, 9600, 38400, 115200)  # the board's baud-rate jumpers


class Parser(argparse.ArgumentParser):
    """argparse with the house's error form: one line on stderr naming the option, exit code 2 (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


@dataclass(frozen=True)
class Count:
    """A whole number in [lo, hi]."""

    lo: int = 0
    hi: int = 10**9

    def __call__(self, text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if not self.lo <= value <= self.hi:
            raise argparse.ArgumentTypeError(f"must be a whole number in [{self.lo:,}, {self.hi:,}], got {value:,}")
        return value


seed = Count(0, SEED_MAX)  # a random seed


@dataclass(frozen=True)
class Number:
    """A finite number in [lo, hi] (or (lo, hi] with strict_lo)."""

    lo: float = -math.inf
    hi: float = math.inf
    strict_lo: bool = False
    unit: str = ""

    def __call__(self, text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if (value <= self.lo if self.strict_lo else value < self.lo) or value > self.hi:
            low = "(" if self.strict_lo else "["
            unit = f" {self.unit}" if self.unit else ""
            raise argparse.ArgumentTypeError(f"must lie in {low}{self.lo:g}, {self.hi:g}]{unit}, got {value:g}")
        return value


def positive(hi: float = math.inf, unit: str = "") -> Number:
    """A finite number above zero."""
    return Number(0.0, hi, strict_lo=True, unit=unit)


fraction = Number(0.0, 1.0)  # a probability


@dataclass(frozen=True)
class Numbers:
    """n comma-separated finite numbers, e.g. a pose 'X,Y,DEG' (each times `scale`)."""

    n: int
    form: str
    scale: float = 1.0

    def __call__(self, text: str) -> tuple[float, ...]:
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            values = []
        if len(values) != self.n or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"must be {self.form} ({self.n} numbers), got {text!r}")
        return tuple(v * self.scale for v in values)


def baud(text: str) -> int:
    """One of the SSC-32's baud rates."""
    value = Count(1)(text)
    if value not in SSC32_BAUD_RATES:
        raise argparse.ArgumentTypeError(
            f"the SSC-32 runs at {', '.join(map(str, SSC32_BAUD_RATES))} baud, got {value}"
        )
    return value


@dataclass(frozen=True)
class OutputFile:
    """A file to write, of one of `suffixes`, in a place that can be written (checked now, before the work)."""

    suffixes: tuple[str, ...]

    def __call__(self, text: str) -> Path:
        path = Path(text)
        if path.suffix.lower() not in self.suffixes:
            raise argparse.ArgumentTypeError(f"must be a {' or '.join(self.suffixes)} file, got {text!r}")
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a folder; give a file name in it")
        _check_writable(path.parent, text)
        return path


def output_folder(text: str) -> Path:
    """A folder to write files into (made if missing), in a place that can be written."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, not a folder")
    _check_writable(path, text)
    return path


def _check_writable(folder: Path, text: str) -> None:
    """The nearest existing folder at or above `folder` must take a new file (tried, not guessed from modes)."""
    existing = folder.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {text}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(
            f"cannot write {text}: {existing} is not writable ({exc.strerror or exc})"
        ) from None


@dataclass(frozen=True)
class InputFile:
    """A file the command reads (its loader checks what is in it), or one of the built-in `names`.

    `kind` names the loader's file format (the CLI's property test feeds each kind broken files)."""

    kind: str
    names: tuple[str, ...] = ()  # e.g. the presets of assets/randomization/, or 'planner'

    def __call__(self, text: str) -> str | Path:
        if text in self.names:
            return text
        if not Path(text).exists():
            known = f" and not one of: {', '.join(self.names)}" if self.names else ""
            raise argparse.ArgumentTypeError(f"{text}: no such {self.kind} file{known}")
        return text if self.names else Path(text)


def stems(folder: Path) -> tuple[str, ...]:
    """The names of a folder's TOML files: what a named option (a preset, a profile, a config) may say."""
    return tuple(sorted(p.stem for p in folder.glob("*.toml")))
