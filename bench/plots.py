"""The paper's Figs. 1-10 from a log, and an overlay of several runs (PNG, Agg, no screen).

Figures are built on ``matplotlib.figure.Figure`` with an explicit Agg canvas: no pyplot, no
global backend state, nothing needs a display. Inputs are SI; axes are in bench units (mm, um,
mm/s, m/s^2, bar, V). Where the log has the true signal (``y_true``...) it is the main curve;
the signal the controller used is drawn lighter when it differs (estimated state).
Long logs are min/max-decimated for drawing only (peaks kept); statistics never use this.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from bench.logfile import StrPath
from bench.report import LogLike, column, compare_table, position_source

__all__ = ["FIGURE_FILES", "compare_plot", "compare_table", "decimate", "paper_figures"]

FIGURE_FILES = (
    "fig01_position.png", "fig02_position_error.png", "fig03_velocity.png",
    "fig04_velocity_error.png", "fig05_acceleration.png", "fig06_acceleration_error.png",
    "fig07_eta.png", "fig08_beta.png", "fig09_b.png", "fig10_control.png",
)  # fmt: skip

MAX_POINTS = 20_000  # per drawn line; above this, min/max decimation
DPI = 110
SIZE = (8.0, 4.2)
MARGIN_IN = (0.95, 0.15, 0.5, 0.4)  # left, right, bottom, top
# zlib level of the PNGs: 3 encodes a figure in 17 ms instead of 28 (level 6, the default)
# for 5-10 % larger files; the pixels are the same
PNG_COMPRESS = 3
MAIN, DESIRED, USED, TRUTH = "C0", "k", "C1", "C3"
# the signal the controller used, drawn lighter and behind the true one
LIGHT: dict[str, object] = {"color": USED, "lw": 0.7, "alpha": 0.5, "zorder": 1}
ETA_UNIT = "1e-7 m³/(s·V·√Pa)"  # eta with alpha lumped (rac-notes)


def decimate(
    t: np.ndarray, x: np.ndarray, max_points: int = MAX_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Min/max per bucket (in time order) so that peaks survive; unchanged if short enough."""
    n = x.size
    if n <= max_points:
        return t, x
    nb = max(max_points // 2, 1)
    w = n // nb
    m = nb * w
    blocks = x[:m].reshape(nb, w)
    base = np.arange(nb)[:, None] * w
    pair = np.sort(np.stack([blocks.argmin(axis=1), blocks.argmax(axis=1)], axis=1), axis=1)
    idx = np.concatenate([(pair + base).ravel(), np.arange(m, n)])
    return t[idx], x[idx]


def _new(title: str, ylabel: str, rows: int = 1) -> tuple[Figure, list[Axes]]:
    fig = Figure(figsize=(SIZE[0], SIZE[1] * (1 if rows == 1 else 0.75 * rows)), dpi=DPI)
    FigureCanvasAgg(fig)
    axs = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0].tolist()
    axs[0].set_title(title, loc="left")
    for ax in axs:
        ax.grid(True, alpha=0.3)
        ax.set_ylabel(ylabel)
    axs[-1].set_xlabel("t [s]")
    return fig, axs


def _line(ax: Axes, t: np.ndarray, x: np.ndarray, scale: float, **kw: object) -> None:
    tt, xx = decimate(t, x)
    ax.plot(tt, xx * scale, **kw)  # type: ignore[arg-type]


def _save(fig: Figure, path: Path) -> Path:
    for ax in fig.axes:  # legend above the axes, right of the title: never hides data
        handles = ax.get_legend_handles_labels()[0]
        if handles:
            ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncols=min(len(handles), 4),
                      fontsize="small", frameon=False, borderaxespad=0.2)  # fmt: skip
    # fixed margins [in] instead of tight_layout, which draws the figure once more to measure
    # it (a third of the drawing time); room for 7-character tick labels and the axis label
    w, h = fig.get_size_inches()
    rows = len(fig.axes)
    fig.subplots_adjust(left=MARGIN_IN[0] / w, right=1.0 - MARGIN_IN[1] / w,
                        bottom=MARGIN_IN[2] / h, top=1.0 - MARGIN_IN[3] / h,
                        hspace=0.12 if rows > 1 else 0.2)
    fig.savefig(path, pil_kwargs={"compress_level": PNG_COMPRESS})
    return path


def _num(x: float) -> str:
    return f"{x:.5g}" if 1e-3 <= abs(x) < 1e5 else f"{x:.4g}"


