"""A Rerun .rrd file read back with the SDK (`rerun.chunk.RrdReader`), for tests that check what a recording holds."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader


class Rrd:
    """An .rrd file read back: static components per entity, and temporal rows per entity and timeline."""

    def __init__(self, path: Path):
        self.static: dict[str, dict[str, list]] = defaultdict(dict)
        self._rows: dict[str, list] = defaultdict(list)
        for chunk in RrdReader(path).stream().to_chunks():
            batch = chunk.to_record_batch()
            if chunk.is_static:
                for name in batch.schema.names:
                    logged = [v for v in batch.column(name).to_pylist() if v is not None]
                    if ":" in name and logged:
                        self.static[chunk.entity_path][name] = logged[-1]
            else:
                self._rows[chunk.entity_path].append(batch)

    @property
    def temporal_entities(self) -> set[str]:
        return set(self._rows)

    def timelines(self, entity: str) -> set[str]:
        return {n for b in self._rows[entity] for n in b.schema.names if ":" not in n and not n.startswith("rerun")}

    def series(self, entity: str, component: str, timeline: str) -> tuple[np.ndarray, list]:
        """(times, values) of one component on one timeline, in time order; durations in seconds."""
        times, values = [], []
        for batch in self._rows[entity]:
            if timeline not in batch.schema.names or component not in batch.schema.names:
                continue
            t = batch.column(timeline).cast("int64").to_numpy()
            times.append(t / 1e9 if str(batch.schema.field(timeline).type).startswith("duration") else t)
            values += batch.column(component).to_pylist()
        t = np.concatenate(times) if times else np.zeros(0)
        order = np.argsort(t, kind="stable")
        return t[order], [values[i] for i in order]
