"""The simulator CAN node: the plant standing in for the valve and the sensors, on the bus.

The plant stays pure; this module adds the clock, the bus and the codec (``dbc/codec.py`` builds
and parses every frame). Two modes, the protocol of ``docs/architecture.md`` ("The bench on the
bus"):

- ``realtime``: its own ``FixedRate(dt)`` clock. Each tick: drain the bus without blocking and
  keep the newest valid ``VALVE_CMD``; publish the feedback of the current sample (``POS_FB``,
  ``PRES_FB`` every tick, ``PRES_TANK_FB`` and ``SIM_STATUS`` at their DBC cycle times); step the
  plant one tick with the command held (ZOH): ``valve_policy`` ``next-cycle``. With
  ``on-arrival`` the tick is integrated when it has ended, before the new sample: the command
  acting at its start, then each command drained since from its receive timestamp
  (``frame_clock_offset``: timestamp minus ``clock()``; measured at start by default). Per
  command the node keeps its latency from the sample it answers, to arrival and to acting
  (``latency_stats``). No valid command for ``valve_watchdog_s`` drives
  the valve to 0 V, as a real valve amplifier does. After a stall the plant first integrates
  the missed ticks, unsent (``sim_bus.stall_catch_up``).
- ``lockstep``: publish tick k, wait for the command that answers its ``POS_FB`` (re-sending
  every ``resend_s``), step: ``sim_bus.lockstep_protocol``.

Per tick the feedback is ``measure()`` of the sample k, taken before the step (as the offline
loop does), delayed by ``round(sensor_delay_s/dt)`` ticks through a ring buffer (the first
sample is repeated until the ring has filled). Commands are accepted only from the frame IDs
the DBC has the CONTROLLER send to the SIMULATOR, and only with status ``OK`` from the codec's
``Receiver`` (CRC, counter, length, range); the node's own IDs (udp_multicast echoes) are
dropped. ``enable = 0`` and ``mode`` FAILSAFE put the spool to its fail-safe position, HOLD to
null: both 0 V here (the plant's valve has no fail-safe offset).

Which commands and SecOC syncs the valve takes (one alive-counter stream, sessions adopted
only at start or while idle): ``sim_bus.command_gate``. SIM_STATUS fault flags:
``sim_bus.fault_flags``.

``faults``: an optional ``sim_bus.faults.FaultInjector`` between the node and its bus. The
counters and the console line: ``sim_bus.node_stats``.
"""

from __future__ import annotations

import math
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable

import can

from canbus.modes import MODES, Mode
from canbus.rate import FixedRate
from canbus.receive import drain
from canbus.spin import lockstep_spin
from dbc.codec import Codec
from dbc.enums import PlantModel, SimMode, Status, ValveMode
from dbc.feedback_auth import FeedbackSigner
from sim_bus.command_gate import CommandGate
from sim_bus.diverged import PlantDiverged, check_finite
from sim_bus.fault_flags import FAULT_FLAGS, ParamFlags
from sim_bus.faults import FaultInjector
from sim_bus.freshness_store import FreshnessStore
from sim_bus.latency import VALVE_POLICIES, DelayedCommand, ValvePolicy
from sim_bus.lockstep_protocol import LockstepProtocol
from sim_bus.node_stats import NodeStats
from sim_bus.plant import Plant
from sim_bus.publisher import FeedbackPublisher
from sim_bus.stall_catch_up import StallCatchUp

NODE = "SIMULATOR"
CONTROLLER = "CONTROLLER"
NULL_COMMAND = 0.0  # HOLD: spool to null [V]
FAILSAFE_COMMAND = 0.0  # enable = 0 or FAILSAFE: the fail-safe spool position [V]


