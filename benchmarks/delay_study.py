"""What the bus's timing does to the closed loop, in virtual time (deterministic, not a test).

    .venv/bin/python benchmarks/delay_study.py [--controllers rac,pid,arc] [--plants control,full]
        [--seeds 1,2,3,4]

Emulates real time over the bus without a clock: the simulator publishes sample k at t_k and
applies, over [t_k, t_k+1], the newest command that reached it by t_k; the controller answers
0.3 ms after the sample, or 1.3 ms (a late tick: its command misses the next sample instant)
with probability p_late; or, after the first second, skips a tick altogether with probability
p_skip (an overrun: no control step, no command, the valve holds the last one while the plant
moves on); or, after the first second, the simulator stalls for a tick with probability
p_stall (it publishes nothing: the controller gets the previous sample again, a repeated
sample; the plant moves on, as a real one does and as `rac sim` does by catching up, and the
commands that came in meanwhile act from their arrival, as `rac sim`'s catch-up applies
them by their receive stamps: the valve is a node of its own on the bench). The controller
gets t_sample and t_now as on the bus, so its delay predictor works from the same command
timeline as in `rac run`; the ARC gets its gain set with ``latency_s`` = one tick, the
latency of this emulation.
Second-half RMS error, 10 s, paper sine, estimated state.
"""

from __future__ import annotations

import argparse
import dataclasses
import random

import numpy as np

from bench.config import load_config
from bench.control_step import ControlStep
from sim_bus.plant import make_plant


def run(plant_kind: str, gain_set: str, controller: str, p_late: float, cfg=None,
        seconds: float = 10.0, seed: int = 1, p_skip: float = 0.0,
        p_stall: float = 0.0) -> float:
    cfg = cfg or load_config()
    if controller == "arc":  # the ARC's gains told the latency here: a command acts a tick on
        arc = dataclasses.replace(cfg.arc[gain_set], latency_s=cfg.loop.dt)
        cfg = dataclasses.replace(cfg, arc={**cfg.arc, gain_set: arc})
    rng = random.Random(seed)
    plant = make_plant(plant_kind, cfg.plant, seed=0)
    step = ControlStep(cfg, controller, gain_set, plant.measure()[0], realtime=True)
    dt, lat = cfg.loop.dt, cfg.loop.bus_latency_s
    sent: list[tuple[float, float]] = []
    err = []
    applied = 0.0
    sample = (0.0, 0.0, (0.0,) * 4)
    published, used = 0, None  # samples sent; how many had been when the last one was used
    for k in range(round(seconds / dt)):
        t = k * dt
        stall = bool(k > 1000 and p_stall and rng.random() < p_stall)
        applied = 0.0  # the newest command that has arrived (a stall does not hold it)
        for arrival, u in sent:
            if arrival <= t:
                applied = u
        ym, p1, p2, ps, pt = plant.measure()
        y_true = plant.truth().y
        plant.step(applied, dt)
        if not stall:
            sample = (t, ym, (p1, p2, ps, pt))
            published += 1  # the sensor's alive counter steps per sample it sends
        if k > 1000 and p_skip and rng.random() < p_skip:
            continue  # a skipped tick (an overrun): no control step, the valve holds
        t_now = t + (1.3e-3 if rng.random() < p_late else 0.3e-3)
        t_s, ym_s, p_s = sample
        # ahead=0: the loop's guess from the frame's age, as locked on the bus (each sample
        # is its tick's here), and the counter's step, so the sample-instant check runs as
        # it does there
        new = None if used is None or stall else published - used
        u = step(t, ym_s, p_s, t_sample=t_s, t_now=t_now, repeat=stall, ahead=0, sent=new)
        used = published
        sent = [*sent[-15:], (t_now + lat, u)]
        err.append(y_true - step.record.y_d)
    e = np.array(err[len(err) // 2:])
    return float(1e6 * np.sqrt(np.mean(e**2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--controllers", default="rac,pid,arc", help="comma-separated")
    ap.add_argument("--plants", default="control,full",
                    help="comma-separated: control (its gains: control), full (gains: bench)")
    ap.add_argument("--seeds", default="1",
                    help="comma-separated seeds of the events; each event column prints one "
                         "RMS per seed, a / b / ...")
    args = ap.parse_args()
    ctrls = args.controllers.split(",")
    pairs = [(p, {"control": "control", "full": "bench"}[p]) for p in args.plants.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    cfg = load_config()

    def rms(plant: str, gains: str, ctrl: str, p_late: float, **event: float) -> str:
        return " / ".join(f"{run(plant, gains, ctrl, p_late, cfg, seed=s, **event):.2f}"
                          for s in seeds)

    print("| plant | gains | controller | late ticks | 2nd-half RMS [um] |")
    print("|---|---|---|---|---|")
    for plant, gains in pairs:
        for ctrl in ctrls:
            for p in (0.0, 0.01, 0.05, 0.2):
                cell = f"{run(plant, gains, ctrl, p, cfg):.2f}" if p == 0.0 else \
                    rms(plant, gains, ctrl, p)
                print(f"| {plant} | {gains} | {ctrl} | {100 * p:g}% | {cell} |", flush=True)
    for label, event in (("skipped ticks", "p_skip"), ("simulator stalls", "p_stall")):
        print()
        print(f"| plant | gains | controller | {label} | 2nd-half RMS [um] |")
        print("|---|---|---|---|---|")
        for plant, gains in pairs:
            for ctrl in ctrls:
                for p in (0.01, 0.02, 0.05):
                    print(f"| {plant} | {gains} | {ctrl} | {100 * p:g}% | "
                          f"{rms(plant, gains, ctrl, 0.0, **{event: p})} |", flush=True)
    if "rac" in ctrls and ("full", "bench") in pairs:
        print()
        # the offline full-model set under the bus's extra tick
        full = dataclasses.replace(cfg, rac={**cfg.rac, "bench": cfg.rac["full"]})
        rms_full = run("full", "bench", "rac", 0.0, full)
        print(f"| full | full (offline set) | rac | 0% | {rms_full:.1f} |")


if __name__ == "__main__":
    main()
