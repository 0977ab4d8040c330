"""Where the panel's data come from, each filling a :class:`Hub` from its own thread.

- :class:`BusSource` (``rac panel --interface I --channel C``): a MONITOR on the bus. Every
  frame decoded and checked (``dbc.receiver``); one row per valid POS_FB with the newest
  pressures, command, tracking error (y_d = y - e) and estimates; CTRL_STATUS gives state,
  overruns and the controller's rejected-frame count; frames per second per frame and the bus
  load they make (``dbc.busload.frame_bits``) against the DBC's worst case; its own decode
  errors by status. The loop's timing comes as the controller's 100 ms windows
  (CTRL_TIMING_*: n, min, p50, p99, max; ``Hub.add_window``), its transitions with their
  ticks as CTRL_TRANSITION (``Hub.add_transition``); the rows' timing columns stay nan.
- :class:`DemoTap` (``rac demo --panel``, in the demo's process, off the tick path): every
  ``period_s`` it copies the log rows the loop appended since (``LogWriter.log``, the rows the
  writer thread writes), the supervisor's new transitions, the parameter decisions and the
  counters into a pipe to the panel's own process (:func:`read_pipe` there); requests come
  back the same way and go out as ``rac ctl`` sends them, on the tap's own bus. The panel's
  web server, JSON and websockets so run in another process and take no GIL from the loop.
- :func:`load_run` (``rac panel --log DIR``): a recorded run's log.csv (or log.bin) and its
  CAN trace (``rac run --trace``, any format python-can reads), or a trace file alone.

Operator requests (:func:`operator_command`) are OPERATOR_CMD sessions and signed
PARAM_SYNC/PARAM_SET sessions, exactly as ``rac ctl`` sends them.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import can
import numpy as np

from bench.cli.ctl import REQUESTS, send_request
from bench.config import BenchConfig, load_config
from bench.errors import BenchError
from bench.logfile import CONTROLLER_COLUMNS
from bench.operator import send_param
from bench.panel.feed import COLUMNS, INDEX, N_EST, normalise
from bench.panel.hub import TIMING, Hub, LogRows
from bench.records import read_json_object
from bench.tick_timing import FRAMES
from canbus.receive import BUS_ERRORS
from dbc.busload import bus_load, frame_bits
from dbc.codec import Codec
from dbc.param_auth import ACK, ParamSigner, decode_ack
from rac_core.controller import TELEMETRY

_THETA = ("theta1_hat", "theta2_hat", "theta3_hat")
#: CTRL_TIMING_* frame -> (the hub's timing column, its signals n, min, p50, p99, max)
_TIMING = {frame: (col, tuple(f"{prefix}_{s}" for s in ("n", "min", "p50", "p99", "max")))
           for (frame, prefix), col in zip(FRAMES, TIMING, strict=True)}


def operator_command(bus: can.BusABC, key: bytes | None, names: list[str], op: str,
                     arg: dict[str, Any], hub: Hub) -> None:
    """Send one operator action on ``bus`` (``op``: arm, stop, reset or set); the outcome
    line goes to the hub (what the supervisor then does shows in its state)."""
    try:
        if op in REQUESTS:
            codec = Codec.load()
            n = send_request(bus, codec, REQUESTS[op], codec.frame("OPERATOR_CMD").cycle_time)
            hub.outcome(op, f"{op.upper()} sent ({n} OPERATOR_CMD frames)")
        elif op == "set":
            name, value = str(arg["name"]), float(arg["value"])
            if name not in names:
                hub.outcome(op, f"no [live] parameter {name!r}")
            elif key is None:
                hub.outcome(op, "refused here: [secoc] is off (parameter changes are signed)")
            else:
                send_param(bus, ParamSigner(key), names.index(name), value)
                hub.outcome(op, f"{name} = {value:g} sent (PARAM_SYNC, PARAM_SET)")
        else:
            hub.outcome(op, f"unknown action {op!r}")
    except (ValueError, KeyError, TypeError) as exc:
        hub.outcome(op, f"not sent: {exc}")
    except Exception as exc:  # a bus error: shown, the panel goes on
        hub.outcome(op, f"not sent: {type(exc).__name__}: {exc}")


class BusFrames:
    """The bus's frames as the panel's rows and the hub's state: one row per valid POS_FB
    (the newest pressures, command, tracking error, estimates), CTRL_STATUS, the timing
    windows, transitions, parameter decisions, decode errors by status. Live (``BusSource``)
    and from a recorded trace (:func:`load_run`)."""

    def __init__(self, hub: Hub, names: list[str],
                 theta_bounds: tuple[tuple[float, float], ...] = (), dt: float = 1e-3,
                 transitions: bool = True,
                 arc_bounds: dict[str, tuple[float, float]] | None = None) -> None:
        self.hub, self.names = hub, names
        # the ARC's estimates (``ArcController.bounds()``): est1 on, once CTRL_TELEM_ARC
        # shows the ARC runs (the thetas' slots until then)
        self.arc = False
        self._arc_est = {name: (INDEX[f"est{n + 1}"], lo, hi) for n, (name, (lo, hi))
                         in enumerate(list((arc_bounds or {}).items())[:N_EST])}
        self.dt = dt  # the controller's tick [s]: a transition's time from its tick
        self.transitions = transitions  # False: the source has them otherwise
        self.codec = Codec.load()
        self.rx = self.codec.receiver()
        self.bounds = theta_bounds
        self._row = np.full(len(COLUMNS), np.nan)
        self._t0: float | None = None
        self.bad: dict[str, int] = {}

    def frame(self, msg: can.Message, now: float) -> np.ndarray | None:
        """One frame into the current row; a finished row (at POS_FB) is returned."""
        r = self.rx.decode(msg)
        if not r.ok:
            if r.name not in ("OPERATOR_CMD", "PARAM_SYNC", "PARAM_SET"):  # new sessions
                self.bad[r.status.name] = self.bad.get(r.status.name, 0) + 1
            return None
        s, row, ix = r.signals, self._row, INDEX
        name = r.name
        if name == "POS_FB":
            t = msg.timestamp
            if self._t0 is None:
                self._t0 = t
            row[ix["t"]] = t - self._t0
            row[ix["y"]] = s["position"]
            if math.isfinite(row[ix["e"]]):
                row[ix["y_d"]] = s["position"] - row[ix["e"]]
            return row.copy()
        if name == "PRES_FB":
            row[ix["p1"]], row[ix["p2"]], row[ix["ps"]] = s["p1"], s["p2"], s["ps"]
        elif name == "PRES_TANK_FB":
            row[ix["pt"]] = s["pt"]
        elif name == "VALVE_CMD":
            row[ix["u"]] = s["command"] if s["enable"] else 0.0
        elif name == "CTRL_TELEM_TRACK":
            row[ix["e"]] = s["tracking_error"]
        elif name == "CTRL_TELEM_THETA" and not self.arc:
            for n, (lo, hi) in enumerate(self.bounds):
                row[ix[f"est{n + 1}"]] = normalise(s[_THETA[n]], lo, hi)
        elif name == "CTRL_TELEM_PHYS" and self.arc:
            self._arc_estimate(row, "eta_h", s["eta_hat"])
        elif name == "CTRL_TELEM_ARC" and self._arc_est:
            if not self.arc:
                self.arc = True
                for n in range(N_EST):
                    row[ix[f"est{n + 1}"]] = math.nan
                self.hub.set_est_labels(
                    [CONTROLLER_COLUMNS[TELEMETRY.index(k)] for k in self._arc_est])
            for sig, est in (("block_hat", "block_h"), ("fc_hat", "fc_h"), ("lag_hat", "lag_h")):
                self._arc_estimate(row, est, s[sig])
        elif name == "CTRL_STATUS":
            row[ix["state"]], row[ix["fault"]] = s["state"], s["fault_code"]
            t = row[ix["t"]]
            self.hub.set_state(s["state"], s["fault_code"], 0.0 if t != t else t,
                               history=False)  # CTRL_TRANSITION has them, with their ticks
            with self.hub.lock:
                self.hub.counters.update(overruns=s["overrun_count"],
                                         controller_rx_errors=s["rx_error_count"])
        elif name in _TIMING:
            col, signals = _TIMING[name]
            self.hub.add_window(col, [s[k] for k in signals], now)
        elif name == "CTRL_TRANSITION":
            if self.transitions:
                self.hub.add_transition(s["tr_count"], s["tr_tick"], s["tr_from"], s["tr_to"],
                                        s["tr_fault"], self.dt)
        elif name == ACK:
            i, result, value = decode_ack(r)
            pname = self.names[i] if 0 <= i < len(self.names) else f"#{i}"
            t = row[ix["t"]]
            self.hub.add_decision((None, 0.0 if t != t else t, self.hub.state, pname, None,
                                   result.name, value))
        return None


    def _arc_estimate(self, row: np.ndarray, name: str, value: float) -> None:
        """One of the ARC's estimates into its slot, 0 at its lower bound, 1 at its upper."""
        slot = self._arc_est.get(name)
        if slot is not None:
            col, lo, hi = slot
            row[col] = normalise(value, lo, hi)


