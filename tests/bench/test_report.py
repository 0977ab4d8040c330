"""bench.report and bench.plots: summary numbers, JSON, report(dir), figures, comparison."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.logfile import LOG_COLUMNS, Log, TickLog, read_csv
from bench.plots import FIGURE_FILES, compare_plot, decimate
from bench.report import compare_table, position_error_um, report, summary, write_summary

ETA, BETA, B = 2.545e-7, 1.7e9, 400.0
TRUTH = {"eta": ETA, "beta": BETA, "b": B}
N, DT = 2000, 1e-3  # t = 0 .. 1.999 s: 10 periods of 5 Hz overall, 5 in each half


def synthetic(n: int = N, e1: float = 5e-6, e2: float = 1e-6, with_true: bool = True) -> Log:
    """Position error e1*sin(2 pi 5 t) in the first half, e2*sin in the second."""
    t = np.arange(n) * DT
    s = np.sin(2 * np.pi * 5.0 * t)
    err = np.where(np.arange(n) < n // 2, e1, e2) * s
    cols = dict.fromkeys(LOG_COLUMNS, np.zeros(n))
    cols.update(
        t=t, y_d=0.01 * np.sin(10 * t), v_d=0.1 * np.cos(10 * t), a_d=-np.sin(10 * t),
        u=3.0 * np.cos(10 * t), eta_hat=np.full(n, 1.1 * ETA), beta_hat=np.full(n, 0.9 * BETA),
        b_hat=np.linspace(600.0, 2.0 * B, n),
    )  # fmt: skip
    cols["u"][n // 3] = -7.5
    cols["y_true"] = cols["y_d"] + err
    cols["y"] = cols["y_true"] + 1e-3 if with_true else cols["y_true"]  # controller's view
    cols["v"] = cols["v_true"] = cols["v_d"] + 1e-4
    cols["a"] = cols["a_true"] = cols["a_d"]
    if not with_true:
        for k in ("y_true", "v_true", "a_true"):
            cols[k] = np.full(n, math.nan)
    return Log(LOG_COLUMNS, np.column_stack([cols[c] for c in LOG_COLUMNS]))


def test_rms_max_and_second_half() -> None:
    s = summary(synthetic(), TRUTH)
    assert s["position_source"] == "y_true"  # y is 1 mm off: must not be used
    assert s["rows"] == N and s["duration_s"] == pytest.approx(1.999)
    assert s["second_half_from_s"] == pytest.approx(0.9995)
    assert s["rms_error_m"] == pytest.approx(math.sqrt((25e-12 + 1e-12) / 4), rel=1e-9)
    assert s["rms_error_second_half_m"] == pytest.approx(1e-6 / math.sqrt(2), rel=1e-9)
    assert s["max_error_m"] == pytest.approx(5e-6, rel=1e-9)
    assert s["max_error_second_half_m"] == pytest.approx(1e-6, rel=1e-9)
    for k in ("rms_error", "max_error", "rms_error_second_half", "max_error_second_half"):
        assert s[f"{k}_um"] == pytest.approx(s[f"{k}_m"] * 1e6, rel=1e-12)
    assert s["rms_estimate_error_um"] == pytest.approx(1e3, rel=1e-9)
    assert s["rms_velocity_error_m_s"] == pytest.approx(1e-4, rel=1e-9)
    assert s["rms_accel_error_m_s2"] == 0.0
    assert s["max_abs_u"] == 7.5
    assert s["nonfinite_rows"] == 0


def test_position_error_over_the_summarys_halves_without_the_ticks_lacking_a_value() -> None:
    log = synthetic()
    t, y_d, y_true = (np.asarray(log[c]) for c in ("t", "y_d", "y_true"))
    s = summary(log)
    whole, second_half = position_error_um(t, y_d, y_true)
    assert whole == pytest.approx(s["rms_error_um"], rel=1e-12)
    assert second_half == pytest.approx(s["rms_error_second_half_um"], rel=1e-12)
    y_true = y_true.copy()
    y_true[N // 2 + 7] = 1.0  # a wrong value ...
    y_true[N // 2 + 7] = math.nan  # ... is no value: left out
    assert position_error_um(t, y_d, y_true)[1] == pytest.approx(
        s["rms_error_second_half_um"], rel=1e-3)


def test_plain_sine_error_rms_is_amplitude_over_sqrt2() -> None:
    s = summary(synthetic(e1=1e-6, e2=1e-6))
    assert s["rms_error_m"] == pytest.approx(1e-6 / math.sqrt(2), rel=1e-9)
    assert s["rms_error_um"] == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    assert s["rms_error_second_half_um"] == pytest.approx(1 / math.sqrt(2), rel=1e-9)


def test_falls_back_to_y_without_truth() -> None:
    s = summary(synthetic(with_true=False))
    assert s["position_source"] == "y"
    assert s["rms_error_second_half_m"] == pytest.approx(1e-6 / math.sqrt(2), rel=1e-9)
    assert s["rms_estimate_error_um"] is None


def test_ratios_to_truth_and_unknowns() -> None:
    s = summary(synthetic(), TRUTH)
    assert s["eta_hat"] == pytest.approx(1.1 * ETA)
    assert s["eta_ratio"] == pytest.approx(1.1)
    assert s["beta_ratio"] == pytest.approx(0.9)
    assert s["b_ratio"] == pytest.approx(2.0)  # the final value, not the first
    assert s["b_true"] == B
    s = summary(synthetic(), {"eta": ETA, "beta": None})
    assert s["eta_ratio"] == pytest.approx(1.1)
    assert s["beta_ratio"] is None and s["beta_true"] is None and s["b_ratio"] is None
    s = summary(synthetic())
    assert s["eta_ratio"] is None and s["eta_hat"] == pytest.approx(1.1 * ETA)


def test_extra_items_and_timing_columns() -> None:
    base = synthetic(200)
    cols = (*LOG_COLUMNS, "compute_s")
    log = Log(cols, np.column_stack([base.data, np.full(200, 3e-5)]))
    s = summary(log, TRUTH, {"seed": 7, "real_time_factor": 4.2, "config": "fullmodel"})
    assert s["seed"] == 7 and s["real_time_factor"] == 4.2 and s["config"] == "fullmodel"
    assert s["extra_columns"]["compute_s"]["max"] == pytest.approx(3e-5)
    assert "extra_columns" not in summary(base)


def test_nan_becomes_null_in_json(tmp_path) -> None:
    log = synthetic(200)
    log.data[150, LOG_COLUMNS.index("y_true")] = math.nan  # diverged
    s = summary(log, TRUTH, {"np_scalar": np.float64(2.0), "arr": np.array([1.0, math.inf])})
    assert math.isnan(s["rms_error_m"]) and s["nonfinite_rows"] == 1
    p = tmp_path / "summary.json"
    write_summary(p, s)
    text = p.read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = json.loads(text)
    assert back["rms_error_m"] is None and back["rms_error_um"] is None
    assert back["np_scalar"] == 2.0 and back["arr"] == [1.0, None]
    assert list(back) == list(s)  # key order kept


def _png_ok(path) -> bool:
    return path.is_file() and path.stat().st_size > 1000 and path.read_bytes()[:4] == b"\x89PNG"


def test_report_dir_writes_summary_and_ten_figures(tmp_path) -> None:
    log = synthetic(400)
    tick = TickLog(len(log), (*LOG_COLUMNS, "tick_late_s"))
    for r in np.column_stack([log.data, np.full(len(log), 1e-5)]).tolist():
        tick.append(r)
    tick.write_csv(tmp_path / "log.csv")
    extra = {"controller": "rac", "seed": 3, "real_time_factor": math.inf, "config": "a.toml"}
    meta = {"truth": TRUTH, "extra": extra, "note": "top-level scalar", "gains": {"k": 150}}
    (tmp_path / "meta.json").write_text(json.dumps(meta))  # as bench.cli.simulate writes it

    s = report(tmp_path)
    back = json.loads((tmp_path / "summary.json").read_text())
    assert back["controller"] == "rac" and back["seed"] == 3 and back["config"] == "a.toml"
    assert back["note"] == "top-level scalar" and "gains" not in back
    assert s["real_time_factor"] == math.inf and back["real_time_factor"] is None
    assert back["eta_ratio"] == pytest.approx(1.1)
    assert back["rms_error_um"] == pytest.approx(s["rms_error_um"])
    assert len(FIGURE_FILES) == 10
    for name in FIGURE_FILES:
        assert _png_ok(tmp_path / name), name


def test_report_without_meta_truth_or_estimates(tmp_path) -> None:
    """A PID run on the bench: no meta.json, no truth, no estimate columns."""
    cols = ("t", "y_d", "y", "v_d", "v", "a_d", "a", "u")
    full = synthetic(200, with_true=False)
    Log(cols, np.column_stack([full[c] for c in cols])).write_csv(tmp_path / "log.csv")
    s = report(tmp_path, plots=False)
    assert s["position_source"] == "y" and s["eta_hat"] is None and s["eta_ratio"] is None
    assert (tmp_path / "summary.json").is_file()
    assert not any((tmp_path / name).exists() for name in FIGURE_FILES)
    report(tmp_path)
    for name in FIGURE_FILES:
        assert _png_ok(tmp_path / name), name


def test_compare_table_rows() -> None:
    a = summary(synthetic(), TRUTH, {"real_time_factor": 5.25})
    b = summary(synthetic(e1=1e-6, e2=1e-6))
    table = compare_table({"rac": a, "pid|ff": b})
    lines = table.strip().splitlines()
    assert len(lines) == 4
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    assert head == ["controller", "rms err [um]", "2nd-half rms [um]", "max err [um]",
                    "max abs(u) [V]", "real-time factor"]  # fmt: skip
    assert set(lines[1]) <= set("|-")
    row = [c.strip() for c in lines[2].strip("|").split("|")]
    assert row == ["rac", f"{a['rms_error_um']:.3g}", "0.707", "5", "7.5", "5.25"]
    assert lines[3].startswith("| pid\\|ff |") and lines[3].endswith("| - |")


def test_compare_plot_and_decimate(tmp_path) -> None:
    p = compare_plot({"rac": synthetic(300), "pid": synthetic(300, e1=1e-6)}, tmp_path / "c.png")
    assert _png_ok(p)
    t = np.arange(100_001) * 1e-3
    x = np.sin(t)
    x[54_321] = 9.0
    x[7_777] = -9.0
    td, xd = decimate(t, x, 2000)
    assert td.size <= 2100 and np.all(np.diff(td) > 0)
    assert xd.max() == 9.0 and xd.min() == -9.0 and td[-1] == t[-1]
    short = x[:10]
    assert decimate(t[:10], short, 2000)[1] is short  # short lines are drawn as they are


def test_log_roundtrip_through_report_reader(tmp_path) -> None:
    log = synthetic(100)
    log.write_csv(tmp_path / "log.csv")
    s1, s2 = summary(log, TRUTH), summary(read_csv(tmp_path / "log.csv"), TRUTH)
    assert s2["rms_error_um"] == pytest.approx(s1["rms_error_um"], rel=1e-6)
