"""The real-time loop's timing (not a test): tick cost, lateness, CAN round trip, lockstep speed.

    .venv/bin/python benchmarks/bench_loop.py tick               # full tick cost, virtual bus
    .venv/bin/python benchmarks/bench_loop.py roundtrip          # CAN round trip, virtual
    .venv/bin/python benchmarks/bench_loop.py lateness [--seconds 60]   # rac run + rac sim
    .venv/bin/python benchmarks/bench_loop.py lockstep [--seconds 10]   # over udp_multicast,
                                                  # and the transport's floor (python-can alone)
        [--no-pin] [--spin S]   # lockstep: unpinned; [loop] lockstep_spin_s (default: config)

`lateness` and `lockstep` run `rac sim` and `rac run` as separate processes over
udp_multicast inside a private network namespace (``unshare -rn``), and `lateness` also
in one process over `virtual` (what `rac demo` does). Percentiles come from the run's log.
`lockstep` pins the simulator to CPU 1 and the controller to CPU 0 (`--cpu`) when this
process may use both, and times the floor twice: blocking receives, and spinning ones.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING

import can
from common import fmt, machine, percentiles

if TYPE_CHECKING:
    from bench.config import BenchConfig

REPO = Path(__file__).resolve().parents[1]
NETNS = ("ip link set lo up && ip link set lo multicast on && "
         "ip route add 224.0.0.0/4 dev lo && exec \"$@\"")


class _MemoryBus(can.BusABC):
    """A bus of two deques: what the tick costs without any backend's send and receive."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(channel="memory", **kwargs)
        self.rx: deque[can.Message] = deque()
        self.tx: deque[can.Message] = deque()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.tx.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.rx.popleft() if self.rx else None), False


class _Sensors:
    """The feedback frames of each tick, signed as the simulator signs them when ``auth``
    (``[secoc] feedback``: the controller's SECOC_SYNC it heard is the session it signs for)."""

    def __init__(self, cfg: BenchConfig, auth: bool) -> None:
        from dbc.codec import Codec
        from dbc.feedback_auth import FeedbackSigner

        key = cfg.secoc.key_bytes
        self.codec = Codec.load(secoc_key=key)
        self.signer = FeedbackSigner(key, self.codec) if auth and key is not None else None
        self._syncs = self.codec.receiver()

    def heard(self, sent: can.Message) -> None:
        """A frame the controller sent: its SECOC_SYNC starts the session signed for."""
        r = self._syncs.decode(sent)
        if self.signer is not None and r.name == "SECOC_SYNC" and r.ok:
            self.signer.challenge(int(r.signals["sync_fv_high"]))

    def frames(self, k: int) -> list[can.Message]:
        """Tick k's PRES_FB and POS_FB (and SENSOR_FV when due), in the simulator's order."""
        from dbc.enums import SensorStatus

        codec, signer = self.codec, self.signer
        y = 0.01 * math.sin(10e-3 * k)
        pres = codec.encode_pressures(36e5, 34e5, 70e5)
        if signer is None:
            return [pres, codec.encode_position(y)]
        frames = [signer.announce()] if signer.announce_due else []
        return [*frames, pres, signer.sign(lambda v: codec.encode("POS_FB", v),
                                           {"pos_status": SensorStatus.OK, "position": y}, pres)]


def bench_tick(n: int = 5000, backend: str = "virtual", auth: bool = True) -> list[float]:
    """drain + decode + validate + estimate + control + encode + send, per tick [us].

    ``auth``: the feedback signed as the simulator signs it and verified by the loop
    (``[secoc] feedback``, docs/safety.md); False: taken unauthenticated.
    """
    from bench.loop import ControllerNode, LoopOptions
    from canbus.factory import open_bus

    cfg = tick_config(auth)
    if backend == "virtual":
        bus_cfg = {"interface": "virtual", "channel": "bench-tick"}
        sensor, ctl = open_bus(bus_cfg), open_bus(bus_cfg)
        feed, take = sensor.send, lambda: sensor.recv(0)
    else:  # the frames are handed over in memory: only our code is timed
        sensor = ctl = _MemoryBus()
        feed, take = sensor.rx.append, lambda: sensor.tx.popleft() if sensor.tx else None
    sensors = _Sensors(cfg, auth)
    with tempfile.TemporaryDirectory() as d:
        node = ControllerNode(ctl, cfg, LoopOptions(duration_s=n / 1000 + 1), d)
        if sensors.signer is not None:  # the session the sensor signs for, as at a run's start
            node._sync()
        us = []
        clock = time.perf_counter_ns
        for k in range(n):
            while (sent := take()) is not None:  # what the controller sent: its session
                sensors.heard(sent)
            for msg in sensors.frames(k):
                msg.timestamp = time.time()
                feed(msg)
            t0 = clock()
            node._drain()
            node._tick(k, 0.0)
            us.append((clock() - t0) / 1e3)
        if sensors.signer is not None and node.intake.auth_errors:
            raise RuntimeError(f"{node.intake.auth_errors} feedback frames did not verify")
        node.writer.close(csv=False)
    sensor.shutdown()
    ctl.shutdown()
    return us