class BusSource:
    """The panel as a MONITOR node: see the module docstring."""

    def __init__(self, bus: can.BusABC, hub: Hub, key: bytes | None, names: list[str],
                 theta_bounds: tuple[tuple[float, float], ...] = (),
                 bitrate: int = 1_000_000, dt: float = 1e-3,
                 arc_bounds: dict[str, tuple[float, float]] | None = None) -> None:
        self.bus, self.hub, self.key, self.names = bus, hub, key, names
        self.frames = BusFrames(hub, names, theta_bounds, dt, arc_bounds=arc_bounds)
        self.codec = self.frames.codec
        hub.est_labels = list(_THETA[:len(theta_bounds)])
        self.bitrate = bitrate
        self.budget = bus_load(self.codec.database, bitrate).total
        self._bits = {f.frame_id: frame_bits(f.length) for f in self.codec.frames.values()}
        self._seen: deque[tuple[float, int]] = deque()  # (receive time, frame id) of 1 s
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, name="panel-bus", daemon=True)
        hub.command = self._command
        hub.counters = {"panel_rx_bad": self.frames.bad}

    def start(self) -> BusSource:
        self.thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2.0)

    def _command(self, op: str, arg: dict[str, Any]) -> None:
        threading.Thread(target=self._send, args=(op, arg), daemon=True).start()

    def _send(self, op: str, arg: dict[str, Any]) -> None:
        with self._send_lock:
            operator_command(self.bus, self.key, self.names, op, arg, self.hub)

    def _run(self) -> None:
        pending: list[np.ndarray] = []
        next_flush = time.monotonic()
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.02)
            except BUS_ERRORS as exc:
                self.hub.outcome("bus", f"receive failed: {exc}")
                time.sleep(0.1)
                continue
            now = time.monotonic()
            if msg is not None:
                self._seen.append((now, msg.arbitration_id))
                row = self.frames.frame(msg, now)
                if row is not None:
                    pending.append(row)
            if now >= next_flush:
                next_flush = now + 0.02
                if pending:
                    self.hub.feed.extend(np.array(pending))
                    pending.clear()
                self._rates(now)

    def _rates(self, now: float) -> None:
        seen = self._seen
        while seen and seen[0][0] < now - 1.0:
            seen.popleft()
        counts: dict[int, int] = {}
        for _, fid in seen:
            counts[fid] = counts.get(fid, 0) + 1
        bits = sum(self._bits.get(fid, 135) * n for fid, n in counts.items())
        by_id = self.codec.by_id
        with self.hub.lock:
            self.hub.rates = {(by_id[f].name if f in by_id else hex(f)): n
                              for f, n in sorted(counts.items())}
            self.hub.bus_load = bits / self.bitrate
            self.hub.counters["bus_load_budget"] = self.budget


