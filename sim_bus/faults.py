"""Fault injection for the simulator node: between ``SimNode`` and its bus (docs/faults.md).

A ``FaultInjector`` holds a list of ``FaultSpec`` (parsed from ``NAME[:KEY=VALUE,...]``, the
``rac sim --fault`` syntax) and is given to ``SimNode(..., faults=injector)``. The node calls it
at four points: ``update`` at the start of each tick (windows, plant-parameter faults),
``feedback`` on the sample about to be published (freeze, spike), ``publish`` at the start of
each publication (delayed frames due, flood, unknown IDs, rogue and replayed commands) and
``send`` for every frame (drop, corrupt, truncate, duplicate, delay, stop). What it uses of the
node is ``FaultPort``: its codec, dt and plant, the expected ``fb_counter``, the last accepted
command counter, ``transmit`` (a frame past the faults) and ``set_param``. Every fault has a
window ``at`` .. ``at + duration`` of simulated time, counted in whole ticks. Random choices
come from one ``random.Random`` per fault, seeded from the injector's seed, the fault's index
and its name: a run in virtual time repeats exactly.

Frames are built only by ``dbc/codec.py``. Corrupt and truncate alter a *copy* of the bytes of a
codec-built frame, and flood / unknown send raw bytes on IDs the DBC does not define: that is
injecting a fault, not packing signals.
"""

from __future__ import annotations

import hashlib
import math
import random
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import can

from dbc.codec import Codec
from sim_bus.plant import Plant

FLOOD_MAX_PER_TICK = 16  # a 1 ms tick at 1 Mbit/s carries at most ~7 8-byte frames
FEEDBACK = ("POS_FB", "PRES_FB", "PRES_TANK_FB")
SIM_FRAMES = (*FEEDBACK, "SIM_STATUS")
SENSORS: dict[str, tuple[int, ...]] = {  # indices into the feedback (y, p1, p2, ps, pt)
    "position": (0,), "pressure": (1, 2, 3, 4), "p1": (1,), "p2": (2,), "ps": (3,), "pt": (4,),
}
BUS_FAULTS = ("drop", "delay", "duplicate", "corrupt", "truncate", "unknown", "flood")
SEND_FAULTS = ("drop", "corrupt", "truncate", "duplicate", "delay")  # order on the send path
SENSOR_FAULTS = ("freeze", "spike")
PARAM_FAULTS = {"beta": "beta", "supply": "ps_nominal"}
_TIMED = frozenset({"flood", "unknown", "rogue", "replay"})  # own frames, per publication
_ON_ROGUE_BUS = frozenset({"rogue", "replay"})


class FaultSpecError(ValueError):
    """A fault specification that cannot be used; the message names the fault and the key."""


# name -> {key: default}; None = required. "at" and "duration" are common to all.
_SCHEMA: dict[str, dict[str, Any]] = {
    "drop": {"p": 0.1, "frame": "feedback"},
    "delay": {"ticks": 1, "jitter": 0, "frame": "feedback"},
    "duplicate": {"p": 1.0, "frame": "feedback"},
    "corrupt": {"p": 1.0, "frame": "feedback"},
    "truncate": {"p": 1.0, "frame": "feedback", "length": -1},
    "unknown": {"id": 0x7F0, "every": 1},
    "freeze": {"sensor": "position"},
    "spike": {"sensor": "position", "offset": None, "ticks": 1},
    "flood": {"n": 4, "id": 0x001},
    "stop": {},
    "beta": {"fraction": 0.5},
    "supply": {"fraction": 0.2, "pressure": -1.0},
    "rogue": {"u": 10.0, "every": 1, "counter": 8, "ahead": 0},
    "replay": {"lag": 15, "every": 1},
}
FAULT_NAMES: tuple[str, ...] = tuple(_SCHEMA)
_INT_KEYS = frozenset({"ticks", "jitter", "length", "id", "every", "n", "counter", "ahead",
                       "lag"})
_STR_KEYS = frozenset({"frame", "sensor"})


