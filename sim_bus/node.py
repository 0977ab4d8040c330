"""The simulator CAN node: the plant standing in for the valve and the sensors, on the bus.

The plant stays pure; this module adds the clock, the bus and the codec (``dbc/codec.py`` builds
and parses every frame). Two modes, the protocol of ``docs/architecture.md`` ("The bench on the
bus"):

- ``realtime``: its own ``FixedRate(dt)`` clock. Each tick: drain the bus without blocking and
  keep the newest valid ``VALVE_CMD``; publish the feedback of the current sample (``POS_FB``,
  ``PRES_FB`` every tick, ``PRES_TANK_FB`` and ``SIM_STATUS`` at their DBC cycle times); step the
  plant one tick with the command held (ZOH). No valid command for ``valve_watchdog_s`` drives
  the valve to 0 V, as a real valve amplifier does. Physics does not wait for a late process:
  when a tick comes n > 1 periods after the last (the node, or ``rac demo``'s shared loop,
  stalled), the plant first integrates the n - 1 missed ticks with the command that was
  acting (the watchdog applied at each), and those ticks' frames are not sent, as from a
  sensor node that stalled; never past the run's last tick.
- ``lockstep``: per tick k send ``SIM_STATUS`` (``sim_time = k*dt``) on its DBC cycle, the
  tank frame on its decimation, then ``POS_FB`` and ``PRES_FB``; wait for a valid ``VALVE_CMD``
  whose ``fb_counter`` is the alive counter of the ``POS_FB`` just sent (others are stale:
  ignored and counted); re-send tick k (same values, new alive counters, so a new expected
  ``fb_counter``), always with its ``SIM_STATUS`` first, every ``resend_s`` without an answer;
  then apply, step, k += 1. A feedback pair without a ``SIM_STATUS`` before it is the tick
  after the last one; with one it is the tick of its ``sim_time``, so the controller answers a
  re-send of a tick it has already stepped without stepping again. (``SIM_STATUS`` went from
  every tick to its cycle plus re-sends: over udp_multicast each frame is a datagram that
  every node receives, and one fewer per tick was a fifth of the receive work.)

Per tick the feedback is ``measure()`` of the sample k, taken before the step (as the offline
loop does), delayed by ``round(sensor_delay_s/dt)`` ticks through a ring buffer (the first
sample is repeated until the ring has filled). Commands are accepted only from the frame IDs
the DBC has the CONTROLLER send to the SIMULATOR, and only with status ``OK`` from the codec's
``Receiver`` (CRC, counter, length, range); the node's own IDs (udp_multicast echoes) are
dropped. ``enable = 0`` and ``mode`` FAILSAFE put the spool to its fail-safe position, HOLD to
null: both 0 V here (the plant's valve has no fail-safe offset).

VALVE_CMD source rule (one controller, one alive-counter stream): a command is accepted only if
its counter continues the last *accepted* command (delta 1..E2EMaxDeltaCounter), so a second
sender on the same ID (``sim_bus.faults`` "rogue") is rejected as COUNTER_REPEAT/JUMP while the
controller's frames keep acting. After a real loss the node resynchronises on a new stream only
when the codec's Receiver sees it continue itself (status OK) after ``RESYNC_AFTER`` counter
rejections in a row. Limit: a second stream running 1..max-delta counts just ahead of the
controller's, or one sending while the controller is silent, cannot be told apart by counters.

SecOC (a codec with a key, ``[secoc]`` in the config; docs/can.md "Source authentication")
closes that gap: the codec's Receiver passes a VALVE_CMD only when its MAC verifies with the
freshness value rebuilt from the last authenticated one (else ``AUTH_ERROR``, counted in
``rejected_*`` like every rejection; ``NO_FRESHNESS`` before any sync). A verified SECOC_SYNC
is adopted as the sender's new session only at start (no session yet) or while idle (no valid
command for ``valve_watchdog_s``: the valve is already at 0 V), and only above the last
authenticated freshness value; periodic syncs of the running session change nothing.

``faults``: an optional ``sim_bus.faults.FaultInjector`` between the node and its bus.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Literal

import can

from canbus.rate import FixedRate
from canbus.receive import drain, recv_foreign
from canbus.spin import lockstep_spin
from dbc.codec import Codec
from dbc.enums import PlantModel, SensorStatus, SimMode, Status, ValveMode
from dbc.receiver import Decoded
from sim_bus.faults import FaultInjector
from sim_bus.plant import Plant

Mode = Literal["realtime", "lockstep"]
MODES: tuple[Mode, ...] = ("realtime", "lockstep")
NODE = "SIMULATOR"
CONTROLLER = "CONTROLLER"
NULL_COMMAND = 0.0  # HOLD: spool to null [V]
FAILSAFE_COMMAND = 0.0  # enable = 0 or FAILSAFE: the fail-safe spool position [V]
POLL_S = 0.05  # lockstep: longest blocking receive, so a stop request is seen this fast [s]
RESYNC_AFTER = 2  # VALVE_CMD counter rejections in a row before a new stream may take over

#: Which SIM_STATUS fault flag a changed parameter raises (exact names, or prefixes ending
#: in "." or "_").
FAULT_FLAGS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("fault_supply", ("supply_pressure", "supply_line.")),
    ("fault_beta", ("beta",)),
    ("fault_friction", ("b", "friction.")),
    ("fault_block", ("block.",)),
    ("fault_pos_sensor", ("sensors.position_",)),
    ("fault_pres_sensor", ("sensors.pressure_",)),
    ("fault_valve", ("valve.", "eta")),
    ("fault_bus", ()),
)


_COUNTER_CHECKED = frozenset({Status.OK, Status.COUNTER_REPEAT, Status.COUNTER_JUMP})


def fault_flag(name: str) -> str | None:
    """The SIM_STATUS fault flag a change of parameter ``name`` raises, or None."""
    for flag, patterns in FAULT_FLAGS:
        for p in patterns:
            if name == p or (p[-1] in "._" and name.startswith(p)):
                return flag
    return None


class SimNode:
    """The plant on the bus; ``run()`` it, or drive ``realtime_tick`` / ``lockstep_tick``.

    clock() -> s and sleep(s) drive the real-time ticker, the watchdog, the lockstep re-send
    deadline and the frame rates; spin_s is the ticker's final busy-wait (``bench.rate``). For
    realtime tests inject ``bench.rate.VirtualClock`` with ``spin_s=0`` (a virtual clock does
    not move while spinning). The lockstep wait for the command busy-polls the bus for up to
    ``lockstep_spin_s`` while that pays, and only in a process pinned to a CPU
    (``bench.bus.lockstep_spin``; 0, the default, never: a controller thread in the same
    process needs the GIL to answer), then blocks in ``bus.recv``, at most ``POLL_S`` at a
    time.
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
        self._status_every = max(1, round(status.cycle_time / dt))
        self._tank_every = max(1, round(codec.frame("PRES_TANK_FB").cycle_time / dt))
        self._pos_range = codec.frame("POS_FB").clamps
        self._pres_range = codec.frame("PRES_FB").clamps
        self._tank_range = codec.frame("PRES_TANK_FB").clamps
        kind = getattr(plant, "KIND", "full")
        self._status = {
            "mode": SimMode.RUNNING,
            "plant_model": plant_model if plant_model is not None else (
                PlantModel.CONTROL_MODEL if kind == "control" else PlantModel.FULL_MODEL),
            **{flag: 0 for flag, _ in FAULT_FLAGS},
            "sim_time": 0.0,
        }
        self._rx = codec.receiver()
        self._ring: deque[tuple[float, float, float, float, float]] = deque(
            maxlen=self.delay_ticks + 1)
        self._lock = threading.Lock()  # plant access: the loop vs set_param from other threads
        self._stop = threading.Event()
        params = getattr(plant, "params", None)
        self._initial_params = params
        self._changed: dict[str, float] = {}
        self._param_flags: set[str | None] = set()
        valve = codec.frame("VALVE_CMD")
        self._valve_id = valve.frame_id
        self._cmd_max_delta = valve.max_delta
        self._cmd_limits = valve.limits
        self._cmd_counter = -1  # alive counter of the last accepted VALVE_CMD (-1: none yet)
        self._cmd_rejected_in_row = 0
        self.secured = self._rx.secured

        self.k = 0  # ticks stepped; the sample being published is k
        self.command = 0.0  # valve command applied over the last step [V]
        self.held = 0.0  # valve voltage of the newest valid command (mode/enable applied) [V]
        self.feedback: tuple[float, float, float, float, float] = (0.0,) * 5  # last published
        self.expected_fb = -1  # lockstep: fb_counter the next command must carry
        self.controller_state: int | None = None  # from CTRL_STATUS
        self._last_command_at: float | None = None
        self._now = 0.0  # clock time of the tick (or lockstep wait) handling frames
        self._grid: tuple[float, int] | None = None  # real time: (clock time, k) of tick k
        self.ticks_caught_up = 0  # real time: plant ticks integrated after a stall, unsent
        self.watchdog_tripped = True  # no command yet: valve at 0 V (not counted as a trip)
        self._pos_tick = [-1] * 16  # tick at which the POS_FB with each alive counter went out
        self.command_age_ticks = -1  # ticks from that POS_FB to its command (realtime latency)
        self.max_command_age_ticks = -1

        self.commands_ok = 0
        self.commands_rejected: dict[Status, int] = {}
        self.commands_stale = 0  # lockstep: valid, but fb_counter of an older POS_FB
        self.ctrl_status_rejected = 0
        self.syncs_adopted = 0  # SecOC: verified SECOC_SYNC taken as a new session
        self.syncs_refused = 0  # verified, idle, but not above the last freshness (a replay)
        self.syncs_rejected = 0  # SECOC_SYNC failing CRC, counter or MAC
        self.frames_ignored = 0  # foreign frames not for us: telemetry, unknown or rogue IDs
        self.watchdog_trips = 0
        self.overruns = 0
        self.max_lateness = 0.0  # realtime: worst tick wake-up after its deadline [s]
        self.resends = 0
        self.tx_frames = 0
        self.rx_frames = 0
        self.tx_errors = 0
        self._rate_snapshot = (clock(), 0, 0)
        self._rates = (0.0, 0.0)
        self.faults = faults
        if faults is not None:
            faults.bind(self)

    # -- counters and status -----------------------------------------------------------------
    @property
    def ticks(self) -> int:
        """Ticks stepped so far."""
        return self.k

    @property
    def sim_time(self) -> float:
        """Simulated time of the sample being published [s]."""
        return self.k * self.dt

    @property
    def commands_rejected_total(self) -> int:
        return sum(self.commands_rejected.values())

    def frame_rates(self) -> tuple[float, float]:
        """(tx, rx) frames per second since the previous call (clock time)."""
        now = self._clock()
        t0, tx0, rx0 = self._rate_snapshot
        if now - t0 > 0.0:
            self._rates = ((self.tx_frames - tx0) / (now - t0), (self.rx_frames - rx0) / (now - t0))
            self._rate_snapshot = (now, self.tx_frames, self.rx_frames)
        return self._rates

    def stats(self) -> dict[str, int | float]:
        """Every counter as a number (rejections by status as ``rejected_<STATUS>``)."""
        tx, rx = self._rates
        out: dict[str, int | float] = {
            "ticks": self.k, "sim_time": self.sim_time, "commands_ok": self.commands_ok,
            "commands_rejected": self.commands_rejected_total,
            "commands_stale": self.commands_stale, "frames_ignored": self.frames_ignored,
            "ctrl_status_rejected": self.ctrl_status_rejected,
            "syncs_adopted": self.syncs_adopted, "syncs_refused": self.syncs_refused,
            "syncs_rejected": self.syncs_rejected,
            "watchdog_trips": self.watchdog_trips, "overruns": self.overruns,
            "ticks_caught_up": self.ticks_caught_up,
            "max_lateness": self.max_lateness, "resends": self.resends,
            "tx_frames": self.tx_frames, "rx_frames": self.rx_frames, "tx_errors": self.tx_errors,
            "tx_rate_hz": tx, "rx_rate_hz": rx, "command_age_ticks": self.command_age_ticks,
            "max_command_age_ticks": self.max_command_age_ticks,
            "spin_hits": self.lockstep_spin.hits, "spin_misses": self.lockstep_spin.misses,
        }
        for status, n in sorted(self.commands_rejected.items()):
            out[f"rejected_{status.name}"] = n
        if self.faults is not None:
            out.update(self.faults.stats())
        return out

    def status_line(self) -> str:
        """One line: time, position, p1/p2, command, frame rates, problem counters."""
        y, p1, p2, _, _ = self.feedback
        tx, rx = self.frame_rates()
        return (
            f"t {self.sim_time:9.3f} s  y {y * 1e3:+8.3f} mm  p1 {p1 * 1e-5:6.2f} "
            f"p2 {p2 * 1e-5:6.2f} bar  u {self.command:+7.3f} V  tx {tx:5.0f} Hz  "
            f"rx {rx:5.0f} Hz  rej {self.commands_rejected_total}  wd {self.watchdog_trips}  "
            f"ovr {self.overruns}  resend {self.resends}"
            + (f"  auth {self.commands_rejected.get(Status.AUTH_ERROR, 0)}"
               f"/{self.syncs_rejected}" if self.secured else "")
            + (f"  faults {','.join(self.faults.active()) or '-'}" if self.faults else "")
        )

    # -- runtime parameter changes ------------------------------------------------------------
    def set_param(self, name: str, value: float) -> None:
        """Change one plant parameter from the next step on (``Plant.set_param``; thread-safe).

        Raises the plant's ParamError for an unknown or unused name or a bad value. A value
        other than the initial one raises the matching SIM_STATUS fault flag (``fault_flag``).
        """
        with self._lock:
            self.plant.set_param(name, value)
        initial = None
        if self._initial_params is not None:
            initial = self._initial_params.get(name)
        if initial is not None and value == initial:
            self._changed.pop(name, None)
        else:
            self._changed[name] = value
        self._param_flags = flags = {fault_flag(n) for n in self._changed}
        extra = self.faults.flags if self.faults is not None else frozenset()
        for flag, _ in FAULT_FLAGS:
            self._status[flag] = int(flag in flags or flag in extra)

    @property
    def changed_params(self) -> dict[str, float]:
        """Parameters set away from their initial values."""
        return dict(self._changed)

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
        r = self._rx.decode(msg)
        if r.name == "VALVE_CMD":
            status = self._command_status(r)
            if status is not Status.OK:
                self.commands_rejected[status] = self.commands_rejected.get(status, 0) + 1
                return False
            s = r.signals
            fb = int(s["fb_counter"])
            if self.lockstep and fb != self.expected_fb:
                self.commands_stale += 1
                return False
            self.commands_ok += 1
            mode = s["mode"]
            if not s["enable"] or mode == ValveMode.FAILSAFE:
                self.held = FAILSAFE_COMMAND
            elif mode == ValveMode.HOLD:
                self.held = NULL_COMMAND
            else:
                self.held = float(s["command"])
            sent = self._pos_tick[fb]
            if sent >= 0:
                self.command_age_ticks = self.k - sent
                if self.command_age_ticks > self.max_command_age_ticks:
                    self.max_command_age_ticks = self.command_age_ticks
            return True
        if r.name == "SECOC_SYNC":
            self._sync(r)
        elif r.name == "CTRL_STATUS" and r.status is Status.OK:
            self.controller_state = int(r.signals["state"])
        elif r.name == "CTRL_STATUS":
            self.ctrl_status_rejected += 1
        else:
            self.frames_ignored += 1  # an accepted ID that does not decode (e.g. 29-bit)
        return False

    def _sync(self, r: Decoded) -> None:
        """A SECOC_SYNC: adopt it as a new session at start or while idle (module docstring)."""
        if not self.secured:
            return
        if r.status is not Status.OK:
            self.syncs_rejected += 1
            return
        if self._rx.fv is not None and not self._idle(self._now):
            return  # the running session's periodic sync, or another sender's: ignored
        if self._rx.adopt(int(r.signals["fv_high"])):
            self.syncs_adopted += 1
            self._cmd_counter = -1  # the new session's first command starts the stream
            self._cmd_rejected_in_row = 0
        else:
            self.syncs_refused += 1

    def _command_status(self, r: Decoded) -> Status:
        """The source rule on a decoded VALVE_CMD (module docstring); OK to use it."""
        status = r.status
        if status not in _COUNTER_CHECKED:
            return status  # CRC, length, range or finiteness: the codec's verdict
        last = self._cmd_counter
        if last >= 0:
            delta = (r.counter - last) % 16
            if not 1 <= delta <= self._cmd_max_delta:
                if status is not Status.OK or self._cmd_rejected_in_row < RESYNC_AFTER:
                    self._cmd_rejected_in_row += 1
                    return Status.COUNTER_REPEAT if delta == 0 else Status.COUNTER_JUMP
            elif status is not Status.OK:  # continues our stream after a foreign frame
                for key, lo, hi in self._cmd_limits:  # the codec skipped its range check
                    if not lo <= r.signals[key] <= hi:
                        return Status.OUT_OF_RANGE
        self._cmd_counter = r.counter
        self._cmd_rejected_in_row = 0
        return Status.OK

    # -- sending --------------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        if self.faults is not None:
            self.faults.send(msg)
        else:
            self._transmit(msg)

    def _transmit(self, msg: can.Message) -> None:
        """Put one frame on the bus (the fault injector's way out too)."""
        try:
            self.bus.send(msg)
        except can.CanError:
            self.tx_errors += 1  # a full TX queue: the frame is lost, as on a real bus
        else:
            self.tx_frames += 1

    def _encode(self, name: str, signals: dict[str, float | int],
                limits: tuple[tuple[str, float, float], ...]) -> can.Message:
        """Encode a feedback frame; values outside the DBC range clamp with OUT_OF_RANGE."""
        for key, lo, hi in limits:
            if not lo <= signals[key] <= hi:
                signals["status"] = SensorStatus.OUT_OF_RANGE
                return self.codec.encode(name, signals, saturate=True)
        return self.codec.encode(name, signals)

    def _send_tick(self, fb: tuple[float, float, float, float, float],
                   resend: bool = False) -> None:
        """Tick k's frames: SIM_STATUS (also on a re-send) and the tank on their decimation,
        POS_FB, PRES_FB."""
        k = self.k
        y, p1, p2, ps, pt = fb
        faults = self.faults
        if faults is not None:
            faults.publish(k)
        if resend or k % self._status_every == 0:
            if faults is not None:
                for flag, _ in FAULT_FLAGS:
                    self._status[flag] = int(flag in self._param_flags or flag in faults.flags)
            self._status["sim_time"] = k * self.dt
            self._send(self.codec.encode("SIM_STATUS", self._status, saturate=True))
        if k % self._tank_every == 0:
            self._send(self._encode("PRES_TANK_FB", {"status": SensorStatus.OK, "pt": pt},
                                    self._tank_range))
        counter = self.codec.next_counter("POS_FB")
        self._send(self._encode("POS_FB", {"status": SensorStatus.OK, "position": y},
                                self._pos_range))
        self._pos_tick[counter] = k
        self.expected_fb = counter
        self._send(self._encode("PRES_FB", {"status": SensorStatus.OK, "p1": p1, "p2": p2,
                                            "ps": ps}, self._pres_range))

    # -- the plant ------------------------------------------------------------------------
    def _sample(self) -> tuple[float, float, float, float, float]:
        """Measure sample k into the ring; the feedback to publish (delay_ticks old)."""
        faults = self.faults
        if faults is not None:
            faults.update(self.k)
        with self._lock:
            m = self.plant.measure()
        self._ring.append(m)
        fb = self._ring[0]
        self.feedback = fb if faults is None else faults.feedback(fb)
        return self.feedback

    def _advance(self, u: float) -> None:
        with self._lock:
            self.plant.step(u, self.dt)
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
        self._catch_up(now, limit)
        self._now = now
        for msg in drain(self.bus, self._own):
            if self.handle_frame(msg):
                self._last_command_at = now
        u = self._valve_command(now)
        self._send_tick(self._sample())
        self._advance(u)

    def _catch_up(self, now: float, limit: int | None) -> None:
        """Integrate the ticks missed since the last one (the plant keeps time with the
        clock) with the command acting at each; unsent: the node was not there to send.

        Missed ticks are counted on a fixed grid of tick instants (from the first tick, as
        ``FixedRate`` counts them), not by rounding each gap: a tick that wakes late after a
        skipped one would otherwise count twice. A tick before its grid instant re-anchors it.
        """
        grid = self._grid
        if grid is None or now < grid[0] + (self.k - grid[1]) * self.dt:
            self._grid = (now, self.k)
            return
        missed = grid[1] + int((now - grid[0]) / self.dt + 1e-6) - self.k
        if limit is not None:
            missed = min(missed, limit - 1 - self.k)
        for j in range(missed, 0, -1):
            if self.faults is not None:
                self.faults.update(self.k)  # plant faults switch on their own tick
            self._advance(self._valve_command(now - j * self.dt))
            self.ticks_caught_up += 1

    def _valve_command(self, now: float) -> float:
        """The command acting at ``now``: the held one, 0 V once the watchdog has run out."""
        if self._idle(now):
            if not self.watchdog_tripped:
                self.watchdog_trips += 1
                self.watchdog_tripped = True
            return 0.0
        self.watchdog_tripped = False
        return self.held

    def lockstep_tick(self, stop: Callable[[], bool] | None = None) -> bool:
        """One lockstep tick: publish, wait for the matching command (re-sending), step.

        Returns False, without stepping, when ``stop()`` turns true while waiting.
        """
        fb = self._sample()
        self._send_tick(fb)
        if self.crashed:
            return False
        clock = self._clock
        spin = self.lockstep_spin
        deadline = clock() + self.resend_s
        while True:
            if (stop is not None and stop()) or self.crashed:
                return False
            remaining = deadline - clock()
            if remaining <= 0.0:
                self.resends += 1
                self._send_tick(fb, resend=True)  # same values, new counters
                deadline = clock() + self.resend_s
                continue
            msg = recv_foreign(self.bus, self._own, min(remaining, POLL_S), spin)
            self._now = clock()
            if msg is not None and self.handle_frame(msg):
                self._last_command_at = self._now
                break
        self._advance(self.held)
        return True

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
        ``stop_event`` or Ctrl-C; returns why: "done", "stopped", "interrupted" or "crashed"
        (an injected ``stop`` fault)."""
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
        if self.crashed:
            return "crashed"
        return "stopped" if stopped() else "done"
