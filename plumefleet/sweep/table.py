"""The results' table of a sweep: one CSV row per case, written and flushed as each case
ends (a sweep that dies keeps every row it had), found again by its case's key for
``--resume``; and the same table as Parquet (pyarrow) when asked for.

Columns (:data:`COLUMNS`): the case (scenario, spec, noise, planner, seed, kind), ``status``
(``ok`` or ``failed``), ``reason`` (why it failed), its figures
(plumefleet.sweep.fleet_model.fly_fleet_model; empty where not known), ``wall_s`` (the
case's own wall time on its worker) and ``trace`` (JSON: [[sim s, error of the estimate m],
...] per iteration; [] for missions).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from plumefleet.sweep.grid import SweepCase, SweepError

__all__ = ["COLUMNS", "SweepTable", "latest_rows", "read_table", "write_parquet"]

CASE_COLUMNS = ("scenario", "spec", "noise", "planner", "seed", "kind")
FIGURE_COLUMNS = ("converged", "iterations", "sim_time_s", "samples", "estimate_error_m",
                  "gbest_error_m", "fit_error_m", "close_t_s", "close_samples",
                  "min_separation_m", "failure")  # fmt: skip
COLUMNS = (*CASE_COLUMNS, "status", "reason", *FIGURE_COLUMNS, "wall_s", "trace")
_INT = {"seed", "iterations", "samples", "close_samples"}
_FLOAT = {"noise", "sim_time_s", "estimate_error_m", "gbest_error_m", "fit_error_m",
          "close_t_s", "min_separation_m", "wall_s"}  # fmt: skip


class SweepTable:
    """The CSV at ``path``, open for rows. A new table refuses a file that exists unless
    ``resume``: then rows are appended to it and the cases it holds as ``ok`` are
    :attr:`done` (a failed one runs again; its new row, later in the file, is the one that
    counts: :func:`latest_rows`). Raises SweepError for a file that cannot be written, or
    one to resume that is not a sweep's table."""

    def __init__(self, path: Path, resume: bool = False) -> None:
        self.path = path
        exists = path.exists()
        if exists and not resume:
            raise SweepError(f"{path} exists: give --resume to go on with it, or another --out")
        kept = latest_rows(read_table(path)) if exists else []
        self.done: set[tuple] = {_row_key(r) for r in kept if r["status"] == "ok"}
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file = path.open("a", newline="", encoding="utf-8")
            if exists:  # a row a kill cut short goes: the next row starts on a line of its own
                self._file.truncate(path.read_bytes().rfind(b"\n") + 1)
        except OSError as exc:
            raise SweepError(f"{path}: cannot write the table: {exc.strerror}") from None
        self._writer = csv.DictWriter(self._file, COLUMNS)
        if not exists:
            self._writer.writeheader()
            self._file.flush()

    def add(self, case: SweepCase, figures: dict[str, Any] | None, reason: str | None,
            wall_s: float) -> dict[str, Any]:  # fmt: skip
        """Write the row of ``case``: its ``figures`` (None: it failed, for ``reason``);
        returns the row."""
        row: dict[str, Any] = {c: getattr(case, c) for c in CASE_COLUMNS}
        reason = " ".join(reason.split()) if reason else None  # one line of the CSV
        row |= {"status": "ok" if figures is not None else "failed", "reason": reason,
                "wall_s": round(wall_s, 3)}  # fmt: skip
        row |= {c: (figures or {}).get(c) for c in FIGURE_COLUMNS}
        row["trace"] = (figures or {}).get("trace", [])
        self._write(row)
        self._file.flush()
        if figures is not None:
            self.done.add(case.key)
        return row

    def _write(self, row: dict[str, Any]) -> None:
        out = {c: _cell(row.get(c)) for c in COLUMNS}
        out["trace"] = json.dumps(row.get("trace") or [])
        self._writer.writerow(out)

    def close(self) -> None:
        self._file.close()


def read_table(path: Path) -> list[dict[str, Any]]:
    """The rows of a sweep's CSV, typed (numbers, booleans, None for empty cells, the trace
    as a list); a last line cut short (the sweep was killed while writing it) is left out.
    Raises SweepError for a file that is not a sweep's table."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SweepError(f"{path}: cannot read the table: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise SweepError(f"{path}: not a sweep table (not text)") from None
    text = text[: text.rfind("\n") + 1]
    reader = csv.DictReader(io.StringIO(text, newline=""))
    if tuple(reader.fieldnames or ()) != COLUMNS:
        raise SweepError(f"{path}: not a sweep table (its columns differ)")
    return [_typed(r, path, n) for n, r in enumerate(reader, start=2)]


def latest_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each case's last row (a resumed sweep appends a failed case's second try), in the
    order of those rows."""
    last: dict[tuple, dict[str, Any]] = {}
    for row in rows:
        last.pop(_row_key(row), None)
        last[_row_key(row)] = row
    return list(last.values())


def write_parquet(rows: list[dict[str, Any]], path: Path) -> None:
    """``rows`` (read_table's) as a Parquet file; the trace stays JSON text. Raises
    SweepError without pyarrow or when the file cannot be written."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise SweepError("Parquet needs pyarrow: pip install 'plumefleet[parquet]'") from None
    columns = {c: [r[c] for r in rows] for c in COLUMNS}
    columns["trace"] = [json.dumps(t) for t in columns["trace"]]
    try:
        pq.write_table(pa.table(columns), path)
    except (OSError, pa.ArrowException) as exc:
        raise SweepError(f"{path}: cannot write Parquet: {exc}") from None


def _cell(value: Any) -> Any:
    """A CSV cell: empty for None and non-finite numbers, floats to 6 decimals."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    return round(value, 6) if isinstance(value, float) else value


def _typed(raw: dict[str, str], path: Path, line: int) -> dict[str, Any]:
    row: dict[str, Any] = {}
    if None in raw or None in raw.values():  # more cells than columns, or fewer
        raise SweepError(f"{path}:{line}: a row that is not a sweep's")
    try:
        for column, text in raw.items():
            if column == "trace":
                row[column] = json.loads(text) if text else []
            elif text == "":
                row[column] = None
            elif column in _INT:
                row[column] = int(text)
            elif column in _FLOAT:
                row[column] = float(text)
            elif column == "converged":
                row[column] = text == "True"
            else:
                row[column] = text
    except (ValueError, TypeError):
        raise SweepError(f"{path}:{line}: a row that is not a sweep's") from None
    if row["status"] not in ("ok", "failed"):
        raise SweepError(f"{path}:{line}: status {row['status']!r} is neither ok nor failed")
    return row


def _row_key(row: dict[str, Any]) -> tuple:
    return row["scenario"], row["noise"], row["planner"], row["seed"], row["kind"]
