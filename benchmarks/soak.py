"""Soak: `rac sim` + `rac run` in real time for a long while; memory growth, overruns, tracking.

    .venv/bin/python benchmarks/soak.py --seconds 600      # the 10-minute soak (not in CI)
    .venv/bin/python benchmarks/soak.py --seconds 60       # what the CI test runs

Both processes run over udp_multicast in a private network namespace (``unshare -rn``). The
controller's resident memory (VmRSS) is sampled every second; its log is preallocated for
the whole run at start, and the loop runs with the garbage collector off, so any growth after
the first seconds is memory the loop keeps creating. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NETNS = ("ip link set lo up && ip link set lo multicast on && "
         "ip route add 224.0.0.0/4 dev lo && exec \"$@\"")


def _rac(*args: str) -> str:
    return " ".join(shlex.quote(x) for x in (sys.executable, "-m", "bench.cli.main", *args))


def soak(seconds: float, out: Path, controller: str = "rac") -> dict:
    """Run the pair for ``seconds``; return memory, overrun and tracking figures."""
    from bench.logfile import read_csv
    from bench.report import summary

    bus = ["--interface", "udp_multicast"]
    rss = out / "rss.txt"
    sim = _rac("sim", *bus, "--mode", "realtime", "--plant", "control")
    run = _rac("run", *bus, "--mode", "realtime", "--gains", "control", "--controller",
               controller, "--duration", str(seconds), "--log", str(out / "run"),
               "--no-report")
    script = (
        f"{sim} 2>{shlex.quote(str(out / 'sim.err'))} & S=$!\n"
        f"{run} >{shlex.quote(str(out / 'run.out'))} 2>/dev/null & R=$!\n"
        f"while kill -0 $R 2>/dev/null; do grep VmRSS /proc/$R/status >>{shlex.quote(str(rss))}"
        " 2>/dev/null; sleep 1; done\n"
        "wait $R; RC=$?\nkill -TERM $S; wait $S\nexit $RC\n"
    )
    done = subprocess.run(["unshare", "-rn", "sh", "-c", NETNS, "sh", "sh", "-c", script],
                          cwd=REPO, timeout=seconds * 3 + 120, check=False)
    kib = [int(line.split()[1]) for line in rss.read_text().splitlines() if line.strip()]
    meta = json.loads((out / "run" / "meta.json").read_text())["extra"]
    log = read_csv(out / "run" / "log.csv")
    warm = min(5, len(kib) - 1)  # start-up (imports, preallocated log) is not growth
    # the last seconds are the write-out of log.csv (a transient of ~20 MiB), not the loop
    end = max(warm, min(len(kib) - 1, int(0.95 * seconds)))
    s = summary(log)
    return {
        "seconds": seconds,
        "controller": controller,
        "exit_code": done.returncode,
        "ticks": meta["ticks"],
        "overruns": meta["overruns"],
        "final_state": meta.get("final_state"),
        "fault": meta.get("fault"),
        "rss_samples": len(kib),
        "rss_start_mib": kib[warm] / 1024 if kib else None,
        "rss_loop_end_mib": kib[end] / 1024 if kib else None,
        "rss_growth_during_loop_mib": (kib[end] - kib[warm]) / 1024 if kib else None,
        "rss_peak_mib": max(kib) / 1024 if kib else None,
        "rms_error_second_half_um": s["rms_error_second_half_um"],
        "max_error_um": s["max_error_um"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--controller", default="rac")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        print(json.dumps(soak(args.seconds, Path(d), args.controller), indent=2))


if __name__ == "__main__":
    main()
