"""The loop's timing with and without the panel and a browser attached, in the same minutes.

Alternates ``rac demo`` runs (A: no panel; B: ``--panel`` with a headless Chromium, driven by
Playwright, showing the page for the whole run; C, with ``--modes ABC``: ``--panel`` and no
browser, which tells the panel's process from the browser; D: as B, the page not adapting its
drawing, ``?adaptive=0``), ``--rounds`` of each, and prints
each run's tick lateness (p50, p99, max; the log's ``tick_late_s``; a tick later than a
period is an overrun, skipped, so p99 stays below 1 ms), overruns, the final state and the CPU
seconds its processes used (the demo with its report, for B and C the panel's process), then
each set pooled. B's browser starts 2 s before its run (an operator's browser is already
open; its start-up is not the run's load) and closes after it. Needs the panel-test extra and
Chromium (docs/panel.md). Timings, not tests: the machine's other load shows in every set alike, the
sets interleaved.

    .venv/bin/python benchmarks/panel_timing.py --duration 20 --rounds 3
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.logfile import read_csv
from bench.panel import free_port
from benchmarks.common import machine

RAC = [sys.executable, "-m", "bench.cli.main"]


def demo(out: Path, duration: float, panel: bool, port: int, rt: int) -> subprocess.Popen:
    cmd = [*RAC, "demo", "--duration", str(duration), "--out", str(out)]
    if rt:
        cmd = ["chrt", "-f", str(rt), *cmd]
    if panel:
        cmd += ["--panel", "--panel-port", str(port)]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


class Browser:
    """Headless Chromium, started before the run (its start-up is not the run's load)."""

    def __init__(self, chromium: str) -> None:
        from playwright.sync_api import sync_playwright

        self._pw = sync_playwright().start()
        self.browser = self._pw.chromium.launch(executable_path=chromium, headless=True,
                                                args=["--no-sandbox", "--disable-gpu"])
        self.page = self.browser.new_page(viewport={"width": 1500, "height": 1050})

    def watch(self, port: int, proc: subprocess.Popen, query: str = "") -> tuple[int, int]:
        """Show the panel until the demo ends; the page's highest updates per second and the
        points per series it drew at the end."""
        page = self.page
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                page.goto(f"http://127.0.0.1:{port}/{query}")
                break
            except Exception:
                time.sleep(0.2)
        updates = points = 0
        while proc.poll() is None:
            time.sleep(0.5)
            with contextlib.suppress(Exception):
                updates = max(updates, int(page.evaluate("window.panel ? window.panel.ups : 0")))
                points = int(page.evaluate("window.panel ? window.panel.maxPoints : 0"))
        page.goto("about:blank")
        return updates, points

    def close(self) -> None:
        self.browser.close()
        self._pw.stop()


def _chromium_cpu() -> float:
    """CPU seconds (user + system) the running Chromium processes have used (/proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        with contextlib.suppress(OSError, IndexError, ValueError):
            stat = (d / "stat").read_text()
            comm, rest = stat[stat.index("(") + 1:stat.rindex(")")], stat[stat.rindex(")") + 2:]
            if "chrom" in comm:
                fields = rest.split()
                total += int(fields[11]) + int(fields[12])  # utime, stime
    return total / tick


def _children_cpu() -> float:
    """User + system CPU seconds of every finished child process (the demo, its panel, the
    browser and its driver), report included."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def stats(out: Path) -> dict:
    log = read_csv(out / "log.csv")
    late = log["tick_late_s"][np.isfinite(log["tick_late_s"])] * 1e6
    summary = json.loads((out / "summary.json").read_text())
    return {"p50": float(np.percentile(late, 50)), "p99": float(np.percentile(late, 99)),
            "max": float(late.max()), "ticks": int(summary["ticks"]),
            "overruns": int(summary["overruns"]), "state": summary["final_state"],
            "late": late}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--modes", default="AB", help="A no panel, B panel + browser, C panel "
                    "only, D panel + browser, the page not adapting (?adaptive=0)")
    ap.add_argument("--rt", type=int, default=0, metavar="PRIO",
                    help="run each demo under `chrt -f PRIO` (SCHED_FIFO, root; its panel's "
                    "process drops back to SCHED_OTHER)")
    args = ap.parse_args()
    chromium = os.environ.get("CHROMIUM") or shutil.which("chromium")
    if chromium is None:
        sys.exit("no Chromium: apt-get install -y chromium")
    print(machine())
    rt = f" under chrt -f {args.rt}" if args.rt else ""
    print(f"rac demo --duration {args.duration:g}{rt}, A: no panel, B: --panel + headless Chromium"
          ", C: --panel, no browser")
    pooled: dict[str, list] = {m: [] for m in args.modes}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            for label in args.modes:
                out = Path(tmp) / f"{label}{k}"
                port = free_port()
                browser = Browser(chromium) if label in "BD" else None
                time.sleep(2.0)  # the browser's start-up settles
                cpu0, chrome0, wall0 = _children_cpu(), _chromium_cpu(), time.monotonic()
                proc = demo(out, args.duration, label in "BCD", port, args.rt)
                query = "?adaptive=0" if label == "D" else ""
                ups, points = browser.watch(port, proc, query) if browser is not None else (0, 0)
                proc.wait()
                chrome = (_chromium_cpu() - chrome0) / (time.monotonic() - wall0)
                if browser is not None:
                    browser.close()
                s = stats(out)
                s["cpu"] = _children_cpu() - cpu0
                pooled[label].append(s)
                extra = (f"  page {ups} updates/s, {points} points, Chromium "
                         f"{100 * chrome:.0f} % of a CPU") if browser else ""
                print(f"{label} round {k}: tick lateness p50 {s['p50']:7.1f} us  p99 "
                      f"{s['p99']:8.1f} us  max {s['max']:9.1f} us  overruns {s['overruns']:5d}"
                      f" / {s['ticks']} ticks  {s['state']}  CPU {s['cpu']:5.1f} s{extra}",
                      flush=True)
    for label, runs in pooled.items():
        late = np.concatenate([r["late"] for r in runs])
        over = sum(r["overruns"] for r in runs)
        ticks = sum(r["ticks"] for r in runs)
        print(f"{label} pooled: p50 {np.percentile(late, 50):7.1f} us  p99 "
              f"{np.percentile(late, 99):8.1f} us  max {late.max():9.1f} us  overruns {over}"
              f" / {ticks} ticks")


if __name__ == "__main__":
    main()
