"""Fault soak: lockstep for minutes of simulated time with random faults, judged per fault.

    .venv/bin/python benchmarks/fault_soak.py --minutes 10      # the soak (docs/benchmarks.md)
    .venv/bin/python benchmarks/fault_soak.py --minutes 0.2     # what the slow test runs

Both nodes in this process over python-can's `virtual` bus, the simulator in a thread, in
lockstep. The run is cut into episodes of ``--episode-s`` simulated seconds; each is a new
simulator node (a restart: its SecOC freshness restored from a state file) and a new
controller session (adopted above the valve's VALVE_FV), with one fault drawn at random
(seeded) at a random time in its first half:

- ``drop`` (2 % of the feedback frames: the simulator re-sends), ``stall`` (the simulator
  stops 0.3 s, below the controller's lockstep timeout), ``unknown`` and ``flood`` (garbage
  on IDs the DBC does not define), ``none``: ride through (NONE, every tick run, tracking
  within ``TRACK_LIMIT_M``);
- ``corrupt`` (garbage on POS_FB's own ID, CRC broken): FAULT E2E_ERROR within 5 ticks;
- ``restart`` (the simulator goes away mid-episode): SAFE RX_TIMEOUT on the last tick
  stepped, the controller's run ends after its lockstep timeout.

Every episode's log must hold every tick the controller ran (rows == ticks). The process's
resident memory (VmRSS) is read after each episode. Prints one line per episode and a JSON
summary; exit 1 if any episode broke its bound.
"""

from __future__ import annotations

import argparse
import gc
import json
import random
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can

from bench.config import load_config
from bench.logfile import read_csv
from bench.loop import ControllerNode, LoopOptions
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode
from sim_bus.faults import FaultInjector
from sim_bus.freshness_store import FreshnessStore
from sim_bus.node import SimNode
from sim_bus.plant import make_plant


def open_virtual(channel: str):
    return can.Bus(interface="virtual", channel=channel, ignore_config=True)

FAULTS = ("none", "drop", "stall", "unknown", "flood", "corrupt", "restart")
SPECS = {"drop": "drop:p=0.02", "unknown": "unknown:id=0x7F0", "flood": "flood:n=4",
         "corrupt": "corrupt:frame=POS_FB"}
TRACK_LIMIT_M = 1e-3  # ride-through: |y - y_d| in the second half of the episode
E2E_BOUND = 5  # ticks from a corrupt fault's start to FAULT E2E_ERROR
STALL_S = 0.3
LOCKSTEP_TIMEOUT_S = 1.0


