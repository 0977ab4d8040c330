"""The sweep's table as Parquet (pyarrow, the ``scale`` extra): typed columns, one row per run.

The rows are those of the CSV table (``bench.sweep``: strings, floats as their ``repr``): a
column is int64 when every value is an integer literal, float64 when every value parses as a
float (``inf``/``nan`` too), else a string; an empty cell is null. Reading back gives the CSV's
strings again (``read_parquet_rows``), so a sweep resumes from either table.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from bench.errors import ConfigError

EXTRA = "pip install -e '.[scale]'"


def require_pyarrow() -> Any:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ConfigError(f"a Parquet table needs pyarrow: {EXTRA}") from None
    return pa, pq


def _is_int(text: str) -> bool:
    return text.lstrip("+-").isdigit()


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def typed_columns(cols: list[str], rows: Iterable[dict[str, str]]) -> dict[str, list[Any]]:
    """Each column's values, typed as the module docstring says."""
    rows = list(rows)
    out: dict[str, list[Any]] = {}
    for c in cols:
        raw = [r.get(c, "") or "" for r in rows]
        present = [v for v in raw if v != ""]
        if present and all(_is_int(v) for v in present):
            out[c] = [int(v) if v != "" else None for v in raw]
        elif present and all(_is_float(v) for v in present):
            out[c] = [float(v) if v != "" else None for v in raw]
        else:
            out[c] = [v if v != "" else None for v in raw]
    return out


def write_parquet(path: Path, cols: list[str], rows: Iterable[dict[str, str]]) -> None:
    """The rows as a Parquet file, written whole through a temporary file and a rename."""
    pa, pq = require_pyarrow()
    data = typed_columns(cols, rows)
    table = pa.table({c: pa.array(v, type=pa.string() if all(x is None for x in v) else None)
                      for c, v in data.items()})
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)


def _text(v: Any) -> str:
    if v is None:
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def read_parquet_rows(path: Path) -> dict[str, dict[str, str]]:
    """The rows of a Parquet table by key, as the CSV's strings."""
    _, pq = require_pyarrow()
    data = pq.read_table(path).to_pydict()
    n = len(next(iter(data.values()), []))
    rows = [{c: _text(v[i]) for c, v in data.items()} for i in range(n)]
    return {r["key"]: r for r in rows if r.get("key")}