def tick_config(auth: bool) -> BenchConfig:
    """The default config, its feedback authenticated or not (``[secoc] feedback``)."""
    import dataclasses

    from bench.config import load_config

    cfg = load_config()
    return dataclasses.replace(cfg, secoc=dataclasses.replace(cfg.secoc, feedback=auth))


def report_tick(n: int = 5000) -> None:
    """The tick on the `virtual` bus, and without a bus backend (memory deques); without a
    backend also with the feedback unauthenticated (``[secoc] feedback = false``), run
    alternately, so the difference is the cost of the feedback check."""
    virtual = percentiles(bench_tick(n, "virtual"))
    memory_us = bench_tick(n, "memory")
    memory = percentiles(memory_us)
    print(f"full tick, virtual bus [us]:          {fmt(virtual)}")
    print(f"full tick, no backend (memory) [us]:  {fmt(memory)}")
    share = virtual["median"] - memory["median"]
    print(f"the virtual backend's share of the median: {share:.1f} us")
    from bench.tick_timing import OFFSET  # the ticks that send a CTRL_TIMING_* frame

    # against the ticks at the same place in the 10 ms cycle (no telemetry frame on either)
    timing = [u for k, u in enumerate(memory_us) if (k - OFFSET) % 100 in (0, 1, 2)]
    other = [u for k, u in enumerate(memory_us)
             if (k - OFFSET) % 10 in (0, 1, 2) and (k - OFFSET) % 100 > 2]
    print(f"memory: the ticks sending a CTRL_TIMING_* frame [us]: median "
          f"{percentiles(timing)['median']:.1f}; the others at their place in the 10 ms cycle "
          f"{percentiles(other)['median']:.1f} ({len(timing)} and {len(other)} ticks)")
    signed: list[float] = []
    plain: list[float] = []
    for _ in range(3):
        signed += bench_tick(n, "memory", auth=True)
        plain += bench_tick(n, "memory", auth=False)
    a, b = percentiles(signed), percentiles(plain)
    print(f"no backend, feedback authenticated [us]:   {fmt(a)}")
    print(f"no backend, feedback unauthenticated [us]: {fmt(b)}")
    print(f"the feedback check's share of the median: {a['median'] - b['median']:.1f} us")


def bench_roundtrip(n: int = 5000) -> None:
    """A frame out and its answer back, two threads on the virtual bus."""
    from canbus.factory import open_bus
    from dbc.codec import Codec

    codec = Codec.load()
    cfg = {"interface": "virtual", "channel": "bench-rt"}
    a, b = open_bus(cfg), open_bus(cfg)
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            msg = b.recv(0.1)
            if msg is not None:
                b.send(codec.encode_position(0.0))

    th = threading.Thread(target=echo, daemon=True)
    th.start()
    us = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        a.send(codec.encode_valve_command(0.0))
        a.recv(1.0)
        us.append((time.perf_counter_ns() - t0) / 1e3)
    stop.set()
    th.join()
    a.shutdown()
    b.shutdown()
    print(f"round trip, virtual, incl. encode [us]: {fmt(percentiles(us))}")


def _rac(*args: str) -> str:
    return " ".join(shlex.quote(x) for x in (sys.executable, "-m", "bench.cli.main", *args))


SIM_CPU, CTL_CPU = 1, 0  # pinned runs: the simulator, the controller


def can_pin() -> bool:
    """This process may run on both CPUs the pinned runs use."""
    try:
        return {SIM_CPU, CTL_CPU} <= os.sched_getaffinity(0)
    except AttributeError:  # not Linux
        return False


