"""Re-simulation: what the controller would have done with exactly the samples of a recorded run.

The recorded trace (`rac run --trace`, or python-can's logger on the bus) is replayed into the
loop itself: a ``ControllerNode`` in lockstep on a ``ReplayBus`` that hands it the recorded
feedback frames (POS_FB, PRES_FB, PRES_TANK_FB, SIM_STATUS) in their recorded order, and that,
where the recording has a VALVE_CMD, has nothing more queued, as the live bus had not: so
intake, pairing, re-send handling, supervisor and controller see the frames tick by tick as
the recorded loop saw them. Time is the frames' recorded timestamps (virtual: nothing waits).
The commands the node sends are kept beside the recorded ones; with the same controller,
version and config as the recording they are identical frame for frame (alive counters and
SecOC freshness start where the recording's did: its first SECOC_SYNC and VALVE_CMD)
(tests/integration/test_interop_lockstep.py), with another one the difference is what it would
have done. A real-time recording replays with lockstep's pairing (a tick per feedback pair),
which is how its ticks used the samples only when none was late or missed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from bench.config import BenchConfig
from bench.errors import BenchError
from bench.loop import ControllerNode, LoopOptions
from dbc import secoc
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode

_MARK = None  # in the replay stream: here the recorded controller sent a VALVE_CMD


class ResimError(BenchError):
    """A trace that cannot be re-simulated (the message says why)."""


@dataclass(frozen=True, slots=True)
class Command:
    """One VALVE_CMD: when (trace time from its first frame [s]), what, and its bytes."""

    t: float
    u: float
    enable: bool
    data: bytes


@dataclass
class Recording:
    """A trace split for the replay: the stream the loop reads, and what the recording sent."""

    stream: list[can.Message | None]
    sent: list[Command]
    states: list[tuple[float, str, str]]  # (t, state, fault) at each CTRL_STATUS change
    pos_frames: int
    t0: float
    fv: int | None = None  # the recorded controller's first SecOC freshness value


@dataclass
class ResimResult:
    """The re-simulation's commands beside the recorded ones, and the loop that made them."""

    recorded: list[Command]
    resim: list[Command]
    node: ControllerNode
    recorded_states: list[tuple[float, str, str]]
    ticks: int
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def identical(self) -> bool:
        """Same number of commands, each with the same bytes (value, enable, counter, MAC)."""
        return len(self.recorded) == len(self.resim) and all(
            a.data == b.data for a, b in zip(self.recorded, self.resim, strict=True))

    def differences(self) -> list[tuple[int, float, float, float]]:
        """(index, t [s], recorded u, re-simulated u) where the command values differ."""
        pairs = enumerate(zip(self.recorded, self.resim, strict=False))
        return [(i, a.t, a.u, b.u) for i, (a, b) in pairs if a.u != b.u or a.enable != b.enable]

    def summary(self) -> dict[str, Any]:
        n = min(len(self.recorded), len(self.resim))
        du = [abs(a.u - b.u) for a, b in zip(self.recorded[:n], self.resim[:n], strict=True)]
        diffs = self.differences()
        return {
            "commands_recorded": len(self.recorded), "commands_resim": len(self.resim),
            "ticks": self.ticks, "identical": self.identical,
            "values_identical": not diffs and len(self.recorded) == len(self.resim),
            "commands_differing": len(diffs),
            "first_difference_t_s": diffs[0][1] if diffs else None,
            "max_abs_du_v": max(du) if du else None,
            "rms_du_v": math.sqrt(sum(d * d for d in du) / n) if n else None,
            "final_state": self.node.sup.state.name, "fault": self.node.sup.fault.name,
            "transitions": self.node.transitions(),
            "recorded_states": [f"{t:.6f} {s} {f}" for t, s, f in self.recorded_states],
            **self.extra,
        }