def _differs(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    return a is not None and b is not None and not np.array_equal(a, b, equal_nan=True)


def _tracking(
    log: LogLike, q: str, fig_no: int, what: str, unit: str, scale: float, path: Path
) -> Path:
    """Fig. 1/3/5: the response (true if logged) and the desired signal."""
    t = np.asarray(log["t"], dtype=float)
    used, true, des = column(log, q), column(log, f"{q}_true"), column(log, f"{q}_d")
    fig, (ax,) = _new(f"Fig. {fig_no} - {what} and desired {what}", f"{what} [{unit}]")
    if des is not None:
        _line(ax, t, des, scale, color=DESIRED, ls="--", lw=1.0, label=f"{q}_d (desired)")
    if true is not None:
        _line(ax, t, true, scale, color=MAIN, lw=1.2, zorder=3, label=f"{q}_true")
        if _differs(used, true):
            _line(ax, t, used, scale, label=f"{q} used by controller", **LIGHT)
    elif used is not None:
        _line(ax, t, used, scale, color=MAIN, lw=1.2, label=q)
    return _save(fig, path)


def _error(
    log: LogLike, q: str, fig_no: int, what: str, unit: str, scale: float, path: Path
) -> Path:
    """Fig. 2/4/6: tracking error (true - desired), plus the controller's view if it differs."""
    t = np.asarray(log["t"], dtype=float)
    used, true, des = column(log, q), column(log, f"{q}_true"), column(log, f"{q}_d")
    fig, (ax,) = _new(f"Fig. {fig_no} - {what} error", f"{q} - {q}_d [{unit}]")
    if des is not None:
        if true is not None:
            _line(ax, t, true - des, scale, color=MAIN, lw=1.0, zorder=3, label=f"{q}_true - {q}_d")
            if _differs(used, true):
                _line(ax, t, used - des, scale, label=f"{q} used by controller - {q}_d", **LIGHT)
        elif used is not None:
            _line(ax, t, used - des, scale, color=MAIN, lw=1.0)
    ax.axhline(0.0, color="k", lw=0.5)
    return _save(fig, path)


def _estimate(
    log: LogLike,
    name: str,
    true: float | None,
    fig_no: int,
    what: str,
    unit: str,
    scale: float,
    path: Path,
) -> Path:
    """Figs. 7-9: the estimate's evolution and the true value dashed (when known)."""
    t = np.asarray(log["t"], dtype=float)
    x = column(log, f"{name}_hat")
    fig, (ax,) = _new(f"Fig. {fig_no} - {what} estimate", f"{name}_hat [{unit}]")
    if x is not None:
        label = f"final {_num(x[-1] * scale)}"
        label += f" = {x[-1] / true:.3f} x true" if true else ""
        _line(ax, t, x, scale, color=MAIN, lw=1.2, label=label)
    else:
        ax.text(0.5, 0.5, f"no {name}_hat in this log", transform=ax.transAxes, ha="center")
    if true is not None:
        ax.axhline(true * scale, color=TRUTH, ls="--", lw=1.0, label=f"true {_num(true * scale)}")
    return _save(fig, path)


def paper_figures(
    log: LogLike, out_dir: StrPath, truth: Mapping[str, float | None] | None = None,
    only: Iterable[int] | None = None,
) -> list[Path]:
    """Write ``FIGURE_FILES`` (paper Figs. 1-10) into ``out_dir``; return their paths.
    only: the indices into FIGURE_FILES to draw (None: all; bench.figure_workers splits them)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    truth = truth or {}
    f = [out / name for name in FIGURE_FILES]
    draw: list[Callable[[], Path]] = [
        lambda: _tracking(log, "y", 1, "position", "mm", 1e3, f[0]),
        lambda: _error(log, "y", 2, "position", "um", 1e6, f[1]),
        lambda: _tracking(log, "v", 3, "velocity", "mm/s", 1e3, f[2]),
        lambda: _error(log, "v", 4, "velocity", "mm/s", 1e3, f[3]),
        lambda: _tracking(log, "a", 5, "acceleration", "m/s²", 1.0, f[4]),
        lambda: _error(log, "a", 6, "acceleration", "m/s²", 1.0, f[5]),
        lambda: _estimate(log, "eta", truth.get("eta"), 7, "flow gain eta", ETA_UNIT, 1e7, f[6]),
        lambda: _estimate(log, "beta", truth.get("beta"), 8, "bulk modulus beta", "bar", 1e-5,
                          f[7]),
        lambda: _estimate(log, "b", truth.get("b"), 9, "viscous friction b", "N·s/m", 1.0,
                          f[8]),
        lambda: _control(log, f[9]),
    ]
    return [draw[i]() for i in (range(len(draw)) if only is None else only)]


def _control(log: LogLike, path: Path) -> Path:
    """Fig. 10: the valve command."""
    t = np.asarray(log["t"], dtype=float)
    fig, (ax,) = _new("Fig. 10 - control law (valve command)", "u [V]")
    _line(ax, t, np.asarray(log["u"], dtype=float), 1.0, color=MAIN, lw=0.8)
    return _save(fig, path)


def compare_plot(logs: Mapping[str, LogLike], path: StrPath) -> Path:
    """Overlay of several runs: position error [um] (true if logged) and u [V]."""
    fig, (ax_e, ax_u) = _new("Position error and valve command, compared", "", rows=2)
    ax_e.set_ylabel("y - y_d [um]")
    ax_u.set_ylabel("u [V]")
    for i, (name, log) in enumerate(logs.items()):
        t = np.asarray(log["t"], dtype=float)
        e = np.asarray(log[position_source(log)], dtype=float) - np.asarray(log["y_d"], dtype=float)
        kw = {"color": f"C{i % 10}", "lw": 0.9, "alpha": 0.85}
        _line(ax_e, t, e, 1e6, label=name, **kw)
        _line(ax_u, t, np.asarray(log["u"], dtype=float), 1.0, **kw)
    ax_e.axhline(0.0, color="k", lw=0.5)
    return _save(fig, Path(path))