def _pair(mode: str, seconds: float, out: Path, controller: str = "rac", pin: bool = False,
          config: Path | None = None) -> float:
    """rac sim + rac run over udp_multicast in a namespace; returns wall seconds of rac run.

    ``pin``: `rac sim --cpu SIM_CPU`, `rac run --cpu CTL_CPU`; a pin that did not take is an
    error (their stderr lines say). ``config``: a TOML file both read (``--config``).
    """
    bus = ["--interface", "udp_multicast"]
    if config is not None:
        bus += ["--config", str(config)]
    sim_pin, run_pin = (["--cpu", str(SIM_CPU)], ["--cpu", str(CTL_CPU)]) if pin else ([], [])
    sim = _rac("sim", *bus, "--mode", mode, "--plant", "control", *sim_pin)
    run = _rac("run", *bus, "--mode", mode, "--gains", "control", "--controller", controller,
               "--duration", str(seconds), "--log", str(out / "run"), "--no-report", *run_pin)
    out.mkdir(parents=True, exist_ok=True)
    sim_err, run_err = out / "sim.err", out / "run.err"
    script = (f"{sim} 2>{shlex.quote(str(sim_err))} & S=$!\n"
              f"{run} >/dev/null 2>{shlex.quote(str(run_err))}\nkill -TERM $S; wait $S\n")
    t0 = time.perf_counter()
    subprocess.run(["unshare", "-rn", "sh", "-c", NETNS, "sh", "sh", "-c", script],
                   cwd=REPO, check=True, timeout=seconds * 10 + 60)
    wall = time.perf_counter() - t0
    if pin:
        for name, err, cpu in (("rac sim", sim_err, SIM_CPU), ("rac run", run_err, CTL_CPU)):
            lines = [x for x in err.read_text().splitlines() if "affinity:" in x]
            if not any(f"affinity: ok (CPUs [{cpu}])" in x for x in lines):
                raise SystemExit(f"{name} was not pinned to CPU {cpu}: {lines}")
    return wall


def _late_report(label: str, out: Path) -> None:
    from bench.logfile import read_csv

    log = read_csv(out / "log.csv")
    meta = json.loads((out / "meta.json").read_text())["extra"]
    late = [1e6 * x for x in log["tick_late_s"] if x == x]
    age = [1e6 * x for x in log["fb_age_s"] if x == x]
    print(f"{label}: tick lateness [us]: {fmt(percentiles(late))}; overruns {meta['overruns']} "
          f"of {meta['ticks'] + meta['overruns']} ticks")
    print(f"{label}: feedback age at tick [us]: {fmt(percentiles(age))}")