class DemoTap:
    """In the demo's process: the loop's new log rows and events into ``conn`` every
    ``period_s``; requests from ``conn`` out on ``bus`` (see the module docstring)."""

    def __init__(self, node: Any, bus: can.BusABC, conn: Any, key: bytes | None,
                 period_s: float = 0.04) -> None:
        self.node, self.bus, self.conn, self.key = node, bus, conn, key
        self.period_s = period_s
        self.names = [s.name for s in node.cfg.live]
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="panel-tap", daemon=True)
        self._rows = self._trans = self._warn = self._dec = 0
        self._bounds_sent = False

    def start(self) -> DemoTap:
        self.thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        with contextlib.suppress(Exception):
            self.send_new()  # the last rows and the final state

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.send_new()
                while self.conn.poll():
                    op, arg = self.conn.recv()
                    self._command(op, arg)
            except (EOFError, OSError, BrokenPipeError):
                return  # the panel's process is gone: the run goes on without it

    def _command(self, op: str, arg: dict[str, Any]) -> None:
        hub = _Outcomes()
        operator_command(self.bus, self.key, self.names, op, arg, hub)  # type: ignore[arg-type]
        for action, text in hub.lines:
            self.conn.send(("outcome", (action, text)))

    def send_new(self) -> None:
        node = self.node
        log = node.writer.log
        n = len(log)
        if n > self._rows:
            self.conn.send(("rows", log.array()[self._rows:n].copy()))
            self._rows = n
        sup = node.sup
        if not self._bounds_sent and node.step is not None:
            self.conn.send(("bounds", dict(node.step.controller.bounds())))
            self._bounds_sent = True
        new = [str(tr) for tr in sup.transitions[self._trans:]]
        new += [str(w) for w in sup.warnings[self._warn:]]
        self._trans, self._warn = len(sup.transitions), len(sup.warnings)
        if new:
            self.conn.send(("transitions", new))
        decisions = node.live.log[self._dec:]
        self._dec += len(decisions)
        for row in decisions:
            self.conn.send(("decision", row))
        r = node.result
        self.conn.send(("values", dict(node.live.values)))
        self.conn.send(("status", {"message": sup.message, "overruns": r.overruns,
                                   "stale_ticks": r.stale_ticks, "rx_ok": node.intake.rx_ok,
                                   "rx_bad": dict(r.rx_bad), "e2e_errors": sup.e2e_errors,
                                   "tx_errors": r.tx_errors,
                                   "param_auth_errors": node.params_auth.auth_errors}))