def read_trace(path: str | Path, codec: Codec) -> Recording:
    """Split a python-can log file (any format it reads: .log, .asc, .blf, ...) into the
    controller's stream and its sent commands, by frame ID (the DBC's senders)."""
    path = Path(path)
    if not path.is_file():
        raise ResimError(f"{path}: no such trace file")
    try:
        frames = list(can.LogReader(str(path)))
    except Exception as exc:  # python-can raises many kinds on a file it cannot read
        raise ResimError(f"{path}: not a CAN trace python-can reads: {exc}") from None
    own = codec.ids_sent_by("CONTROLLER")
    valve_id = codec.frame("VALVE_CMD").frame_id
    status_id = codec.frame("CTRL_STATUS").frame_id
    rx = codec.receiver()
    stream: list[can.Message | None] = []
    sent: list[Command] = []
    states: list[tuple[float, str, str]] = []
    t0 = frames[0].timestamp if frames else 0.0
    pos_id = codec.frame("POS_FB").frame_id
    sync_id = codec.frame("SECOC_SYNC").frame_id
    n_pos = 0
    fv_high: int | None = None
    fv: int | None = None
    for m in frames:
        if m.is_error_frame or m.is_remote_frame:
            continue
        if m.arbitration_id not in own:
            stream.append(m)
            n_pos += m.arbitration_id == pos_id
        elif m.arbitration_id == valve_id:
            stream.append(_MARK)
            d = rx.decode(m)
            s = d.signals
            if fv is None and fv_high is not None:  # the FV the first command carried
                fv = (fv_high << secoc.COUNTER_BITS) | d.counter
            sent.append(Command(m.timestamp - t0, float(s["command"]), bool(s["enable"]),
                                bytes(m.data)))
        elif m.arbitration_id == sync_id and fv_high is None:
            fv_high = int(rx.decode(m).signals.get("sync_fv_high", 0))
        elif m.arbitration_id == status_id:
            s = rx.decode(m).signals
            state = _name(ControllerState, s.get("state"))
            fault = _name(FaultCode, s.get("fault_code"))
            if not states or states[-1][1:] != (state, fault):
                states.append((m.timestamp - t0, state, fault))
    if not n_pos:
        raise ResimError(f"{path}: no POS_FB in the trace: nothing to re-simulate")
    if not sent:
        raise ResimError(f"{path}: no VALVE_CMD in the trace: the controller's frames are "
                         "needed (record with `rac run --trace`, or log the whole bus)")
    return Recording(stream, sent, states, n_pos, t0, fv)


def _name(enum: Any, value: Any) -> str:
    try:
        return enum(int(value)).name
    except (TypeError, ValueError):
        return str(value)


class ReplayBus:
    """The recorded frames as a bus: ``recv`` gives them in order, and returns None (nothing
    queued) at each point where the recording sent a VALVE_CMD until the loop sends one or
    waits (a receive with a timeout); ``send`` keeps what the loop sends."""

    def __init__(self, stream: Sequence[can.Message | None], t0: float, valve_id: int) -> None:
        self.stream = stream
        self.valve_id = valve_id
        self.i = 0
        self.t = t0  # the newest frame's timestamp: the loop's clock
        self.sent: list[can.Message] = []

    def clock(self) -> float:
        return self.t

    def recv(self, timeout: float | None = None) -> can.Message | None:
        stream = self.stream
        while self.i < len(stream):
            msg = stream[self.i]
            if msg is _MARK:
                if timeout is not None and timeout <= 0.0:
                    return None  # the live bus had nothing more queued here
                self.i += 1  # a wait: the burst after the command comes
                continue
            self.i += 1
            self.t = msg.timestamp
            return msg
        return None  # the end of the recording (the loop then stops, RX_TIMEOUT)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = self.t
        self.sent.append(msg)
        if (self.i < len(self.stream) and self.stream[self.i] is _MARK
                and msg.arbitration_id == self.valve_id):
            self.i += 1  # the command the recording sent here

    def shutdown(self) -> None:
        pass

    @property
    def exhausted(self) -> bool:
        return self.i >= len(self.stream)