@dataclass(frozen=True)
class FaultSpec:
    """One fault: its name, parameters (defaults filled in), window [s] of simulated time."""

    name: str
    params: Mapping[str, Any] = field(default_factory=dict)
    at: float = 0.0
    duration: float = math.inf

    def __post_init__(self) -> None:
        schema = _SCHEMA.get(self.name)
        if schema is None:
            raise FaultSpecError(f"unknown fault {self.name!r}; known: {', '.join(FAULT_NAMES)}")
        unknown = sorted(set(self.params) - set(schema))
        if unknown:
            keys = ", ".join(["at", "duration", *schema]) or "at, duration"
            raise FaultSpecError(f"fault {self.name}: unknown parameter(s) {unknown}; known: "
                                 f"{keys}")
        params = {**schema, **self.params}
        for key, value in params.items():
            if value is None:
                raise FaultSpecError(f"fault {self.name}: parameter {key!r} is required")
            params[key] = _typed(self.name, key, value)
        for key, value in (("at", self.at), ("duration", self.duration)):
            object.__setattr__(self, key, _typed(self.name, key, value))
        object.__setattr__(self, "params", params)
        _check(self)

    def __str__(self) -> str:
        return self.name


def _fail(spec: FaultSpec, key: str, why: str) -> None:
    raise FaultSpecError(f"fault {spec.name}: {key}={spec.params.get(key, '')} {why}")


def _check(spec: FaultSpec) -> None:
    p = spec.params
    if not (math.isfinite(spec.at) and spec.at >= 0.0):
        raise FaultSpecError(f"fault {spec.name}: at={spec.at} must be a time >= 0 s")
    if not spec.duration > 0.0:
        raise FaultSpecError(f"fault {spec.name}: duration={spec.duration} must be > 0 s")
    if "p" in p and not 0.0 <= p["p"] <= 1.0:
        _fail(spec, "p", "must be a probability in 0..1")
    for key in ("ticks", "every", "n"):
        if key in p and p[key] < (0 if spec.name == "delay" else 1):
            _fail(spec, key, "is too small")
    if p.get("jitter", 0) < 0:
        _fail(spec, "jitter", "must be >= 0 ticks")
    if spec.name == "flood" and not 1 <= p["n"] <= FLOOD_MAX_PER_TICK:
        _fail(spec, "n", f"must be 1..{FLOOD_MAX_PER_TICK} frames per tick")
    if "id" in p and not 0 <= p["id"] <= 0x7FF:
        _fail(spec, "id", "must be an 11-bit identifier")
    if "sensor" in p and p["sensor"] not in SENSORS:
        _fail(spec, "sensor", f"must be one of {', '.join(SENSORS)}")
    if spec.name in ("beta", "supply") and not 0.0 < p["fraction"] <= 1.0:
        _fail(spec, "fraction", "must be in (0, 1]")
    if spec.name == "rogue" and not 0 <= p["counter"] <= 15:
        _fail(spec, "counter", "must be an alive counter offset 0..15")
    if spec.name == "rogue" and not 0 <= p["ahead"] <= 15:
        _fail(spec, "ahead", "must be 0 (own stream) or 1..15 counts ahead of the last command")
    if spec.name == "replay" and p["lag"] < 1:
        _fail(spec, "lag", "must be >= 1 recorded commands back")
    if spec.name == "spike" and not math.isfinite(p["offset"]):
        _fail(spec, "offset", "must be finite (SI: m or Pa)")


def _typed(name: str, key: str, value: Any) -> Any:
    """``value`` as the type of ``key`` (str, int or float), or FaultSpecError."""
    if key in _STR_KEYS:
        ok = isinstance(value, str)
    elif key in _INT_KEYS:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        value = float(value) if ok else value
    if not ok:
        kind = "a name" if key in _STR_KEYS else "an integer" if key in _INT_KEYS else "a number"
        raise FaultSpecError(f"fault {name}: {key}={value!r} is not {kind}")
    return value