class _Outcomes:
    """A stand-in for the hub's ``outcome`` in the demo's process."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def outcome(self, action: str, text: str) -> None:
        self.lines.append((action, text))


def read_pipe(conn: Any, hub: Hub, columns: list[str]) -> threading.Thread:
    """In the panel's process: the tap's messages into ``hub``; ``hub.command`` to the tap."""
    rows = LogRows(columns, {})
    state_col, fault_col = columns.index("state"), columns.index("fault")
    send_lock = threading.Lock()

    def command(op: str, arg: dict[str, Any]) -> None:
        with send_lock:
            conn.send((op, arg))

    hub.command = command

    def run() -> None:
        nonlocal rows
        while True:
            try:
                kind, data = conn.recv()
            except (EOFError, OSError):
                hub.outcome("demo", "the run has ended")
                return
            if kind == "rows":
                hub.feed.extend(rows.convert(data))
                last = data[-1]
                # the supervisor's transitions come as "transitions", with their ticks: a
                # change seen in the rows (written later, by the log's thread) is not one more
                hub.set_state(int(last[state_col]), int(last[fault_col]), float(last[0]),
                              history=False)
            elif kind == "bounds":
                rows = LogRows(columns, data)
                hub.set_est_labels(rows.labels)
            elif kind == "transitions":
                hub.add_transitions(data)
            elif kind == "decision":
                hub.add_decision(data)
            elif kind == "status":
                hub.message = data.pop("message")
                with hub.lock:
                    hub.counters = data
            elif kind == "outcome":
                hub.outcome(*data)
            elif kind == "values":
                hub.set_values(data)

    th = threading.Thread(target=run, name="panel-pipe", daemon=True)
    th.start()
    return th


def load_run(path: str | Path, hub: Hub, cfg: BenchConfig | None = None) -> None:
    """A recorded run into ``hub``: ``path`` a run's directory (log.csv, else log.bin, and
    its CAN trace when it has one: :func:`run_trace`) or a trace file alone. The log's rows
    are the plots, the estimates placed within their bounds (:func:`estimate_bounds`); the
    trace gives the frame rates, the bus load, the controller's timing windows and
    transitions, and the plots when there is no log (the bus's view, as ``rac panel
    --interface`` shows it)."""
    from bench.logfile import read_csv
    from bench.logwriter import read_bin

    p = Path(path)
    trace = p if p.is_file() else None
    d = p.parent if trace is not None else p
    meta = read_json_object(d / "meta.json")
    has_log = trace is None and ((d / "log.csv").exists() or (d / "log.bin").exists())
    if trace is None:
        trace = run_trace(d, meta)
    if not has_log and trace is None:
        raise ValueError("no log.csv, log.bin or CAN trace in it")
    log = None
    if has_log:
        log = read_csv(d / "log.csv") if (d / "log.csv").exists() else read_bin(d)
    cfg = cfg or load_config()
    bounds = estimate_bounds(meta, cfg)
    named = [tr for tr in (meta.get("extra") or {}).get("transitions", []) if "->" in tr]
    if log is not None:
        rows = LogRows(log.columns, bounds)
        hub.est_labels = rows.labels
        data = rows.convert(log.data)
        hub.feed = type(hub.feed)(max(1, len(data)))
        hub.feed.extend(data)
        if len(data) and "state" in log.columns:
            st = log["state"]
            changes = np.flatnonzero(np.diff(st)) + 1
            for i in [0, *changes.tolist()]:
                hub.set_state(int(st[i]), int(log["fault"][i]), float(log["t"][i]),
                              history=not named)
    if named:  # the run's own record of them: ticks and messages
        hub.add_transitions(named)
    if trace is not None:
        _load_trace(trace, hub, cfg, rows_wanted=log is None, transitions=not named)
    extra = meta.get("extra") or {}
    if extra.get("final_state"):  # after the last logged tick: the run's own record of it
        with hub.lock:
            hub.state, hub.fault = extra["final_state"], extra.get("fault") or "NONE"
            hub.message = extra.get("fault_message") or ""
    path_params = d / "params.csv"
    if path_params.exists():
        import csv

        with path_params.open() as f:
            for r in csv.DictReader(f):
                hub.add_decision((int(r["tick"]), float(r["t"]), r["state"], r["name"],
                                  float(r["requested"]), r["result"], float(r["value"])))


#: Trace files python-can reads (``can.LogReader``; not .csv: that is the run's log).
TRACE_SUFFIXES = (".blf", ".asc", ".log", ".trc")


def run_trace(run_dir: Path, meta: dict[str, Any]) -> Path | None:
    """The run's CAN trace: ``rac run --trace``'s file as meta.json names it, if it is still
    there, else the one trace file in the run's directory."""
    named = (meta.get("extra") or {}).get("trace")
    if named and Path(named).is_file():
        return Path(named)
    found = sorted(f for f in run_dir.iterdir() if f.suffix in TRACE_SUFFIXES and f.is_file())
    return found[0] if found else None


