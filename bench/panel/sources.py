"""Where the panel's data come from, each filling a :class:`Hub` from its own thread.

- :class:`BusSource` (``rac panel --interface I --channel C``): a MONITOR on the bus. Every
  frame decoded and checked (``dbc.receiver``); one row per valid POS_FB with the newest
  pressures, command, tracking error (y_d = y - e) and estimates; CTRL_STATUS gives state,
  overruns and the controller's rejected-frame count; frames per second per frame and the bus
  load they make (``dbc.busload.frame_bits``) against the DBC's worst case; its own decode
  errors by status. The loop's timing columns are not on the bus (nan here).
- :class:`DemoTap` (``rac demo --panel``, in the demo's process, off the tick path): every
  ``period_s`` it copies the log rows the loop appended since (``LogWriter.log``, the rows the
  writer thread writes), the supervisor's new transitions, the parameter decisions and the
  counters into a pipe to the panel's own process (:func:`read_pipe` there); requests come
  back the same way and go out as ``rac ctl`` sends them, on the tap's own bus. The panel's
  web server, JSON and websockets so run in another process and take no GIL from the loop.
- :func:`load_run` (``rac panel --log DIR``): a recorded run's log.csv (or log.bin).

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
from bench.operator import send_param
from bench.panel.feed import COLUMNS, INDEX
from bench.panel.hub import Hub, LogRows
from canbus.receive import BUS_ERRORS
from dbc.busload import bus_load, frame_bits
from dbc.codec import Codec
from dbc.param_auth import ACK, ParamSigner, decode_ack

_THETA = ("theta1_hat", "theta2_hat", "theta3_hat")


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


class BusSource:
    """The panel as a MONITOR node: see the module docstring."""

    def __init__(self, bus: can.BusABC, hub: Hub, key: bytes | None, names: list[str],
                 theta_bounds: tuple[tuple[float, float], ...] = (),
                 bitrate: int = 1_000_000) -> None:
        self.bus, self.hub, self.key, self.names = bus, hub, key, names
        self.codec = Codec.load()
        self.rx = self.codec.receiver()
        self.bounds = theta_bounds
        hub.est_labels = list(_THETA[:len(theta_bounds)])
        self.bitrate = bitrate
        self.budget = bus_load(self.codec.database, bitrate).total
        self._bits = {f.frame_id: frame_bits(f.length) for f in self.codec.frames.values()}
        self._row = np.full(len(COLUMNS), np.nan)
        self._t0: float | None = None
        self._seen: deque[tuple[float, int]] = deque()  # (receive time, frame id) of 1 s
        self._bad: dict[str, int] = {}
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, name="panel-bus", daemon=True)
        hub.command = self._command
        hub.counters = {"panel_rx_bad": self._bad}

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
                row = self.frame(msg, now)
                if row is not None:
                    pending.append(row)
            if now >= next_flush:
                next_flush = now + 0.02
                if pending:
                    self.hub.feed.extend(np.array(pending))
                    pending.clear()
                self._rates(now)

    def frame(self, msg: can.Message, now: float) -> np.ndarray | None:
        """One frame into the current row; a finished row (at POS_FB) is returned."""
        self._seen.append((now, msg.arbitration_id))
        r = self.rx.decode(msg)
        if not r.ok:
            if r.name not in ("OPERATOR_CMD", "PARAM_SYNC", "PARAM_SET"):  # new sessions
                self._bad[r.status.name] = self._bad.get(r.status.name, 0) + 1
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
        elif name == "CTRL_TELEM_THETA":
            for n, (lo, hi) in enumerate(self.bounds):
                row[ix[f"est{n + 1}"]] = (s[_THETA[n]] - lo) / (hi - lo)
        elif name == "CTRL_STATUS":
            row[ix["state"]], row[ix["fault"]] = s["state"], s["fault_code"]
            t = row[ix["t"]]
            self.hub.set_state(s["state"], s["fault_code"], 0.0 if t != t else t)
            with self.hub.lock:
                self.hub.counters.update(overruns=s["overrun_count"],
                                         controller_rx_errors=s["rx_error_count"])
        elif name == ACK:
            i, result, value = decode_ack(r)
            pname = self.names[i] if 0 <= i < len(self.names) else f"#{i}"
            t = row[ix["t"]]
            self.hub.add_decision((None, 0.0 if t != t else t, self.hub.state, pname, None,
                                   result.name, value))
        return None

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
                hub.set_state(int(last[state_col]), int(last[fault_col]), float(last[0]))
            elif kind == "bounds":
                rows = LogRows(columns, data)
                hub.est_labels = rows.labels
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


def load_run(run_dir: str | Path, hub: Hub) -> None:
    """A recorded run (log.csv, else log.bin) into ``hub``; estimates within the ARC's or
    the RAC's bounds from meta.json when it has them."""
    from bench.logfile import read_csv
    from bench.logwriter import read_bin

    d = Path(run_dir)
    log = read_csv(d / "log.csv") if (d / "log.csv").exists() else read_bin(d)
    bounds: dict[str, tuple[float, float]] = {}
    rows = LogRows(log.columns, bounds)
    hub.est_labels = rows.labels
    data = rows.convert(log.data)
    hub.feed = type(hub.feed)(max(1, len(data)))
    hub.feed.extend(data)
    if len(data) and "state" in log.columns:
        st = log["state"]
        changes = np.flatnonzero(np.diff(st)) + 1
        for i in [0, *changes.tolist()]:
            hub.set_state(int(st[i]), int(log["fault"][i]), float(log["t"][i]))
    for name in ("params.csv",):
        path = d / name
        if path.exists():
            import csv

            with path.open() as f:
                for r in csv.DictReader(f):
                    hub.add_decision((int(r["tick"]), float(r["t"]), r["state"], r["name"],
                                      float(r["requested"]), r["result"], float(r["value"])))