def _run(rec: Recording, cfg: BenchConfig, opts: LoopOptions,
         out: Path) -> tuple[ControllerNode, ReplayBus]:
    """One replay through a fresh loop (its own codec: alive counters and SecOC freshness
    from the start, as the recording's)."""
    codec = Codec.load(secoc_key=cfg.secoc.key_bytes, fv=rec.fv)
    bus = ReplayBus(rec.stream, rec.t0, codec.frame("VALVE_CMD").frame_id)
    clock = bus.clock
    node = ControllerNode(bus, cfg, opts, out, codec=codec, clock=clock, sleep=lambda s: None,
                          wall=clock)  # type: ignore[arg-type]
    node.run()
    return node, bus


def resimulate(trace: str | Path, cfg: BenchConfig, out: Path, *, controller: str = "rac",
               gain_set: str = "full", trajectory: str | None = None,
               latency_s: float = 0.0, scratch: Path | None = None) -> ResimResult:
    """Replay ``trace`` through ``controller`` (``gain_set``, ``cfg``) into ``out`` (the loop's
    log.csv); the recorded and the re-simulated commands. The run's length is the recorded
    one: a first pass counts the ticks the recording steps (into ``scratch``)."""
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, lockstep_spin_s=0.0))
    codec = Codec.load(secoc_key=cfg.secoc.key_bytes)
    rec = read_trace(trace, codec)
    dt = cfg.loop.dt
    opts = LoopOptions(mode="lockstep", duration_s=rec.pos_frames * dt, controller=controller,
                       gain_set=gain_set, trajectory=trajectory, latency_s=latency_s)
    first, _ = _run(rec, cfg, opts, scratch or out)  # each tick has >= 1 POS_FB
    ticks = first.result.ticks
    if ticks < 1:
        raise ResimError(f"{trace}: the loop stepped no tick on it ({first.result.reason})")
    opts = dataclasses.replace(opts, duration_s=ticks * dt)
    node, bus = _run(rec, cfg, opts, out)
    rx = codec.receiver()
    valve = codec.frame("VALVE_CMD").frame_id
    mine = []
    for m in bus.sent:
        if m.arbitration_id == valve:
            s = rx.decode(m).signals
            mine.append(Command(m.timestamp - rec.t0, float(s["command"]), bool(s["enable"]),
                                bytes(m.data)))
    return ResimResult(rec.sent, mine, node, rec.states, node.result.ticks,
                       extra={"trace": str(trace), "controller": controller,
                              "gains": gain_set, "latency_s": latency_s,
                              "config": cfg.source})


def write_commands_csv(path: Path, result: ResimResult) -> None:
    """commands.csv: one row per command, recorded and re-simulated side by side."""
    rows = ["i,t_s,u_recorded,enable_recorded,u_resim,enable_resim,du"]
    nan = math.nan
    for i in range(max(len(result.recorded), len(result.resim))):
        a = result.recorded[i] if i < len(result.recorded) else None
        b = result.resim[i] if i < len(result.resim) else None
        t = a.t if a is not None else b.t  # type: ignore[union-attr]
        ua, ub = (a.u if a else nan), (b.u if b else nan)
        rows.append(f"{i},{t:.9g},{ua:.10g},{int(a.enable) if a else ''},{ub:.10g},"
                    f"{int(b.enable) if b else ''},{ub - ua:.10g}")
    path.write_text("\n".join(rows) + "\n", encoding="ascii")


def plot_commands(path: Path, result: ResimResult, labels: Iterable[str] = ()) -> None:
    """The recorded and the re-simulated commands over the trace's time, and their gap."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(9, 5.5))
    rt = [c.t for c in result.recorded]
    ax1.plot(rt, [c.u for c in result.recorded], lw=1.0, label="recorded")
    n = min(len(result.recorded), len(result.resim))
    ax1.plot(rt[:n], [c.u for c in result.resim[:n]], lw=0.8, ls="--",
             label=f"re-simulated ({result.extra.get('controller')})")
    ax1.set_ylabel("valve command u [V]")
    ax1.legend(loc="upper right")
    du = [b.u - a.u for a, b in zip(result.recorded[:n], result.resim[:n], strict=True)]
    ax2.plot(rt[:n], du, lw=0.8)
    ax2.set_ylabel("re-simulated - recorded [V]")
    ax2.set_xlabel("trace time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
