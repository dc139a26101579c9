"""Read a plumefleet ``.rrd`` back into plain Python (rerun-sdk's ``RrdReader``).

For checks and post-processing without the viewer: :func:`read_recording` gives, per entity
path, its static components and its temporal rows (sorted by ``sim_time``), with
``sim_time`` in seconds and every component as the Python value of one row.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Recording", "read_recording"]

_CONTROL = ("rerun.controls.RowId", "log_time")


@dataclass
class Recording:
    """``static[entity][component]``: the value; ``rows[entity]``: a list of dicts, one per
    temporal row (keys ``sim_time`` (s), ``pso_iteration`` and component names such as
    ``Scalars:scalars``)."""

    static: dict[str, dict[str, Any]] = field(default_factory=lambda: defaultdict(dict))
    rows: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))

    def entities(self) -> set[str]:
        """Every entity path with data (static or temporal)."""
        return set(self.static) | set(self.rows)

    def column(self, entity: str, component: str) -> list[Any]:
        """One component's values over an entity's rows, in sim_time order."""
        return [r[component] for r in self.rows.get(entity, []) if r.get(component) is not None]


def read_recording(path: Path) -> Recording:
    """Every chunk of the first recording in ``path`` (blueprints are skipped)."""
    import pyarrow as pa
    import rerun as rr

    rec = Recording()
    for chunk in rr.chunk.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n not in _CONTROL]
        columns = {}
        for name in names:
            col = batch.column(name)
            if name == "sim_time":
                columns[name] = [None if v is None else v / 1e9
                                 for v in col.cast(pa.int64()).to_pylist()]  # fmt: skip
            else:
                columns[name] = col.to_pylist()
        entity = chunk.entity_path
        if chunk.is_static:
            for name, values in columns.items():
                rec.static[entity][name] = values[-1]
            continue
        for i in range(batch.num_rows):
            rec.rows[entity].append({name: values[i] for name, values in columns.items()})
    for rows in rec.rows.values():
        rows.sort(key=lambda r: (r.get("sim_time") is None, r.get("sim_time") or 0.0))
    return rec
