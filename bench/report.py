"""Run summary (``summary.json``) and the report of a run directory (``rac report DIR``).

A run directory holds ``log.csv`` (``bench.logfile``) or ``log.mf4`` (``bench.mf4log``) and
optionally ``meta.json``:
``{"truth": {"eta": ..., "beta": ..., "b": ...}, "extra": {"controller": ..., "seed": ...,
"wall_time_s": ..., "real_time_factor": ..., ...}}`` (scalar top-level items count as extra too).
``report(DIR)`` writes ``DIR/summary.json`` and the paper's Figs. 1-10 as ``DIR/figNN_*.png``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from bench.logfile import LOG_COLUMNS, StrPath, read_csv


class LogLike(Protocol):
    """``bench.logfile.Log`` or ``TickLog``: columns by name as numpy arrays."""

    columns: tuple[str, ...]

    def __getitem__(self, name: str) -> np.ndarray: ...
    def __contains__(self, name: object) -> bool: ...
    def __len__(self) -> int: ...


ESTIMATES = ("eta", "beta", "b")


def column(log: LogLike, name: str) -> np.ndarray | None:
    """The column, or None if it is absent or all NaN (e.g. no truth on the real bench)."""
    if name not in log:
        return None
    x = np.asarray(log[name], dtype=float)
    return None if x.size == 0 or bool(np.all(np.isnan(x))) else x


def position_source(log: LogLike) -> str:
    """``"y_true"`` when the log has the true position, else ``"y"``."""
    return "y_true" if column(log, "y_true") is not None else "y"


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


def position_error_um(t: np.ndarray, y_d: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """RMS of y - y_d [um], whole run and second half (``summary``'s halves); rows whose y
    is NaN (no value for that tick) are left out."""
    t = np.asarray(t, dtype=float)
    e = np.asarray(y, dtype=float) - np.asarray(y_d, dtype=float)
    ok = np.isfinite(e)
    half = t >= 0.5 * (t[0] + t[-1])
    return _rms(e[ok]) * 1e6, _rms(e[ok & half]) * 1e6


def _max_abs(x: np.ndarray) -> float:
    return float(np.max(np.abs(x))) if x.size else math.nan


def _final(log: LogLike, name: str) -> float | None:
    x = column(log, name)
    return None if x is None else float(x[-1])


def summary(
    log: LogLike,
    truth: Mapping[str, float | None] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Tracking statistics of one run (SI, plus ``_um`` copies of the position errors).

    Position error is ``y_true - y_d`` when ``y_true`` is logged, else ``y - y_d``
    (``position_source`` says which). The second half is ``t >= (t0 + t_end)/2``.
    NaN in a signal (a diverged run) propagates to its statistics (null in JSON).
    ``truth`` holds the true eta [m^3/(s*V*sqrt(Pa))], beta [Pa], b [N*s/m] (None: unknown);
    ``*_ratio`` is final estimate / true value. ``extra`` items are added last (they win).
    """
    if len(log) == 0:
        raise ValueError("empty log: nothing to summarise")
    truth = dict(truth or {})
    t = np.asarray(log["t"], dtype=float)
    t0, t1 = float(t[0]), float(t[-1])
    t_half = 0.5 * (t0 + t1)
    half = t >= t_half
    src = position_source(log)
    out: dict[str, Any] = {
        "rows": len(log),
        "duration_s": t1 - t0,
        "dt_s": float(np.median(np.diff(t))) if t.size > 1 else math.nan,
        "position_source": src,
    }

    e = np.asarray(log[src], dtype=float) - np.asarray(log["y_d"], dtype=float)
    for tag, sel in (("", slice(None)), ("_second_half", half)):
        rms, mx = _rms(e[sel]), _max_abs(e[sel])
        out[f"rms_error{tag}_m"] = rms
        out[f"max_error{tag}_m"] = mx
        out[f"rms_error{tag}_um"] = rms * 1e6
        out[f"max_error{tag}_um"] = mx * 1e6
    out["second_half_from_s"] = t_half

    for q, unit in (("v", "m_s"), ("a", "m_s2")):
        name = f"{q}_true" if column(log, f"{q}_true") is not None else q
        x, xd = column(log, name), column(log, f"{q}_d")
        label = {"v": "velocity", "a": "accel"}[q]
        ok = x is not None and xd is not None
        out[f"rms_{label}_error_{unit}"] = _rms(x - xd) if ok else None
        out[f"rms_{label}_error_second_half_{unit}"] = _rms((x - xd)[half]) if ok else None

    y, y_true = column(log, "y"), column(log, "y_true")
    est = y is not None and y_true is not None
    out["rms_estimate_error_um"] = _rms(y - y_true) * 1e6 if est else None  # controller's y

    u = np.asarray(log["u"], dtype=float)
    out["max_abs_u"] = _max_abs(u)
    out["rms_u"] = _rms(u)
    out["nonfinite_rows"] = int(np.count_nonzero(~(np.isfinite(e) & np.isfinite(u))))

    for p in ESTIMATES:
        hat, true = _final(log, f"{p}_hat"), truth.get(p)
        out[f"{p}_hat"] = hat
        out[f"{p}_true"] = None if true is None else float(true)
        ok = hat is not None and true is not None and true != 0
        out[f"{p}_ratio"] = hat / float(true) if ok else None

    timing = {}
    for name in log.columns:
        if name not in LOG_COLUMNS:
            x = np.asarray(log[name], dtype=float)
            x = x[np.isfinite(x)]
            timing[name] = (
                {"mean": float(x.mean()), "p99": float(np.percentile(x, 99)), "max": float(x.max())}
                if x.size
                else None
            )
    if timing:
        out["extra_columns"] = timing

    out.update(extra or {})
    return out


def _jsonable(obj: Any) -> Any:
    """Plain JSON types; NaN and +-inf become None (null)."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_summary(path: StrPath, data: Mapping[str, Any]) -> None:
    """Pretty JSON (indent 2, key order kept), NaN -> null."""
    text = json.dumps(_jsonable(data), indent=2, allow_nan=False)
    Path(path).write_text(text + "\n", encoding="utf-8")


def read_meta(run_dir: StrPath) -> dict[str, Any]:
    """``DIR/meta.json`` as a dict, ``{}`` if absent."""
    p = Path(run_dir) / "meta.json"
    if not p.is_file():
        return {}
    meta = json.loads(p.read_text(encoding="utf-8"))
    if not isinstance(meta, dict) or not all(
            isinstance(meta.get(k) or {}, dict) for k in ("truth", "extra")):
        raise ValueError(f"{p}: expected an object with 'truth' and 'extra' objects")
    return meta


def read_run_log(run_dir: Path) -> tuple[Any, str]:
    """The run's log and its file name: ``log.csv``, or ``log.mf4`` where there is no CSV
    (``bench.mf4log``: asammdf only then)."""
    if not (run_dir / "log.csv").is_file() and (run_dir / "log.mf4").is_file():
        from bench.mf4log import read_mf4

        return read_mf4(run_dir / "log.mf4")[0], "log.mf4"
    return read_csv(run_dir / "log.csv"), "log.csv"


def report(run_dir: StrPath, plots: bool = True, log: LogLike | None = None) -> dict[str, Any]:
    """Read ``DIR/log.csv`` or ``log.mf4`` (+ ``meta.json``), write ``summary.json`` and
    Figs. 1-10; return it.

    From ``meta.json``: ``truth`` gives the true values; the items of its ``extra`` dict and
    its other scalar top-level items (str, number, bool, null) go into the summary as
    ``extra``; other nested items are skipped. ``plots=False`` writes the summary only.
    log: the run's log when the caller holds it (not read back from the file it wrote).
    """
    run_dir = Path(run_dir)
    name = "log"
    if log is None:
        log, name = read_run_log(run_dir)
    if len(log) == 0:
        raise ValueError(f"{run_dir / name}: a header and no rows: nothing to report")
    meta = read_meta(run_dir)
    truth = meta.get("truth") or {}
    extra = {
        k: v for k, v in meta.items()
        if k not in ("truth", "extra") and (v is None or isinstance(v, str | int | float | bool))
    }  # fmt: skip
    extra.update(meta.get("extra") or {})
    s = summary(log, truth, extra)
    write_summary(run_dir / "summary.json", s)
    if plots:
        from bench.plots import paper_figures  # matplotlib only when figures are wanted

        paper_figures(log, run_dir, truth)
    return s


_TABLE = (
    ("rms err [um]", "rms_error_um"),
    ("2nd-half rms [um]", "rms_error_second_half_um"),
    ("max err [um]", "max_error_um"),
    ("max abs(u) [V]", "max_abs_u"),
    ("real-time factor", "real_time_factor"),
)


def _fmt(x: Any) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, int | float) and not isinstance(x, bool):
        return f"{x:.0f}" if abs(x) >= 1000 else f"{x:.3g}"
    return str(x)


def compare_table(summaries: Mapping[str, Mapping[str, Any]]) -> str:
    """Markdown table, one row per run (key = controller/run name); missing values ``-``."""
    head = ["controller", *(h for h, _ in _TABLE)]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for name, s in summaries.items():
        cells = [str(name).replace("|", "\\|"), *(_fmt(s.get(k)) for _, k in _TABLE)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
