"""What the panel shows, in one place: the rows (:class:`Feed`), the supervisor's state and
history, counters, parameter decisions; fed by a source (the bus, the demo's log tap, a
recorded run), read by the web server. Sources and the server run in different threads:
``lock`` guards everything but the feed's ring, which only the source's thread appends to.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from bench.logfile import CONTROLLER_COLUMNS
from bench.panel.feed import (
    COLUMNS,
    INDEX,
    N_EST,
    Feed,
    histogram,
    normalise,
    percentiles,
    window_summary,
)
from dbc.enums import ControllerState, FaultCode
from rac_core.controller import TELEMETRY

#: Timing histogram bins [s]: 0..2 ms in 50 us steps (the last bin takes the rest).
TIMING_EDGES = np.linspace(0.0, 2e-3, 41)
TIMING_EVERY_S = 0.2
TIMING = ("tick_late_s", "compute_s", "fb_age_s")
#: Which requests the supervisor can take in each state (docs/safety.md "Operator path").
TAKES = {"arm": ("READY",), "stop": ("READY", "ARMED", "RUNNING"), "reset": ("FAULT", "SAFE")}


def _name(enum: Any, value: float) -> str:
    try:
        return enum(int(value)).name
    except (ValueError, OverflowError):
        return str(value)


class LogRows:
    """The loop's log rows (``bench.loop.BUS_LOG_COLUMNS``) as the panel's :data:`COLUMNS`,
    each adapted estimate placed in its projection box (``Controller.bounds()``)."""

    def __init__(self, columns: Sequence[str], bounds: dict[str, tuple[float, float]]) -> None:
        ix = {c: i for i, c in enumerate(columns)}
        self.src = [ix.get(c, -1) for c in COLUMNS]
        self.labels: list[str] = []
        self.est: list[tuple[int, int, float, float]] = []  # (panel col, log col, lo, hi)
        for n, (name, (lo, hi)) in enumerate(list(bounds.items())[:N_EST]):
            col = CONTROLLER_COLUMNS[TELEMETRY.index(name)]
            if col in ix:
                self.est.append((INDEX[f"est{n + 1}"], ix[col], lo, hi))
                self.labels.append(col)
        self._y, self._yd = ix.get("y", -1), ix.get("y_d", -1)

    def convert(self, rows: np.ndarray) -> np.ndarray:
        out = np.full((rows.shape[0], len(COLUMNS)), np.nan)
        for i, j in enumerate(self.src):
            if j >= 0:
                out[:, i] = rows[:, j]
        if self._y >= 0 and self._yd >= 0:
            out[:, INDEX["e"]] = rows[:, self._y] - rows[:, self._yd]
        for i, j, lo, hi in self.est:
            out[:, i] = normalise(rows[:, j], lo, hi)
        return out


class Hub:
    """The panel's state; ``command`` (set by the source) sends an operator request."""

    def __init__(self, source: str, params: Sequence[dict[str, Any]] = (),
                 capacity: int = 120_000, live: bool = True) -> None:
        self.feed = Feed(capacity)
        self.lock = threading.Lock()
        self.source = source  # "bus", "demo", "log"
        self.live = live  # False: a recorded run (no controls)
        self.params = list(params)  # [{"name", "min", "max", "ramp_s", "value"}]
        self.est_labels: list[str] = []
        self.meta_version = 0  # +1 at each change of what meta() says (the server resends it)
        self.state = "UNKNOWN"
        self.fault = "NONE"
        self.message = ""
        self.transitions: list[str] = []
        self.decisions: list[dict[str, Any]] = []
        self.counters: dict[str, Any] = {}
        self.rates: dict[str, float] = {}
        self.bus_load: float = math.nan
        self.outcomes: list[dict[str, Any]] = []  # operator actions and what came of them
        self.command: Callable[[str, dict[str, Any]], None] | None = None
        self.started = time.monotonic()
        self._timing: dict[str, Any] = {}
        self._timing_at = -math.inf
        # the loop's timing windows from the bus (CTRL_TIMING_*): (received, n, min, p50,
        # p99, max) per column of TIMING
        self.windows: dict[str, deque[tuple[float, ...]]] = {
            c: deque(maxlen=1200) for c in TIMING}
        self._seen_transitions: set[tuple[int, int, int, int]] = set()

    # -- sources ---------------------------------------------------------------------------

    def set_state(self, state: int, fault: int, t: float, message: str = "",
                  history: bool = True) -> None:
        """A state seen (CTRL_STATUS, a log row); a change goes into the history (unless
        ``history`` is False: the source has the transitions themselves)."""
        name, fname = _name(ControllerState, state), _name(FaultCode, fault)
        with self.lock:
            if (history and name != self.state and self.state != "UNKNOWN"
                    and not message):
                code = f" [{fname}]" if fault else ""
                self.transitions.append(f"t {t:.3f} s: {self.state} -> {name}{code}")
            self.state, self.fault = name, fname
            if message:
                self.message = message

    def add_transition(self, count: int, tick: int, frm: int, to: int, fault: int,
                       dt: float) -> None:
        """One CTRL_TRANSITION (a repeat, same count and tick, is dropped)."""
        key = (count, tick, frm, to)
        with self.lock:
            if key in self._seen_transitions:
                return
            self._seen_transitions.add(key)
            code = f" [{_name(FaultCode, fault)}]" if fault else ""
            self.transitions.append(
                f"tick {tick} t {tick * dt:.3f} s: {_name(ControllerState, frm)} -> "
                f"{_name(ControllerState, to)}{code}")

    def add_window(self, column: str, stats: Sequence[float], at: float) -> None:
        """One timing window (n, min, p50, p99, max) of ``column`` received at ``at``
        (monotonic)."""
        with self.lock:
            self.windows[column].append((at, *stats))

    def add_transitions(self, lines: Sequence[str]) -> None:
        with self.lock:
            self.transitions.extend(lines)

    def add_decision(self, row: Sequence[Any]) -> None:
        """One ``LiveParams.log`` row (tick, t, state, name, requested, result, value)."""
        tick, t, state, name, requested, result, value = row
        with self.lock:
            self.decisions.append({"tick": tick, "t": t, "state": state, "name": name,
                                   "requested": requested, "result": result, "value": value})
            for p in self.params:
                if p["name"] == name and result == "ACCEPTED":
                    p["value"] = value

    def set_values(self, values: dict[str, float]) -> None:
        """The parameters' values in effect (the demo's tap reads them from the loop)."""
        with self.lock:
            for p in self.params:
                v = values.get(p["name"])
                if v is not None and v == v:
                    p["value"] = v

    def outcome(self, action: str, text: str) -> None:
        with self.lock:
            self.outcomes.append({"action": action, "text": text,
                                  "at": round(time.monotonic() - self.started, 3)})
            del self.outcomes[:-20]

    # -- the server ------------------------------------------------------------------------

    def action(self, text: str) -> None:
        """A browser's request, ``{"op": "arm"|"stop"|"reset"}`` or ``{"op": "set", "name",
        "value"}``: refused here when the run is a recording or the state cannot take it
        (the supervisor and the controller decide again), else handed to ``command``."""
        try:
            req = json.loads(text)
            op = str(req.get("op"))
        except (ValueError, AttributeError):
            self.outcome("?", "not a request")
            return
        if not self.live or self.command is None:
            self.outcome(op, "a recorded run: no controls")
        elif op in TAKES and self.state not in TAKES[op]:
            self.outcome(op, f"{op.upper()} not taken in {self.state}")
        elif op in TAKES or op == "set":
            self.command(op, req)
        else:
            self.outcome(op, f"unknown action {op!r}")

    def set_est_labels(self, labels: Sequence[str]) -> None:
        """The estimates' names, est1 on; a change is sent to every browser again."""
        with self.lock:
            if list(labels) != self.est_labels:
                self.est_labels = list(labels)
                self.meta_version += 1

    def meta(self) -> dict[str, Any]:
        return {"columns": COLUMNS, "source": self.source, "live": self.live,
                "est_labels": self.est_labels, "params": self.params, "takes": TAKES}

    def status(self, timing_s: float = 5.0) -> dict[str, Any]:
        """State, history, counters and the timing statistics over the last ``timing_s``
        (recomputed at most every ``TIMING_EVERY_S``: every browser's push shares them): of
        the rows' timing columns (the loop's log, every tick) where they have values, else of
        the controller's timing windows (the bus)."""
        now = time.monotonic()
        if now - self._timing_at >= TIMING_EVERY_S:
            rows = self.feed.window(timing_s, 10**9)
            timing = {}
            for col in TIMING:
                x = rows[:, INDEX[col]] if len(rows) else np.empty(0)
                stats = percentiles(x)
                with self.lock:
                    win = self.windows[col]
                    end = now if self.live or not win else win[-1][0]  # a trace: its end
                    w = [r[1:] for r in win if r[0] >= end - timing_s]
                if w and not stats["n"]:  # the bus: the controller's 100 ms windows
                    summary = window_summary(np.array(w), TIMING_EDGES)
                    hist = summary.pop("hist")
                    timing[col] = {**_finite(summary), "hist": hist, "windows": len(w)}
                else:  # every tick's (the loop's log)
                    timing[col] = {**_finite(stats), "hist": histogram(x, TIMING_EDGES)}
            self._timing, self._timing_at = timing, now
        timing = self._timing
        with self.lock:
            return {
                "state": self.state, "fault": self.fault, "message": self.message,
                "transitions": self.transitions[-50:], "decisions": self.decisions[-20:],
                "counters": dict(self.counters), "rates": dict(self.rates),
                "bus_load": _finite_value(self.bus_load), "outcomes": self.outcomes[-5:],
                "params": self.params, "timing": timing,
                "timing_edges_us": [round(e * 1e6) for e in TIMING_EDGES],
                "rows": self.feed.count,
            }


def _finite_value(x: float) -> float | None:
    return x if isinstance(x, int | float) and math.isfinite(x) else None


def _finite(d: dict[str, float]) -> dict[str, float | None]:
    return {k: _finite_value(v) for k, v in d.items()}


def rows_json(rows: np.ndarray) -> list[list[float | None]]:
    """Columns of ``rows`` as JSON lists (nan as null)."""
    out = []
    for col in rows.T:
        out.append([None if v != v else round(float(v), 9) for v in col.tolist()])
    return out