class _Sim(SimNode):
    """The simulator with a stall or a disappearance at one tick (the soak's own faults)."""

    stall_at = -1
    gone_at = -1

    def _advance(self, u: float) -> None:
        if self.k == self.stall_at:
            time.sleep(STALL_S)
        if self.k == self.gone_at:
            self.stop()
        super()._advance(u)


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def episode(i: int, fault: str, at_s: float, seconds: float, work: Path, cfg) -> dict:
    """One episode: a fresh simulator and controller session, one fault; judged."""
    channel = f"soak-{uuid.uuid4().hex[:8]}"
    dt = cfg.loop.dt
    at = round(at_s / dt)
    specs = [f"{SPECS[fault]},at={at * dt:.3f}"] if fault in SPECS else []
    sim = _Sim(open_virtual(channel), make_plant("control", cfg.plant, seed=i),
               Codec.load(secoc_key=cfg.secoc.key_bytes), mode="lockstep", dt=dt,
               resend_s=0.02, faults=FaultInjector(specs, seed=i) if specs else None,
               fv_store=FreshnessStore(work / "valve_fv"))
    if fault == "stall":
        sim.stall_at = at
    if fault == "restart":
        sim.gone_at = at
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    opts = LoopOptions(mode="lockstep", duration_s=seconds, gain_set="control",
                       lockstep_timeout_s=LOCKSTEP_TIMEOUT_S)
    node = ControllerNode(open_virtual(channel), cfg, opts, work / f"ep{i}",
                          event=lambda line: None)
    t0 = time.perf_counter()
    try:
        result = node.run()
    finally:
        sim.stop()
        thread.join(10.0)
        node.bus.shutdown()
        sim.bus.shutdown()
    wall = time.perf_counter() - t0
    log = read_csv(work / f"ep{i}" / "log.csv")
    sup = node.sup
    n = round(seconds / dt)
    trip = next((tr for tr in sup.transitions if tr.to in (ControllerState.FAULT,)
                 or tr.fault not in (FaultCode.NONE,)), None)
    problems = []
    if len(log) != result.ticks:
        problems.append(f"{len(log)} rows for {result.ticks} ticks")
    if fault == "corrupt":
        if (sup.fault is not FaultCode.E2E_ERROR or trip is None
                or not -1 <= trip.tick - at <= E2E_BOUND):  # -1: seen awaiting tick at
            problems.append(f"corrupt: {sup.fault.name} at {trip.tick if trip else None}")
    elif fault == "restart":
        if sup.state is not ControllerState.SAFE or sup.fault is not FaultCode.RX_TIMEOUT:
            problems.append(f"restart: {sup.state.name} {sup.fault.name}")
        elif result.ticks != at + 1:  # the tick it had stepped when the simulator went
            problems.append(f"restart at {at}: {result.ticks} ticks")
    else:
        if sup.fault is not FaultCode.NONE or result.ticks != n:
            problems.append(f"{fault}: {sup.fault.name} {sup.message} ({result.ticks} ticks)")
        else:
            e = log["y"][n // 2:] - log["y_d"][n // 2:]
            if float(abs(e).max()) > TRACK_LIMIT_M:
                problems.append(f"{fault}: tracking {abs(e).max() * 1e3:.3f} mm")
    del log, node
    for old in work.glob(f"ep{i}"):  # keep the disk flat
        for f in old.iterdir():
            f.unlink()
        old.rmdir()
    gc.collect()
    return {"episode": i, "fault": fault, "at_tick": at, "ticks": result.ticks,
            "state": sup.state.name, "code": sup.fault.name, "wall_s": round(wall, 2),
            "resends": sim.resends, "syncs_adopted": sim.syncs_adopted,
            "rss_mib": round(rss_mib(), 1), "problems": problems}


def soak(minutes: float, episode_s: float, seed: int = 0, out=print) -> dict:
    cfg = load_config()
    rng = random.Random(seed)
    n = max(1, round(minutes * 60 / episode_s))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for i in range(n):
            fault = FAULTS[i % len(FAULTS)] if i < len(FAULTS) else rng.choice(FAULTS)
            at_s = rng.uniform(0.1 * episode_s, 0.5 * episode_s)
            row = episode(i, fault, at_s, episode_s, work, cfg)
            rows.append(row)
            out(json.dumps(row))
    rss = [r["rss_mib"] for r in rows]
    warm = min(2, len(rss) - 1)
    q = max(1, len(rss) // 4)  # the allocator's arenas fill in the first episodes: compare
    early, late = sorted(rss[q:2 * q]), sorted(rss[-q:])  # the 2nd quarter with the 4th
    return {
        "episodes": n, "episode_s": episode_s,
        "simulated_s": sum(r["ticks"] for r in rows) / 1e3,
        "wall_s": round(sum(r["wall_s"] for r in rows), 1),
        "faults": {f: sum(r["fault"] == f for r in rows) for f in FAULTS},
        "broken": [r for r in rows if r["problems"]],
        "rss_mib_after_warm_up": rss[warm], "rss_mib_end": rss[-1],
        "rss_growth_mib": round(rss[-1] - rss[warm], 1),
        "rss_median_2nd_quarter_mib": early[len(early) // 2],
        "rss_median_4th_quarter_mib": late[len(late) // 2],
        "rss_max_mib": max(rss),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--minutes", type=float, default=10.0, help="simulated minutes in all")
    p.add_argument("--episode-s", type=float, default=10.0, help="simulated seconds each")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    r = soak(a.minutes, a.episode_s, a.seed)
    print(json.dumps(r, indent=1))
    return 1 if r["broken"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