def _value(name: str, key: str, text: str) -> Any:
    if key in _STR_KEYS:
        return text
    try:
        if key in _INT_KEYS:
            return int(text, 0)
        return float(text)
    except ValueError:
        kind = "an integer" if key in _INT_KEYS else "a number"
        raise FaultSpecError(f"fault {name}: {key}={text} is not {kind}") from None


def parse_fault(text: str) -> FaultSpec:
    """``NAME[:KEY=VALUE,...]`` (the ``--fault`` syntax), e.g. ``freeze:sensor=position,at=2``.

    ``at`` (start) and ``duration`` are in seconds of simulated time. FaultSpecError names the
    fault and the parameter at fault.
    """
    name, _, rest = text.strip().partition(":")
    name = name.strip()
    if name not in _SCHEMA:
        raise FaultSpecError(f"unknown fault {name!r} in {text!r}; known: {', '.join(FAULT_NAMES)}")
    params: dict[str, Any] = {}
    at, duration = 0.0, math.inf
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, val = item.partition("=")
        key, val = key.strip(), val.strip()
        if not eq or not key or not val:
            raise FaultSpecError(f"fault {name}: expected KEY=VALUE, not {item!r}")
        if key in ("at", "duration"):
            number = _value(name, key, val)
            at, duration = (number, duration) if key == "at" else (at, number)
        elif key in params:
            raise FaultSpecError(f"fault {name}: parameter {key!r} given twice")
        else:
            params[key] = _value(name, key, val) if key in _SCHEMA[name] else val
    return FaultSpec(name, params, at, duration)


def from_config(table: Iterable[Mapping[str, Any]]) -> list[FaultSpec]:
    """FaultSpecs from a list of tables ``{name = "drop", p = 0.05, at = 1.0, ...}``."""
    out = []
    for entry in table:
        entry = dict(entry)
        name = entry.pop("name", None)
        if not isinstance(name, str):
            raise FaultSpecError(f"faults: each entry needs name = one of {', '.join(FAULT_NAMES)}")
        at = entry.pop("at", 0.0)
        duration = entry.pop("duration", math.inf)
        out.append(FaultSpec(name, entry, at, duration))
    return out


class _Active:
    """A bound fault: spec, window in ticks, its own random stream, run-time state."""

    __slots__ = ("count", "end", "ids", "name", "on", "p", "rng", "spec", "start", "state")

    def __init__(self, spec: FaultSpec, index: int, seed: int, dt: float, ids: frozenset[int]
                 ) -> None:
        self.spec = spec
        self.name = spec.name
        self.p = spec.params
        self.start = math.ceil(spec.at / dt - 1e-6)
        span = spec.duration / dt
        self.end = math.inf if math.isinf(span) else self.start + max(1, round(span))
        if spec.name == "spike" and math.isinf(span):
            self.end = self.start + spec.params["ticks"]  # its flag clears after the spike
        self.rng = random.Random(f"{seed}:{index}:{spec.name}")
        self.ids = ids
        self.on = False
        self.state: Any = None
        self.count = 0  # frames or samples affected


class FaultPort(Protocol):
    """What the injector uses of the node it stands in front of (``SimNode`` is one)."""

    codec: Codec
    dt: float
    plant: Plant
    expected_fb: int  # fb_counter the next command must carry (-1: none yet)

    @property
    def accepted_counter(self) -> int:
        """Alive counter of the last accepted VALVE_CMD (-1: none yet)."""
        ...

    def transmit(self, msg: can.Message) -> None:
        """Put one frame on the bus, past the faults."""
        ...

    def set_param(self, name: str, value: float) -> None:
        """Change one plant parameter (and its SIM_STATUS fault flag)."""
        ...