def estimate_bounds(meta: dict[str, Any], cfg: BenchConfig) -> dict[str, tuple[float, float]]:
    """The projection box of each adapted estimate of a recorded run: meta.json's
    ``estimate_bounds`` (written by the run), else the controller meta.json names built from
    its config (``config``, when the file is still there, else ``cfg``); {} when unknown."""
    extra = meta.get("extra") or {}
    if extra.get("estimate_bounds"):
        return {k: (float(lo), float(hi)) for k, (lo, hi) in extra["estimate_bounds"].items()}
    kind, gains = extra.get("controller"), extra.get("gains")
    if not kind or not gains:
        return {}
    from bench.control_step import build_controller

    try:
        files = [f for f in str(extra.get("config") or "").split(" + ") if f]  # cfg.source
        if files and files != ["defaults"] and all(Path(f).is_file() for f in files):
            cfg = load_config(files)
        return dict(build_controller(cfg, kind, gains).bounds())
    except (ValueError, KeyError, OSError, BenchError):
        return {}


def _load_trace(trace: Path, hub: Hub, cfg: BenchConfig, rows_wanted: bool,
                transitions: bool) -> None:
    """A recorded CAN trace through :class:`BusFrames`: rows (if ``rows_wanted``), windows,
    transitions (if ``transitions``), decisions; the frames per second over the trace and
    the bus load they made."""
    from bench.cli.panel import arc_bounds, theta_bounds

    names = [s.name for s in cfg.live]
    frames = BusFrames(hub, names, theta_bounds(cfg), cfg.loop.dt, transitions=transitions,
                       arc_bounds=arc_bounds(cfg))
    if rows_wanted:
        hub.est_labels = list(_THETA)
    rows: list[np.ndarray] = []
    counts: dict[int, int] = {}
    first = last = None
    with can.LogReader(str(trace)) as reader:
        for msg in reader:
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            first = msg.timestamp if first is None else first
            last = msg.timestamp
            counts[msg.arbitration_id] = counts.get(msg.arbitration_id, 0) + 1
            row = frames.frame(msg, msg.timestamp)
            if row is not None and rows_wanted:
                rows.append(row)
    if rows:
        hub.feed = type(hub.feed)(len(rows))
        hub.feed.extend(np.array(rows))
    span = (last - first) if first is not None and last is not None else 0.0
    codec = frames.codec
    with hub.lock:
        hub.counters.update(trace=trace.name, trace_frames=sum(counts.values()),
                            trace_rx_bad=dict(frames.bad),
                            bus_load_budget=bus_load(codec.database, cfg.bus.bitrate).total)
        if span > 0:
            by_id = codec.by_id
            hub.rates = {(by_id[f].name if f in by_id else hex(f)): round(n / span, 1)
                         for f, n in sorted(counts.items())}
            bits = sum(frame_bits(by_id[f].length if f in by_id else 8) * n
                       for f, n in counts.items())
            hub.bus_load = bits / span / cfg.bus.bitrate
