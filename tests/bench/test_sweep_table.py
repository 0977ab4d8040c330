"""The sweep's table: Parquet equal to the CSV (its resumption: tests/bench/test_sweep.py), a
clear error without pyarrow; runs batched per worker give the table of one run per task."""

from __future__ import annotations

import math
import sys

import pytest

from bench.cli.main import main
from bench.errors import ConfigError
from bench.sweep import batches, expand, journal_path, key, run_sweep

SPEC = {"duration": 0.3, "grid": {"controller": ["pid", "arc"], "block.scale": [0.5, 2.0]}}


def _fake(inputs):
    row = {k: v for k, v in inputs.items() if not k.startswith("_")}
    row["key"] = key(inputs)
    row.update(rms_um=float(inputs["index"]) + 0.25, max_um=math.inf, max_u=0.0)
    return row


def test_the_parquet_table_equals_the_csv_table(tmp_path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    runs = expand(SPEC)
    csv_rows = run_sweep(runs, tmp_path / "results.csv", "local", 1)
    run_sweep(runs, tmp_path / "results.parquet", "local", 1)
    assert not journal_path(tmp_path / "results.parquet", "parquet").exists()
    table = pq.read_table(tmp_path / "results.parquet")
    types = {f.name: str(f.type) for f in table.schema}
    assert types["index"] == "int64" and types["seed"] == "int64"
    assert types["rms_um"] == types["block.scale"] == types["duration"] == "double"
    assert types["controller"] == types["key"] == "string"
    data = table.to_pydict()
    assert list(data) == list(csv_rows[0])  # the same columns, in the same order
    assert len(data["index"]) == len(csv_rows) == 4
    for i, row in enumerate(csv_rows):
        for name, text in row.items():
            value = data[name][i]
            if text == "":
                assert value is None, name
            elif isinstance(value, str):
                assert value == text, name
            else:
                assert value == float(text), name  # floats exactly (repr round-trips)
    assert all(math.isfinite(x) and x > 0 for x in data["rms_um"])


def test_parquet_columns_are_typed_and_an_empty_cell_is_null() -> None:
    from bench.parquet_table import typed_columns

    rows = [{"index": "0", "x": "inf", "t": "", "c": "pid"},
            {"index": "1", "x": "0.5", "t": "", "c": "arc"}]
    cols = typed_columns(["index", "x", "t", "c"], rows)
    assert cols == {"index": [0, 1], "x": [math.inf, 0.5], "t": [None, None],
                    "c": ["pid", "arc"]}


def test_without_pyarrow_a_parquet_table_is_one_clear_error(tmp_path, monkeypatch,
                                                            capsys) -> None:
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow raises ImportError
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with pytest.raises(ConfigError, match=r"pip install -e '\.\[scale\]'"):
        run_sweep(expand(SPEC), tmp_path / "t.parquet", "local", 1, fn=_fake)
    spec = tmp_path / "spec.toml"
    spec.write_text("duration = 0.3\n")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--format", "parquet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "pyarrow" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()  # refused before anything ran


def test_batches_cover_every_run_once_in_order() -> None:
    todo = [{"index": i} for i in range(100)]
    for workers, size in ((1, None), (2, None), (2, 3), (4, 1)):
        bs = batches(todo, workers, size)
        assert [r for b in bs for r in b] == todo
        assert max(len(b) for b in bs) <= (size or 8)
    assert len(batches(todo, 2)) >= 2 * 4  # several tasks per worker: the pool stays busy


def test_batched_runs_on_two_workers_give_the_table_of_single_runs(tmp_path) -> None:
    runs = expand(SPEC)
    run_sweep(runs, tmp_path / "one.csv", "local", 1)
    run_sweep(runs, tmp_path / "batched.csv", "local", 2, batch=3)
    assert (tmp_path / "one.csv").read_text() == (tmp_path / "batched.csv").read_text()
