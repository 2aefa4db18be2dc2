"""Reading a recording back (tests, and scripts that post-process a run).

Uses the Rerun SDK's chunk reader (``rerun.chunk.RrdReader``): every chunk
of the file's recording, by entity path. Static chunks (series names, the
screen frame) are kept apart from the temporal ones.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from rerun.chunk import RrdReader

from .paths import TIMELINE


class Recording:
    """The temporal and static chunks of an ``.rrd`` file's first recording, by entity."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        reader = RrdReader(self.path)
        self.recordings = reader.recordings()
        self.blueprints = reader.blueprints()
        self.chunks: dict[str, list[Any]] = defaultdict(list)
        self.static: dict[str, list[Any]] = defaultdict(list)
        for chunk in reader.stream():
            target = self.static if chunk.is_static else self.chunks
            target[chunk.entity_path.lstrip("/")].append(chunk)

    @property
    def properties(self) -> dict[str, Any]:
        """The recording's properties by component (``RecordingInfo:name``, ...), last value each."""
        out: dict[str, Any] = {}
        for chunk in self.static.get("__properties", []) + self.chunks.get("__properties", []):
            batch = chunk.to_record_batch()
            for col in batch.schema.names:
                if col.startswith("rerun.controls."):
                    continue
                values = batch.column(col).to_pylist()
                if values:
                    v = values[-1]
                    out[col] = v[0] if isinstance(v, list) and len(v) == 1 else v
        return out

    @property
    def name(self) -> str | None:
        """The recording's name, as the viewer shows it (None: unnamed)."""
        return self.properties.get("RecordingInfo:name")

    @property
    def application_id(self) -> str | None:
        return self.recordings[0].application_id if self.recordings else None

    @property
    def entities(self) -> set[str]:
        return set(self.chunks) | set(self.static)

    def rows(self, entity: str) -> int:
        return sum(c.num_rows for c in self.chunks.get(entity, ()))

    def column(self, entity: str, component: str, timeline: str = TIMELINE) -> tuple[np.ndarray, list]:
        """(times in s, values) of ``component`` on ``entity``, sorted by time."""
        times: list[np.ndarray] = []
        values: list = []
        for chunk in self.chunks.get(entity, ()):
            batch = chunk.to_record_batch()
            names = batch.schema.names
            if component not in names or timeline not in names:
                continue
            t = batch.column(timeline).cast("int64").to_numpy(zero_copy_only=False)
            times.append(t)
            values.extend(batch.column(component).to_pylist())
        if not times:
            return np.empty(0), []
        t = np.concatenate(times)
        order = np.argsort(t, kind="stable")
        return t[order] * 1e-9, [values[i] for i in order]

    def scalars(self, entity: str, timeline: str = TIMELINE) -> tuple[np.ndarray, np.ndarray]:
        """(times in s, values) of a one-scalar-per-row Scalars entity."""
        t, v = self.column(entity, "Scalars:scalars", timeline)
        return t, np.array([x[0] if x else np.nan for x in v], dtype=float)

    def scalar_batches(self, entity: str, timeline: str = TIMELINE) -> tuple[np.ndarray, np.ndarray]:
        """(times in s, rows x series values) of a many-scalars-per-row Scalars entity."""
        t, v = self.column(entity, "Scalars:scalars", timeline)
        return t, np.array(v, dtype=float)

    def texts(self, entity: str, component: str = "TextLog:text") -> tuple[np.ndarray, list[str]]:
        t, v = self.column(entity, component)
        return t, [x[0] if isinstance(x, list) else x for x in v]

    def static_value(self, entity: str, component: str) -> list:
        for chunk in self.static.get(entity, ()):
            batch = chunk.to_record_batch()
            if component in batch.schema.names:
                return batch.column(component).to_pylist()[-1]
        return []