def bench_lateness(seconds: float) -> None:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "udp"
        _pair("realtime", seconds, out)
        _late_report(f"udp_multicast, 2 processes, {seconds:g} s", out / "run")
        demo = Path(d) / "virtual"
        subprocess.run([sys.executable, "-m", "bench.cli.main", "demo", "--duration",
                        str(seconds), "--out", str(demo)], cwd=REPO, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _late_report(f"virtual, 1 process (rac demo), {seconds:g} s", demo)


def bench_lockstep(seconds: float, pin: bool = True, spin_s: float | None = None) -> None:
    """The lockstep closed loop, pinned when ``pin`` and the machine allows; ``spin_s``
    overrides ``[loop] lockstep_spin_s``. Then the transport floor, blocking and spinning."""
    from bench.config import load_config

    pin = pin and can_pin()
    with tempfile.TemporaryDirectory() as d:
        config = None
        if spin_s is not None:
            config = Path(d) / "spin.toml"
            config.write_text(f"[loop]\nlockstep_spin_s = {spin_s!r}\n", encoding="utf-8")
        spin = load_config(config).loop.lockstep_spin_s
        how = (f"pinned: rac sim on CPU {SIM_CPU}, rac run on CPU {CTL_CPU}" if pin
               else "not pinned")
        print(f"lockstep: {how}; lockstep_spin_s {1e3 * spin:g} ms")
        wall = _pair("lockstep", seconds, Path(d) / "lock", pin=pin, config=config)
        meta = json.loads((Path(d) / "lock" / "run" / "meta.json").read_text())["extra"]
        loop_s = meta["wall_time_s"]
        print(f"lockstep over udp_multicast: {seconds:g} s simulated, loop {loop_s:.2f}"
              f" s wall ({seconds / loop_s:.1f}x real time, {1e3 * loop_s / seconds:.0f} us"
              f" per tick); with process start-up {wall:.2f} s ({seconds / wall:.1f}x)")
    floor_spin = spin if spin > 0.0 else load_config().loop.lockstep_spin_s
    bench_transport_floor(spin_s=0.0, pin=pin)
    bench_transport_floor(spin_s=floor_spin, pin=pin)


PING_ID, PONG_ID = 0x021, 0x010  # a feedback frame's ID and the valve command's


def _ping_pong(role: str, ticks: int, frames_out: int, spin_s: float = 0.0,
               pin: bool = False) -> None:
    """One side of the transport floor: python-can alone, no codec, no plant, no law.

    Receives go through ``recv_foreign`` as the nodes' do (own echoes skipped), spinning up
    to ``spin_s`` first with the nodes' back-off; ``pin`` puts each side on the CPU its node
    gets in ``_pair``.
    """
    from bench.rt import describe, set_affinity
    from canbus.factory import open_bus
    from canbus.receive import recv_foreign
    from canbus.spin import AdaptiveSpin

    if pin:
        step = set_affinity([SIM_CPU if role == "sim" else CTL_CPU])
        if not step.ok:
            raise SystemExit(f"ping-pong {role}: {describe([step])}")
    bus = open_bus({"interface": "udp_multicast"})
    spin = AdaptiveSpin(spin_s)
    out = [can.Message(arbitration_id=PING_ID + i, is_extended_id=False, data=bytes(8))
           for i in range(frames_out)]
    answer = can.Message(arbitration_id=PONG_ID, is_extended_id=False, data=bytes(8))
    try:
        if role == "sim":  # start when the controller is up, then: frames out, wait, repeat
            own = frozenset(m.arbitration_id for m in out)
            while (m := bus.recv(10.0)) is not None and m.arbitration_id != PONG_ID:
                pass
            for _ in range(ticks + 1):
                for m in out:
                    bus.send(m)
                if recv_foreign(bus, own, 2.0, spin) is None:
                    return
        else:
            own = frozenset({PONG_ID})  # its own echo is not a frame in
            time.sleep(0.5)  # the simulator's socket is up
            bus.send(answer)
            t0 = 0.0
            for k in range(ticks):
                for _ in range(frames_out):
                    if recv_foreign(bus, own, 5.0, spin) is None:
                        raise SystemExit("ping-pong: the other side went silent")
                if k == 100:
                    t0 = time.perf_counter()
                bus.send(answer)
            tick = (time.perf_counter() - t0) / (ticks - 100)
            how = f"spinning {1e3 * spin_s:g} ms" if spin_s > 0.0 else "blocking"
            print(f"transport floor, udp_multicast, python-can alone ({frames_out} frames out, "
                  f"1 back, every frame echoed; {how} receives, {'pinned' if pin else 'unpinned'})"
                  f": {1e6 * tick:.1f} us per tick ({1e-3 / tick:.1f}x real time)")
    finally:
        bus.shutdown()


def bench_transport_floor(ticks: int = 5000, frames_out: int = 2, spin_s: float = 0.0,
                          pin: bool = False) -> None:
    """What the lockstep exchange costs with nothing else: the bound on lockstep speed."""
    me = shlex.quote(str(Path(__file__).resolve()))
    py = shlex.quote(sys.executable)
    side = (f"{py} {me} _pingpong --ticks {ticks} --frames {frames_out} --spin {spin_s!r}"
            + (" --pin-side" if pin else ""))
    script = f"{side} --role sim & S=$!\n{side} --role ctl\nwait $S\n"
    subprocess.run(["unshare", "-rn", "sh", "-c", NETNS, "sh", "sh", "-c", script],
                   cwd=REPO, check=True, timeout=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", nargs="?", default="tick",  # `make bench` runs it bare: tick
                    choices=("tick", "roundtrip", "lateness", "lockstep", "all", "_pingpong"))
    ap.add_argument("--seconds", type=float, default=None)
    ap.add_argument("--no-pin", dest="pin", action="store_false",
                    help=f"lockstep: do not pin (default: sim on CPU {SIM_CPU}, controller on "
                    f"CPU {CTL_CPU}, when there are both)")
    ap.add_argument("--spin", type=float, default=None, metavar="S",
                    help="lockstep: [loop] lockstep_spin_s for both processes (default: the "
                    "config's)")
    ap.add_argument("--role", choices=("sim", "ctl"), help=argparse.SUPPRESS)
    ap.add_argument("--ticks", type=int, default=5000, help=argparse.SUPPRESS)
    ap.add_argument("--frames", type=int, default=2, help=argparse.SUPPRESS)
    ap.add_argument("--pin-side", action="store_true", help=argparse.SUPPRESS)  # _pingpong
    args = ap.parse_args()
    if args.what == "_pingpong":  # one side of bench_transport_floor, in its namespace
        _ping_pong(args.role, args.ticks, args.frames, args.spin or 0.0, args.pin_side)
        return
    print(machine())
    if args.what in ("tick", "all"):
        report_tick()
    if args.what in ("roundtrip", "all"):
        bench_roundtrip()
    if args.what in ("lockstep", "all"):
        bench_lockstep(args.seconds or 10.0, pin=args.pin, spin_s=args.spin)
    if args.what in ("lateness", "all"):
        bench_lateness(args.seconds or 60.0)


if __name__ == "__main__":
    main()
