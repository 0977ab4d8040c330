"""bench.logfile: column set, TickLog recorder, CSV round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.logfile import LOG_COLUMNS, Log, TickLog, TickLogFull, read_csv, write_csv

TIMING = ("tick_late_s", "compute_s", "frame_age_s")


def test_columns_are_the_architecture_list() -> None:
    assert LOG_COLUMNS == (
        "t", "y_d", "y", "v_d", "v", "a_d", "a", "u", "p1", "p2", "ps", "pt",
        "sigma", "theta1_hat", "theta2_hat", "theta3_hat", "eta_hat", "beta_hat", "b_hat",
        "block_hat", "fc_hat", "d_hat", "lag_hat", "y_true", "v_true", "a_true",
    )  # fmt: skip


def _rows(n: int, ncols: int) -> list[list[float]]:
    rng = np.random.default_rng(1)
    scales = 10.0 ** rng.integers(-9, 10, size=ncols)  # um ... GPa in one row
    data = rng.standard_normal((n, ncols)) * scales
    data[3, 2] = math.nan
    data[4, 3] = math.inf
    data[5, 4] = -math.inf
    data[6, 5] = 0.0
    data[7, 6] = 1.0 / 3.0
    return data.tolist()


def test_csv_round_trip_with_extra_columns(tmp_path) -> None:
    cols = (*LOG_COLUMNS, *TIMING)
    rows = _rows(50, len(cols))
    log = TickLog(60, cols)
    for r in rows:
        log.append(r)
    path = tmp_path / "log.csv"
    log.write_csv(path)

    assert path.read_text().splitlines()[0] == ",".join(cols)
    back = read_csv(path)
    assert back.columns == cols
    assert len(back) == 50
    expect = np.array([[float(f"{x:.10g}") for x in r] for r in rows])
    np.testing.assert_array_equal(back.data, expect)  # equal to the printed precision
    np.testing.assert_allclose(back.data, np.array(rows), rtol=5e-10)
    for name in TIMING:
        np.testing.assert_array_equal(back[name], expect[:, cols.index(name)])

    again = tmp_path / "again.csv"
    back.write_csv(again)
    assert again.read_bytes() == path.read_bytes()


def test_reader_needs_no_extra_or_standard_columns(tmp_path) -> None:
    write_csv(tmp_path / "a.csv", LOG_COLUMNS, np.ones((3, len(LOG_COLUMNS))))
    assert read_csv(tmp_path / "a.csv").columns == LOG_COLUMNS
    write_csv(tmp_path / "b.csv", ("t", "y"), [[0.0, 1e-3], [1e-3, 2e-3]])
    b = read_csv(tmp_path / "b.csv")
    assert b.columns == ("t", "y") and "u" not in b
    np.testing.assert_array_equal(b["y"], [1e-3, 2e-3])


def test_empty_and_single_row_logs(tmp_path) -> None:
    TickLog(10, ("t", "y")).write_csv(tmp_path / "e.csv")
    e = read_csv(tmp_path / "e.csv")
    assert len(e) == 0 and e.data.shape == (0, 2)
    one = TickLog(1, ("t", "y"))
    one.append((0.5, 2))  # ints are fine
    one.write_csv(tmp_path / "one.csv")
    back = read_csv(tmp_path / "one.csv")
    assert back.data.shape == (1, 2)
    assert back["y"][0] == 2.0


def test_ticklog_full_raises_and_keeps_rows() -> None:
    log = TickLog(3, ("t", "y"))
    for i in range(3):
        log.append((i * 1e-3, float(i)))
    with pytest.raises(TickLogFull, match="capacity 3 rows"):
        log.append((3e-3, 3.0))
    assert issubclass(TickLogFull, IndexError)
    assert len(log) == 3 and log.capacity == 3
    np.testing.assert_array_equal(log.array(), [[0.0, 0.0], [1e-3, 1.0], [2e-3, 2.0]])


def test_ticklog_access_and_bad_rows() -> None:
    log = TickLog(5)
    assert log.columns == LOG_COLUMNS
    assert log.array().shape == (0, len(LOG_COLUMNS))
    row = tuple(float(i) for i in range(len(LOG_COLUMNS)))
    log.append(row)
    log.append(row)
    assert log.array().shape == (2, len(LOG_COLUMNS))
    np.testing.assert_array_equal(log["u"], [7.0, 7.0])
    assert isinstance(log.to_log(), Log)
    with pytest.raises(ValueError, match=f"{len(LOG_COLUMNS)} columns"):
        log.append(row[:-1])
    with pytest.raises(ValueError):
        log.append((*row, 1.0))
    assert len(log) == 2  # a rejected row is not counted
    with pytest.raises(KeyError, match="no column 'nope'"):
        log.to_log()["nope"]


def test_bad_columns_and_files(tmp_path) -> None:
    with pytest.raises(ValueError, match="duplicate"):
        TickLog(1, ("t", "y", "t"))
    with pytest.raises(ValueError, match="bad column"):
        TickLog(1, ("t", "a,b"))
    p = tmp_path / "bad.csv"
    p.write_text("t,y\n0,1\n1,2,3\n")
    with pytest.raises(ValueError):
        read_csv(p)
    p.write_text("")
    with pytest.raises(ValueError, match="header"):
        read_csv(p)