class SimNode(NodeStats, StallCatchUp, LockstepProtocol):
    """The plant on the bus; ``run()`` it, or drive ``realtime_tick`` / ``lockstep_tick``.

    clock() -> s and sleep(s) drive the real-time ticker, the watchdog, the lockstep re-send
    deadline and the frame rates; spin_s is the ticker's final busy-wait (``canbus.rate``). For
    realtime tests inject ``canbus.clock.VirtualClock`` with ``spin_s=0`` (a virtual clock does
    not move while spinning). The lockstep wait for the command busy-polls the bus for up to
    ``lockstep_spin_s`` while that pays, and only in a process pinned to a CPU
    (``canbus.spin.lockstep_spin``; 0, the default, never: a controller thread in the same
    process needs the GIL to answer), then blocks in ``bus.recv``, at most ``POLL_S`` at a
    time. ``fv_store``: the SecOC freshness kept across a restart (``sim_bus.freshness_store``;
    None: in memory only). ``latency_s`` (lockstep): each command acts that long after its sample;
    ``valve_policy`` (realtime): ``next-cycle`` or ``on-arrival`` (module docstring).
    Counters are plain attributes; ``stats()`` returns them all.
    """

    def __init__(
        self,
        bus: can.BusABC,
        plant: Plant,
        codec: Codec,
        *,
        mode: Mode = "realtime",
        dt: float = 1e-3,
        sensor_delay_s: float = 0.0,
        valve_watchdog_s: float = 0.05,
        resend_s: float = 0.1,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        spin_s: float = 200e-6,
        lockstep_spin_s: float = 0.0,
        plant_model: PlantModel | None = None,
        faults: FaultInjector | None = None,
        latency_s: float = 0.0,
        valve_policy: ValvePolicy = "next-cycle",
        frame_clock_offset: float | None = None,
        fv_store: FreshnessStore | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, not {dt}")
        if not sensor_delay_s >= 0.0:
            raise ValueError(f"sensor_delay_s must be >= 0, not {sensor_delay_s}")
        if not valve_watchdog_s > 0.0:
            raise ValueError(f"valve_watchdog_s must be > 0, not {valve_watchdog_s}")
        if not resend_s > 0.0:
            raise ValueError(f"resend_s must be > 0, not {resend_s}")
        if not lockstep_spin_s >= 0.0:
            raise ValueError(f"lockstep_spin_s must be >= 0, not {lockstep_spin_s}")
        if valve_policy not in VALVE_POLICIES:
            raise ValueError(f"valve_policy must be one of {VALVE_POLICIES}, not {valve_policy!r}")
        self._delay = DelayedCommand(latency_s, dt)  # lockstep: the command acts latency_s late
        self.latency_s = latency_s
        self.valve_policy: ValvePolicy = valve_policy
        self.on_arrival = valve_policy == "on-arrival" and mode == "realtime"
        # receive timestamps (time.time() on python-can's buses) minus this: the node's clock
        self._frame_offset = (time.time() - clock() if frame_clock_offset is None
                              else frame_clock_offset)
        self.bus = bus
        self.plant = plant
        self.codec = codec
        self.mode: Mode = mode
        self.lockstep = mode == "lockstep"
        self.dt = dt
        self.delay_ticks = round(sensor_delay_s / dt)
        self.valve_watchdog_s = valve_watchdog_s
        self.resend_s = resend_s
        self._clock = clock
        self._sleep = sleep
        self._spin_s = spin_s
        self.lockstep_spin = lockstep_spin(lockstep_spin_s)  # pinned only; counts hits, misses

        status = codec.frame("SIM_STATUS")
        sim_time_step = status.message.get_signal_by_name("sim_time").conversion.scale
        if self.lockstep and abs(dt / sim_time_step - round(dt / sim_time_step)) > 1e-6:
            raise ValueError(
                f"lockstep: dt = {dt} s must be a multiple of the SIM_STATUS.sim_time "
                f"resolution {sim_time_step} s, or ticks would repeat a sim_time"
            )
        self._own = codec.ids_sent_by(NODE)
        self._accepted = (codec.ids_sent_by(CONTROLLER) & codec.ids_received_by(NODE)) - self._own
        key = codec.secoc_key  # SecOC: POS_FB tagged over the sample and the controller session
        self.signer = FeedbackSigner(key, codec) if key is not None else None
        self.publisher = FeedbackPublisher(codec, dt, self._send, self._last_fv, self.signer)
        kind = getattr(plant, "KIND", "full")
        self._status = {
            "sim_mode": SimMode.RUNNING,
            "plant_model": plant_model if plant_model is not None else (
                PlantModel.CONTROL_MODEL if kind == "control" else PlantModel.FULL_MODEL),
            **{flag: 0 for flag, _ in FAULT_FLAGS},
            "sim_time": 0.0,
        }
        self.gate = CommandGate(codec, fv_store)  # VALVE_CMD, SECOC_SYNC; decodes every frame
        self._ring: deque[tuple[float, float, float, float, float]] = deque(
            maxlen=self.delay_ticks + 1)
        self._lock = threading.Lock()  # plant access: the loop vs set_param from other threads
        self._stop = threading.Event()
        self._params = ParamFlags(getattr(plant, "params", None))
        self.secured = self.gate.secured

        self.k = 0  # ticks stepped; the sample being published is k
        # the true position [m] at each sample measured, when a caller in the same process
        # wants the true tracking error (`rac demo`: 8 bytes a tick); None: not kept
        self.truth_trace: array[float] | None = None
        self.command = 0.0  # valve command applied over the last step [V]
        self.held = 0.0  # valve voltage of the newest valid command (mode/enable applied) [V]
        self.feedback: tuple[float, float, float, float, float] = (0.0,) * 5  # last published
        self.controller_state: int | None = None  # from CTRL_STATUS
        self._last_command_at: float | None = None
        self._now = 0.0  # clock time of the tick (or lockstep wait) handling frames
        self._grid: tuple[float, int] | None = None  # real time: (clock time, k) of tick k
        self.ticks_caught_up = 0  # real time: plant ticks integrated after a stall, unsent
        self.watchdog_tripped = True  # no command yet: valve at 0 V (not counted as a trip)
        self._pending = 0  # on-arrival: 1 while the published sample's tick is not integrated
        self._t_sample = 0.0  # on-arrival: clock time of the sample the plant stands at
        self._arrivals: list[tuple[float, float]] = []  # on-arrival: (clock time, command)
        self._arrival = 0.0  # clock time the last accepted command arrived
        # realtime: per command, sample instant to arrival and to acting [s] (the last 2^16)
        self.arrival_latencies: deque[float] = deque(maxlen=1 << 16)
        self.applied_latencies: deque[float] = deque(maxlen=1 << 16)
        self.command_age_ticks = -1  # ticks from that POS_FB to its command (realtime latency)
        self.max_command_age_ticks = -1

        self._init_stats(clock)
        self.diverged: PlantDiverged | None = None  # why run() returned "diverged"
        self.faults = faults
        if faults is not None:
            faults.bind(self)

    # -- state -----------------------------------------------------------------
    @property
    def ticks(self) -> int:
        """Ticks stepped so far."""
        return self.k

    @property
    def accepted_counter(self) -> int:
        """Alive counter of the last accepted VALVE_CMD (-1: none yet; ``FaultPort``)."""
        return self.gate.accepted_counter

    @property
    def expected_fb(self) -> int:
        """fb_counter the next command must carry: the last POS_FB's (-1: none yet)."""
        return self.publisher.expected_fb

    def _last_fv(self) -> int:
        return self.gate.last_fv

    # -- runtime parameter changes ------------------------------------------------------------
    def set_param(self, name: str, value: float) -> None:
        """Change one plant parameter from the next step on (``Plant.set_param``; thread-safe).

        Raises the plant's ParamError for an unknown or unused name or a bad value. A value
        other than the initial one raises the matching SIM_STATUS fault flag (``fault_flag``).
        """
        with self._lock:
            self.plant.set_param(name, value)
        self._params.set(name, value)
        self._params.write(self._status, self.faults.flags if self.faults is not None else ())

    @property
    def changed_params(self) -> dict[str, float]:
        """Parameters set away from their initial values."""
        return dict(self._params.changed)

    # -- receiving ------------------------------------------------------------------------
    def handle_frame(self, msg: can.Message) -> bool:
        """Check one received frame; True when it is a command to apply now.

        Realtime: every valid command (the newest wins). Lockstep: only a valid command whose
        ``fb_counter`` answers the ``POS_FB`` just sent.
        """
        self.rx_frames += 1
        if msg.arbitration_id not in self._accepted:
            self.frames_ignored += 1
            return False
        r = self.gate.decode(msg)
        if r.name == "VALVE_CMD":
            if not self.gate.command(r):
                return False
            s = r.signals
            fb = int(s["fb_counter"])
            if self.lockstep and fb != self.publisher.expected_fb:
                self.commands_stale += 1
                return False
            self.commands_ok += 1
            mode = s["valve_mode"]
            if not s["enable"] or mode == ValveMode.FAILSAFE:
                self.held = FAILSAFE_COMMAND
            elif mode == ValveMode.HOLD:
                self.held = NULL_COMMAND
            else:
                self.held = float(s["command"])
            sent = self.publisher.pos_tick[fb]
            if not self.lockstep:
                self._note_arrival(msg, fb, sent)
            if sent >= 0:
                self.command_age_ticks = self.k - sent
                if self.command_age_ticks > self.max_command_age_ticks:
                    self.max_command_age_ticks = self.command_age_ticks
            return True
        if r.name == "SECOC_SYNC":
            self.gate.sync(r, self._idle(self._now))
            if r.ok and self.signer is not None:  # the controller's session: the challenge
                self.signer.challenge(int(r.signals["sync_fv_high"]))
        elif r.name == "CTRL_STATUS" and r.status is Status.OK:
            self.controller_state = int(r.signals["state"])
        elif r.name == "CTRL_STATUS":
            self.ctrl_status_rejected += 1
        else:
            self.frames_ignored += 1  # an accepted ID that does not decode (e.g. 29-bit)
        return False

    def _note_arrival(self, msg: can.Message, fb: int, sent: int) -> None:
        """Real time: when the command arrived (its receive timestamp on this clock, not
        before its sample nor after now), and its latency from the sample it answers."""
        now = self._now
        t = msg.timestamp - self._frame_offset if msg.timestamp > 0.0 else now
        t_sample = self.publisher.pos_time[fb]
        if sent >= 0 and t < t_sample:
            t = t_sample
        if t > now:
            t = now
        self._arrival = t
        if sent >= 0:
            self.arrival_latencies.append(t - t_sample)
            # on-arrival it acts when it arrives (within the tick being integrated); next
            # cycle at this tick
            self.applied_latencies.append((t if self.on_arrival else now) - t_sample)

    # -- sending --------------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        if self.faults is not None:
            self.faults.send(msg)
        else:
            self.transmit(msg)

    def transmit(self, msg: can.Message) -> None:
        """Put one frame on the bus, past the fault injector (its way out: ``FaultPort``)."""
        try:
            self.bus.send(msg)
        except can.CanError:
            self.tx_errors += 1  # a full TX queue: the frame is lost, as on a real bus
        else:
            self.tx_frames += 1

    def _send_tick(self, fb: tuple[float, float, float, float, float],
                   resend: bool = False) -> None:
        """Tick k's frames (``FeedbackPublisher``), the fault injector's first."""
        faults = self.faults
        if faults is not None:
            faults.publish(self.k)
            if self.publisher.status_due(self.k, resend):
                self._params.write(self._status, faults.flags)
        self.publisher.publish(self.k, fb, self._status, self._now, resend)

    # -- the plant ------------------------------------------------------------------------
    def _sample(self) -> tuple[float, float, float, float, float]:
        """Measure sample k into the ring; the feedback to publish (delay_ticks old)."""
        faults = self.faults
        if faults is not None:
            faults.update(self.k)
        with self._lock:
            m = self.plant.measure()
            if self.truth_trace is not None:
                self.truth_trace.append(self.plant.truth().y)
        if not math.isfinite(m[0] + m[1] + m[2] + m[3] + m[4]):  # the physics blew up
            y, p1, p2, ps, pt = m
            check_finite(self.k, self.sim_time, y=y, p1=p1, p2=p2, ps=ps, pt=pt)
        self._ring.append(m)
        fb = self._ring[0]
        self.feedback = fb if faults is None else faults.feedback(fb)
        return self.feedback

    def _advance(self, u: float) -> None:
        """One tick of the plant: u held (real time), or acting ``latency_s`` after the sample
        (lockstep; ``sim_bus.latency``, as offline)."""
        with self._lock:
            if self.lockstep:
                self._delay.step(self.plant, u)
                u = self._delay.acting
            else:
                self.plant.step(u, self.dt)
        self.command = u
        self.k += 1

    def _advance_on_arrival(self, u: float) -> None:
        """On-arrival: the tick from the published sample, u acting from its start, each
        command drained since from its arrival on (clamped into the tick)."""
        dt = self.dt
        t0 = self._t_sample
        done = 0.0
        plant = self.plant
        with self._lock:
            t_plant = plant.t
            for t_arrival, new in self._arrivals:
                at = t_arrival - t0
                if at >= dt:
                    at = dt
                if at > done:
                    plant.step(u, at - done)
                    done = at
                u = new
            if done < dt:
                plant.step(u, dt - done)
            plant.t = t_plant + dt
        self._arrivals.clear()
        self._pending = 0
        self.command = u
        self.k += 1

    def _idle(self, now: float) -> bool:
        """No valid command for ``valve_watchdog_s`` at ``now`` (or none yet): valve at 0 V."""
        last = self._last_command_at
        return last is None or now - last >= self.valve_watchdog_s - 1e-9

    # -- one tick ---------------------------------------------------------------------------
    def realtime_tick(self, now: float, limit: int | None = None) -> None:
        """One real-time tick at clock time ``now`` [s]: receive, watchdog, publish, step;
        after a stall, first the missed ticks (never past tick ``limit`` - 1)."""
        self._now = now
        late = self._catch_up(now, limit)
        if self.on_arrival:
            self._on_arrival_tick(now, limit, late)
            return
        for _, held in late:  # drained in the catch-up, arrived in the tick ending now
            self.held = held
            self._last_command_at = now
        for msg in drain(self.bus, self._own):
            if self.handle_frame(msg):
                self._last_command_at = now
        u = self._valve_command(now)
        self._send_tick(self._sample())
        self._advance(u)

    def _on_arrival_tick(self, now: float, limit: int | None,
                         late: list[tuple[float, float]]) -> None:
        """On-arrival: integrate the tick just ended with each command from its arrival (the
        watchdog as at ``now`` before them), then publish the new sample. ``late``: the
        commands the catch-up drained that arrived in this tick, (arrival, command)."""
        u = self._valve_command(now)
        for arrival, held in late:
            self.held = held
            self._last_command_at = now
            self._arrivals.append((arrival, held))
        for msg in drain(self.bus, self._own):
            if self.handle_frame(msg):
                self._last_command_at = now
                self._arrivals.append((self._arrival, self.held))
        if self._pending:
            self._advance_on_arrival(u)
            if limit is not None and self.k >= limit:
                return
        else:
            self._arrivals.clear()  # before the first sample: they act from it on (held)
        self._t_sample = now
        self._send_tick(self._sample())
        self._pending = 1

    def _valve_command(self, now: float) -> float:
        """The command acting at ``now``: the held one, 0 V once the watchdog has run out."""
        if self._idle(now):
            if not self.watchdog_tripped:
                self.watchdog_trips += 1
                self.watchdog_tripped = True
            return 0.0
        self.watchdog_tripped = False
        return self.held

    # -- running --------------------------------------------------------------------------
    @property
    def crashed(self) -> bool:
        """True once a ``stop`` fault has made the node go silent (``run`` returns "crashed")."""
        return self.faults is not None and self.faults.crashed

    def stop(self) -> None:
        """Ask ``run`` to return at the next tick (thread-safe)."""
        self._stop.set()

    def run(self, duration_s: float | None = None, max_ticks: int | None = None,
            stop_event: threading.Event | None = None) -> str:
        """Run until ``duration_s`` of simulated time or ``max_ticks``, ``stop()``,
        ``stop_event`` or Ctrl-C; returns why: "done", "stopped", "interrupted", "crashed"
        (an injected ``stop`` fault) or "diverged" (the plant's state is no longer finite:
        ``diverged`` holds the ``PlantDiverged``; nothing of that tick was sent)."""
        limit = max_ticks
        if duration_s is not None:
            n = round(duration_s / self.dt)
            limit = n if limit is None else min(limit, n)
        events = [self._stop] if stop_event is None else [self._stop, stop_event]

        def stopped() -> bool:
            return any(e.is_set() for e in events)

        try:
            if self.lockstep:
                while (limit is None or self.k < limit) and not stopped():
                    if not self.lockstep_tick(stopped):
                        break
                    if self.crashed:
                        break
            else:
                rate = FixedRate(self.dt, clock=self._clock, sleep=self._sleep,
                                 spin_s=self._spin_s)
                clock = self._clock
                while (limit is None or self.k < limit) and not stopped():
                    rate.wait()
                    self.realtime_tick(clock(), limit)
                    self.overruns = rate.overruns
                    self.max_lateness = rate.max_lateness
                    if self.crashed:
                        break
        except KeyboardInterrupt:
            return "interrupted"
        except PlantDiverged as exc:
            self.diverged = exc
            return "diverged"
        if self.crashed:
            return "crashed"
        return "stopped" if stopped() else "done"
