"""`rac demo`'s true error: its log paired with the simulator's truth trace."""

from __future__ import annotations

from array import array
from types import SimpleNamespace

import numpy as np
import pytest

from bench.cli.demo import _true_error
from bench.logfile import LOG_COLUMNS, write_csv
from bench.report import position_error_um

N, DT = 400, 1e-3


def _run_dir(tmp_path, y_d: np.ndarray):
    data = np.zeros((N, len(LOG_COLUMNS)))
    data[:, LOG_COLUMNS.index("t")] = np.arange(N) * DT
    data[:, LOG_COLUMNS.index("y_d")] = y_d
    data[:, LOG_COLUMNS.index("y_true")] = np.nan  # a real-time log holds no truth
    write_csv(tmp_path / "log.csv", LOG_COLUMNS, data)
    return tmp_path


def test_the_logs_rows_are_the_last_samples_of_the_trace(tmp_path) -> None:
    """The samples before the log's first row (waiting for the first feedback) are skipped;
    a pairing one tick off would show the reference's 1 mm a tick."""
    y_d = np.arange(N) * 1e-3
    err = 2e-6 * np.sin(np.arange(N) / 7.0)
    before = [-1.0] * 5
    sim = SimpleNamespace(truth_trace=array("d", [*before, *(y_d + err)]))
    got = _true_error(_run_dir(tmp_path, y_d), sim)
    whole, second_half = position_error_um(np.arange(N) * DT, y_d, y_d + err)
    assert got == pytest.approx({"true_rms_error_um": whole,
                                 "true_rms_error_second_half_um": second_half}, rel=1e-9)
    assert 1.0 < got["true_rms_error_um"] < 2.0


def test_no_true_error_without_a_trace_for_every_row(tmp_path) -> None:
    run = _run_dir(tmp_path, np.zeros(N))
    assert _true_error(run, SimpleNamespace(truth_trace=array("d", [0.0] * (N - 1)))) == {}
    assert _true_error(run, SimpleNamespace(truth_trace=None)) == {}
    assert _true_error(tmp_path / "none", SimpleNamespace(truth_trace=array("d", [0.0]))) == {}
