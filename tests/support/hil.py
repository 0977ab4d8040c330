"""Helpers for the hardware-in-the-loop-style tests: `rac sim` and `rac run` as processes."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from tests.support.netns import run_in_netns

REPO = Path(__file__).resolve().parents[2]


def rac(*args: str) -> str:
    """The shell words that run `rac ARGS` with this interpreter."""
    return " ".join(shlex.quote(a) for a in (sys.executable, "-m", "bench.cli.main", *args))


def sim_and_run(sim_args: list[str], run_args: list[str], workdir: Path,
                timeout: float = 120.0):
    """Start `rac sim`, run `rac run` to its end, stop the simulator with SIGTERM.

    Both run in one private network namespace (udp_multicast stays on its loopback). Returns
    the CompletedProcess; stdout holds run's output, then "sim-exit N"; the simulator's
    stderr goes to workdir/sim.err.
    """
    err = shlex.quote(str(Path(workdir) / "sim.err"))
    state = shlex.quote(str(Path(workdir) / "state"))  # the valve's freshness store: this test's
    script = (
        f"XDG_STATE_HOME={state} {rac('sim', *sim_args)} 2>{err} & SIM=$!\n"
        f"{rac('run', *run_args)}\nRC=$?\n"
        "kill -TERM $SIM; wait $SIM; echo sim-exit $?\n"
        "exit $RC\n"
    )
    return run_in_netns(["sh", "-c", script], timeout=timeout, cwd=str(REPO))