class FaultInjector:
    """Seeded fault injection for one ``SimNode``; give it as ``SimNode(..., faults=...)``.

    ``rogue_bus`` is a second handle on the same bus, needed by the ``rogue`` fault (a frame a
    bus handle sends is not received by that handle). Counters: ``stats()``.
    """

    def __init__(self, specs: Iterable[FaultSpec | str], seed: int = 0,
                 rogue_bus: can.BusABC | None = None) -> None:
        self.specs = [s if isinstance(s, FaultSpec) else parse_fault(s) for s in specs]
        self.seed = seed
        self.rogue_bus = rogue_bus
        self.node: FaultPort | None = None
        self._valve_id = -1
        self.faults: list[_Active] = []
        self.crashed = False
        self.flags: frozenset[str] = frozenset()
        self._send_active: list[_Active] = []  # active send-path faults, in SEND_FAULTS order
        self._sensor_active: list[_Active] = []
        self._timed_active: list[_Active] = []  # active flood, unknown, rogue
        self._delay_ids: frozenset[int] = frozenset()
        self._rogue_codec: Codec | None = None
        self._recorded: deque[can.Message] = deque()  # replay: the controller's VALVE_CMDs
        self._record_len = 0  # replay: how many to keep (0: no replay fault)
        self._delayed: deque[tuple[int, can.Message]] = deque()
        self._n = 0  # publications (== ticks in realtime; lockstep re-sends count too)
        self._last_release = 0
        self._last_fb: tuple[float, float, float, float, float] | None = None
        self.swallowed = 0  # frames not sent after a stop fault
        self.rogue_sent = 0

    # -- binding ------------------------------------------------------------------------------
    def bind(self, node: FaultPort) -> None:
        """Attach to ``node`` (done by SimNode); checks what needs the node's codec and dt."""
        self.node = node
        codec: Codec = node.codec
        self._valve_id = codec.frame("VALVE_CMD").frame_id
        self.faults = []
        for i, spec in enumerate(self.specs):
            ids: frozenset[int] = frozenset()
            p = spec.params
            if "frame" in p:
                ids = _frame_ids(spec, codec)
            if "id" in p and p["id"] in codec.by_id:
                raise FaultSpecError(f"fault {spec.name}: id=0x{p['id']:03X} is a DBC frame "
                                     f"({codec.by_id[p['id']].name}); pick an undefined ID")
            if spec.name in PARAM_FAULTS:
                param = PARAM_FAULTS[spec.name]
                initial = node.plant.params.get(param)
                settable = getattr(node.plant, "SETTABLE", None)
                if settable is not None and param not in settable:
                    raise FaultSpecError(f"fault {spec.name}: the plant has no {param}")
            if spec.name in _ON_ROGUE_BUS and self.rogue_bus is None:
                raise FaultSpecError(f"fault {spec.name}: needs a second bus handle (rogue_bus)")
            if spec.name == "rogue":
                # it has no key; with SecOC on it MACs with a key of its own (a forgery)
                key = _rogue_key(self.seed) if codec.secured else None
                self._rogue_codec = Codec.load(secoc_key=key, fv=0)
                self._rogue_codec.set_next_counter("VALVE_CMD", p["counter"])  # this far ahead
            if spec.name == "replay":
                self._record_len = max(self._record_len, p["lag"] + 1)
                self._recorded = deque(maxlen=self._record_len)
            fault = _Active(spec, i, self.seed, node.dt, ids)
            if spec.name in PARAM_FAULTS:
                fault.state = initial
            self.faults.append(fault)
        self._delay_ids = frozenset(i for f in self.faults if f.name == "delay" for i in f.ids)

    # -- per tick -----------------------------------------------------------------------------
    def update(self, k: int) -> None:
        """Start of tick ``k``, before its sample: windows, plant-parameter faults."""
        changed = False
        for f in self.faults:
            on = f.start <= k < f.end
            if on != f.on:
                f.on = on
                changed = True
                self._switch(f, on)
        if changed:
            self._send_active = [f for n in SEND_FAULTS for f in self.faults
                                 if f.on and f.name == n]
            self._sensor_active = [f for f in self.faults if f.on and f.name in SENSOR_FAULTS]
            self._timed_active = [f for f in self.faults if f.on and f.name in _TIMED]
            self.flags = frozenset(flag for f in self.faults if f.on
                                   for flag in _flags(f))

    def publish(self, k: int) -> None:
        """Start of a publication of tick ``k`` (lockstep re-sends too): due and timed frames."""
        node = self.node
        assert node is not None
        self._n += 1
        if self._record_len:
            self._record()
        if self.crashed:
            return
        if self._delayed:
            n = self._n
            while self._delayed and self._delayed[0][0] <= n:
                node.transmit(self._delayed.popleft()[1])
        for f in self._timed_active:
            name = f.name
            if name == "flood":
                for _ in range(f.p["n"]):
                    # junk on an undefined, high-priority ID: a fault, not a codec frame
                    node.transmit(can.Message(arbitration_id=f.p["id"], is_extended_id=False,
                                               data=f.rng.randbytes(8)))
                    f.count += 1
            elif name == "unknown" and (k - f.start) % f.p["every"] == 0:
                node.transmit(can.Message(arbitration_id=f.p["id"], is_extended_id=False,
                                           data=f.rng.randbytes(8)))
                f.count += 1
            elif name == "rogue" and (k - f.start) % f.p["every"] == 0:
                self._rogue_send(f)
            elif name == "replay" and (k - f.start) % f.p["every"] == 0:
                self._replay_send(f)

    def _switch(self, f: _Active, on: bool) -> None:
        node = self.node
        assert node is not None
        name = f.name
        if name == "stop" and on:
            self.crashed = True
            self._delayed.clear()
        elif name in PARAM_FAULTS:
            param, initial = PARAM_FAULTS[name], f.state
            if on:
                value = f.p.get("pressure", -1.0)
                node.set_param(param, value if value > 0.0 else f.p["fraction"] * initial)
            else:
                node.set_param(param, initial)
        elif name == "freeze" and on:
            f.state = self._last_fb  # None before the first sample: that sample, then

    def _rogue_send(self, f: _Active) -> None:
        codec, bus, node = self._rogue_codec, self.rogue_bus, self.node
        assert codec is not None and bus is not None and node is not None
        fb = node.expected_fb if node.expected_fb >= 0 else 0  # it even copies fb_counter
        while bus.recv(0.0) is not None:  # its receive queue is never read otherwise
            pass
        ahead = f.p["ahead"]
        last = node.accepted_counter
        if ahead and last >= 0:  # aligned just ahead of the accepted stream
            codec.set_next_counter("VALVE_CMD", (last + ahead) % 16)
        try:
            bus.send(codec.encode_valve_command(f.p["u"], fb_counter=fb))
        except can.CanError:
            return
        f.count += 1
        self.rogue_sent += 1

    def _record(self) -> None:
        """Replay: keep the newest VALVE_CMDs seen on the rogue bus handle (drained here)."""
        bus = self.rogue_bus
        assert bus is not None
        valve_id = self._valve_id
        while (msg := bus.recv(0.0)) is not None:
            if msg.arbitration_id == valve_id:
                self._recorded.append(msg)

    def _replay_send(self, f: _Active) -> None:
        """Re-send, byte for byte, the command recorded ``lag`` commands before the newest:
        lag 15 carries the alive counter one ahead of the stream (two with lag 14)."""
        rec = self._recorded
        lag = f.p["lag"]
        if len(rec) <= lag:
            return
        old = rec[-1 - lag]
        assert self.rogue_bus is not None
        try:
            self.rogue_bus.send(can.Message(arbitration_id=old.arbitration_id,
                                            is_extended_id=False, dlc=old.dlc, data=old.data))
        except can.CanError:
            return
        f.count += 1
        self.rogue_sent += 1

    # -- feedback values ----------------------------------------------------------------------
    def feedback(self, fb: tuple[float, float, float, float, float]
                 ) -> tuple[float, float, float, float, float]:
        """The sample to publish, with the active sensor faults applied."""
        if self._sensor_active:
            out = list(fb)
            for f in self._sensor_active:
                idx = SENSORS[f.p["sensor"]]
                if f.name == "freeze":
                    if f.state is None:
                        f.state = fb
                    for i in idx:
                        out[i] = f.state[i]
                    f.count += 1
                elif f.count < f.p["ticks"]:  # spike: the first `ticks` samples of its window
                    for i in idx:
                        out[i] += f.p["offset"]
                    f.count += 1
            fb = (out[0], out[1], out[2], out[3], out[4])
        self._last_fb = fb
        return fb

    # -- the send path ------------------------------------------------------------------------
    def send(self, msg: can.Message) -> None:
        """One frame of the node through the active bus faults."""
        node = self.node
        assert node is not None
        if self.crashed:
            self.swallowed += 1
            return
        if not self._send_active and not self._delayed:
            node.transmit(msg)
            return
        fid = msg.arbitration_id
        out = [msg]
        for f in self._send_active:
            if fid not in f.ids:
                continue
            name = f.name
            if name == "delay":
                release = self._n + f.p["ticks"] + (f.rng.randint(0, f.p["jitter"])
                                                     if f.p["jitter"] else 0)
                release = max(release, self._last_release)  # a queue: never reordered
                self._last_release = release
                for m in out:
                    self._delayed.append((release, m))
                f.count += len(out)
                return
            if f.p["p"] < 1.0 and f.rng.random() >= f.p["p"]:
                continue
            f.count += 1
            if name == "drop":
                return
            # duplicate: the same bytes again (COUNTER_REPEAT); corrupt, truncate: altered copies
            out = [*out, out[-1]] if name == "duplicate" else [_altered(m, f) for m in out]
        if self._delayed and fid in self._delay_ids:  # window closed: behind those still held
            self._delayed.extend((self._last_release, m) for m in out)
            return
        for m in out:
            node.transmit(m)

    # -- reporting ----------------------------------------------------------------------------
    def active(self) -> list[str]:
        """Names of the faults active now."""
        return [f.name for f in self.faults if f.on]

    def stats(self) -> dict[str, int]:
        """Per fault ``fault_<name>`` frames/samples affected; ``faults_active``, swallowed."""
        out: dict[str, int] = {}
        for f in self.faults:
            key = f"fault_{f.name}"
            out[key] = out.get(key, 0) + f.count
        out["faults_active"] = sum(f.on for f in self.faults)
        out["fault_swallowed"] = self.swallowed
        out["fault_delayed_pending"] = len(self._delayed)
        return out


