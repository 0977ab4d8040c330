"""Pre-flight checks before `rac run` on the bench PC: interface, bus, frames, real-time rights.

Each check returns a :class:`Check` (PASS, WARN, FAIL or SKIP with one line of detail); none
raises. ``rac check`` prints them and exits non-zero when any FAILs.
"""

from __future__ import annotations

import json
import math
import os
import platform
import resource
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import can

from bench.config import BenchConfig
from bench.errors import ConfigError
from bench.rt import NoGc
from dbc.codec import Codec

PASS, WARN, FAIL, SKIP = "PASS", "WARN", "FAIL", "SKIP"


@dataclass(frozen=True, slots=True)
class Check:
    name: str
    result: str
    detail: str


def socketcan_link(channel: str, bitrate: int) -> list[Check]:
    """Interface up, bit rate and CAN controller state / error counters from `ip -details`."""
    sys_dir = Path("/sys/class/net") / channel
    if not sys_dir.exists():
        return [Check("interface", FAIL, f"{channel} does not exist (ip link add / modprobe?)")]
    out = [Check("interface", PASS, f"{channel} exists")]
    ip = shutil.which("ip")
    if ip is None:
        return [*out, Check("link details", SKIP, "iproute2 'ip' not found")]
    try:
        raw = subprocess.run([ip, "-details", "-statistics", "-json", "link", "show", channel],
                             capture_output=True, text=True, timeout=5, check=True).stdout
        info = json.loads(raw)[0]
    except (subprocess.SubprocessError, ValueError, IndexError, OSError) as exc:
        return [*out, Check("link details", WARN, f"cannot read: {exc}")]
    up = "UP" in info.get("flags", [])
    out.append(Check("link up", PASS if up else FAIL,
                     "up" if up else f"down: ip link set {channel} up"))
    linkinfo = info.get("linkinfo", {})
    kind = linkinfo.get("info_kind", "?")
    data = linkinfo.get("info_data", {})
    if kind == "vcan":
        out.append(Check("bit rate", SKIP, "vcan has no bit rate (development bus)"))
        return out
    rate = data.get("bittiming", {}).get("bitrate")
    if rate is None:
        out.append(Check("bit rate", WARN, "not reported by the driver"))
    else:
        ok = int(rate) == bitrate
        out.append(Check("bit rate", PASS if ok else FAIL, f"{rate} bit/s" + (
            "" if ok else f", expected {bitrate}: ip link set {channel} type can bitrate "
            f"{bitrate}")))
    state = data.get("state")
    if state is not None:
        out.append(Check("controller state", PASS if state == "ERROR-ACTIVE" else WARN, state))
    berr = data.get("berr_counter")
    if berr:
        tx, rx = berr.get("tx", 0), berr.get("rx", 0)
        out.append(Check("error counters", PASS if max(tx, rx) < 96 else WARN,
                         f"tx {tx}, rx {rx}"))
    return out


def frame_rates(bus: can.BusABC, codec: Codec, listen_s: float = 1.0) -> list[Check]:
    """Listen and compare each feedback frame's rate with its DBC cycle time (+-20%)."""
    rx = codec.receiver()
    counts: dict[str, int] = {}
    bad = 0
    end = time.monotonic() + listen_s
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is None:
            break
        r = rx.decode(msg)
        if r.ok:
            counts[r.name] = counts.get(r.name, 0) + 1
        elif r.name:
            bad += 1
    out = []
    for name in ("POS_FB", "PRES_FB", "PRES_TANK_FB"):
        expected = listen_s / codec.frame(name).cycle_time
        got = counts.get(name, 0)
        ok = abs(got - expected) <= 0.2 * expected
        out.append(Check(f"rate {name}", PASS if ok else FAIL,
                         f"{got / listen_s:.0f} Hz, DBC {1 / codec.frame(name).cycle_time:.0f} Hz"))
    out.append(Check("E2E errors", PASS if bad == 0 else WARN, f"{bad} frames failed checks"))
    return out


def realtime_rights() -> list[Check]:
    """SCHED_FIFO and mlockall permission, PREEMPT_RT, isolated CPUs."""
    out = []
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    root = os.geteuid() == 0
    ok = root or soft >= 80 or soft == resource.RLIM_INFINITY
    out.append(Check("rtprio", PASS if ok else WARN,
                     "root" if root else f"RLIMIT_RTPRIO {soft} (want >= 80: limits.conf)"))
    mem, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    ok = root or mem == resource.RLIM_INFINITY
    out.append(Check("memlock", PASS if ok else WARN,
                     "root" if root else f"RLIMIT_MEMLOCK {mem} (want unlimited)"))
    rt = Path("/sys/kernel/realtime").exists() or "PREEMPT_RT" in platform.version()
    out.append(Check("PREEMPT_RT kernel", PASS if rt else WARN, platform.release()))
    iso = Path("/sys/devices/system/cpu/isolated")
    cpus = iso.read_text().strip() if iso.exists() else ""
    out.append(Check("isolated CPUs", PASS if cpus else WARN, cpus or "none (isolcpus=)"))
    return out


def loop_timing(cfg: BenchConfig, ticks: int = 2000) -> list[Check]:
    """The ``[timing]`` model's latency, and the one part of it this PC measures cheaply: the
    controller's compute time (decode POS_FB and PRES_FB, a control step of the real-time
    gain set, encode VALVE_CMD; no bus), over ``ticks`` ticks of synthetic samples, against
    ``compute_s``. Bus times follow from the DBC and ``[bus] bitrate`` (checked above on
    socketcan); the sensors' and the valve's own delays are not measurable from here."""
    from bench.control_step import ControlStep
    from bench.timing import loop_latency

    codec = Codec.load(secoc_key=cfg.secoc.key_bytes)
    sensors = Codec.load()
    rx = codec.receiver()
    dt = cfg.loop.dt
    frames = []
    for k in range(ticks):
        y = 0.01 * math.sin(10.0 * k * dt)
        frames.append((sensors.encode_position(y), sensors.encode_pressures(36e5, 35e5, 70e5)))
    step = ControlStep(cfg, "rac", "bench", 0.0, realtime=True)
    spent = []
    clock = time.perf_counter
    with NoGc():
        for k, (pos, pres) in enumerate(frames):
            t0 = clock()
            y = rx.decode(pos).signals["position"]
            s = rx.decode(pres).signals
            t = k * dt
            u = step(t, y, (s["p1"], s["p2"], s["ps"], 1e5), t_sample=t - 0.5 * dt, t_now=t)
            codec.encode_valve_command(u, fb_counter=pos.data[1] & 0xF)
            spent.append(clock() - t0)
    spent = sorted(spent[ticks // 10:])  # the first tenth warms the caches up
    median, p99 = spent[len(spent) // 2], spent[int(0.99 * len(spent))]
    want = cfg.timing.compute_s
    ok = median <= want
    out = [Check("compute time", PASS if ok else WARN,
                 f"median {median * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us over {len(spent)} "
                 f"ticks (no bus; GC off); [timing] compute_s {want * 1e6:.0f} us"
                 + ("" if ok else ": raise it to the median, or `rac simulate --latency "
                    "model` under-predicts"))]
    try:
        out.append(Check("latency model", PASS, loop_latency(cfg, codec).describe()))
    except ConfigError as exc:  # e.g. a sum beyond what a run can apply
        out.append(Check("latency model", FAIL, str(exc)))
    return out
