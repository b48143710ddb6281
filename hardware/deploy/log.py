"""The deploy run's log: JSON lines, one record per event, flushed as written (what `dualarm deploy` keeps)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np


class DeployLog:
    """JSON lines, one record per event, flushed as written; `on_record` sees each record too."""

    def __init__(self, path: str | Path, on_record: Callable[[dict], None] | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", encoding="utf-8")
        self._t0 = time.monotonic()
        self.on_record = on_record
        self.records = 0

    def elapsed(self) -> float:
        """Seconds since the log was opened: the clock of its records' `t`."""
        return time.monotonic() - self._t0

    def write(self, event: str, **fields: Any) -> dict:
        record = {"t": round(self.elapsed(), 4), "event": event, **fields}
        self._file.write(json.dumps(record, default=_jsonable) + "\n")
        self._file.flush()
        self.records += 1
        if self.on_record is not None:
            self.on_record(record)
        return record

    @property
    def closed(self) -> bool:
        return self._file.closed

    def close(self) -> None:
        self._file.close()


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, bytes):
        return value.decode("ascii", "replace")
    raise TypeError(f"{type(value).__name__} is not JSON")


def _mm(xy: np.ndarray | Sequence[float]) -> list[float]:
    return [round(1e3 * float(v), 2) for v in xy]


def mm(xy: np.ndarray | Sequence[float]) -> list[float]:
    """A position for the log: mm, rounded to 0.01."""
    return [round(1e3 * float(v), 2) for v in xy]