def _frame_ids(spec: FaultSpec, codec: Codec) -> frozenset[int]:
    text = spec.params["frame"]
    names: list[str] = []
    for part in text.split("+"):
        if part == "feedback":
            names += FEEDBACK
        elif part == "all":
            names += SIM_FRAMES
        elif part in SIM_FRAMES:
            names.append(part)
        else:
            raise FaultSpecError(f"fault {spec.name}: frame={text}: {part!r} is not a frame the "
                                 f"simulator sends ({', '.join(SIM_FRAMES)}, feedback, all)")
    return frozenset(codec.frame(n).frame_id for n in names)


def _rogue_key(seed: int) -> bytes:
    """A key that is not the bench's: what a rogue without the key can do at best."""
    return hashlib.blake2s(f"rac-bench rogue {seed}".encode()).digest()


def _altered(msg: can.Message, f: _Active) -> can.Message:
    """A copy of a codec-built frame with its bytes altered: injecting a fault, not packing."""
    data = bytearray(msg.data)
    if f.name == "corrupt":
        bit = f.rng.randrange(8 * len(data))
        data[bit // 8] ^= 1 << (bit % 8)  # one flipped bit: CRC-8 catches every single-bit error
    else:  # truncate
        n = f.p["length"]
        data = data[: len(data) - 1 if n < 0 else min(n, len(data) - 1)]
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       dlc=len(data), data=bytes(data), check=False)


def _flags(f: _Active) -> tuple[str, ...]:
    """The SIM_STATUS fault flags an active fault raises (plant faults: via set_param)."""
    if f.name in BUS_FAULTS or f.name in _ON_ROGUE_BUS:
        return ("fault_bus",)
    if f.name in SENSOR_FAULTS:
        idx = SENSORS[f.p["sensor"]]
        return ("fault_pos_sensor",) if idx == (0,) else ("fault_pres_sensor",)
    return ()
