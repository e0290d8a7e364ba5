"""A campaign's results: one row per point, kept as they come and written as one columnar table.

    metric_value(summary, name)   a metric of a point's summary.json (None where the run has none)
    row_of(plan, point, result)   the row of a finished point
    Journal                       points.jsonl: each row appended (flushed) the moment it is known, so a
                                  Ctrl-C or a crash loses nothing; --resume reads it back
    write_table(path, rows, ...)  results.parquet: axes, seed, metrics, status, wall time, key, version

The Parquet file opens as it is in pandas (``pd.read_parquet``), polars and DuckDB.  Rows are in point
order whatever order the workers finished in, so the same campaign gives the same table.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Iterable

__all__ = ["metric_value", "row_of", "Journal", "write_table", "read_table", "JOURNAL", "TABLE", "VOLATILE"]

JOURNAL = "points.jsonl"
TABLE = "results.parquet"
VOLATILE = ("wall_time_s", "worker")  # columns that differ between two runs of one campaign


def metric_value(summary: dict[str, Any] | None, name: str, fault_names: Iterable[str] = ()) -> Any:
    """The value of metric ``name`` in a summary: a dotted path (``link.delivery_ratio``), a fault's field
    (``faults.<name>.recovery_s``), or a derived one (``delivered_share``: delivered over admitted frames)."""
    if not summary:
        return None
    if name == "delivered_share":
        tot = (summary.get("link_accounting") or {}).get("totals") or {}
        adm = tot.get("admitted")
        return (tot.get("delivered", 0) / adm) if adm else None
    if name.startswith("faults."):
        for f in sorted(fault_names, key=len, reverse=True):
            if name.startswith(f"faults.{f}."):
                row = next((r for r in summary.get("faults") or [] if r.get("name") == f), None)
                return _scalar(_dig(row, name[len(f"faults.{f}.") :]))
        return None
    return _scalar(_dig(summary, name))


def _dig(d: Any, path: str) -> Any:
    for p in path.split("."):
        if not isinstance(d, dict) or p not in d:
            return None
        d = d[p]
    return d


def _scalar(v: Any) -> Any:
    if v in ("inf", "-inf"):  # (summary.json writes an infinite distance so)
        return math.inf if v == "inf" else -math.inf
    if isinstance(v, bool) or v is None or isinstance(v, (int, str)):
        return v
    if isinstance(v, float):
        return None if math.isnan(v) else v
    return json.dumps(v, sort_keys=True)  # a list or mapping: kept, as text


def row_of(plan: Any, point: Any, result: dict[str, Any], version: str) -> dict[str, Any]:
    """The row of ``point`` from its worker's ``result`` (see point.run_point)."""
    summary = result.get("summary")
    row: dict[str, Any] = {"point": point.index}
    for name in plan.axes:
        row[name] = _scalar(point.values.get(name))
    row["seed"] = point.seed
    for m in plan.metrics:
        row[m] = metric_value(summary, m, plan.fault_names)
    if result["status"] != "ok":
        row["passed"] = False
    row.update(
        status=result["status"],
        error=result.get("error"),
        wall_time_s=result.get("wall_time_s"),
        worker=result.get("worker"),
        scenario_hash=point.key,
        version=version,
    )
    return row


class Journal:
    """points.jsonl: one row a line, appended and flushed as each point ends."""

    def __init__(self, folder: str | Path):
        self.path = Path(folder) / JOURNAL

    def read(self) -> dict[str, dict[str, Any]]:
        """The rows on record, by scenario hash (a torn last line, from a crash, is left out)."""
        out: dict[str, dict[str, Any]] = {}
        if not self.path.is_file():
            return out
        for line in self.path.read_text(encoding="utf-8").splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict) and "scenario_hash" in row:
                out[row["scenario_hash"]] = row
        return out

    def __enter__(self) -> "Journal":
        self._f = open(self.path, "a", encoding="utf-8")
        return self

    def add(self, row: dict[str, Any]) -> None:
        self._f.write(json.dumps(row, default=str) + "\n")
        self._f.flush()

    def __exit__(self, *exc) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()


_TEXT = ("status", "error", "worker", "scenario_hash", "version")


def _column_type(values: list[Any], text: bool = False):
    import pyarrow as pa

    kinds = {type(v) for v in values if v is not None}
    if text:
        return pa.string(), [None if v is None else str(v) for v in values]
    if not kinds:
        return pa.float64(), values
    if kinds <= {bool}:
        return pa.bool_(), values
    if kinds <= {int}:
        return pa.int64(), values
    if kinds <= {int, float}:
        return pa.float64(), [None if v is None else float(v) for v in values]
    return pa.string(), [None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in values]


def write_table(path: str | Path, rows: list[dict[str, Any]], columns: list[str], meta: dict[str, str]) -> None:
    """results.parquet from ``rows`` (in point order), with ``columns`` in that order; written to a
    temporary name and renamed, so a reader never sees half a table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = sorted(rows, key=lambda r: r["point"])
    arrays, fields = [], []
    for c in columns:
        typ, vals = _column_type([r.get(c) for r in rows], c in _TEXT)
        arrays.append(pa.array(vals, type=typ))
        fields.append(pa.field(c, typ))
    schema = pa.schema(fields, metadata={k.encode(): v.encode() for k, v in meta.items()})
    table = pa.Table.from_arrays(arrays, schema=schema)
    tmp = Path(str(path) + ".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)


def read_table(path: str | Path) -> tuple[dict[str, list[Any]], dict[str, str]]:
    """(columns as lists, the table's metadata) of a results.parquet."""
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    meta = {k.decode(): v.decode() for k, v in (t.schema.metadata or {}).items()}
    return t.to_pydict(), meta
