"""The controller's console line: state, position, pressures, command and counters."""

from __future__ import annotations

import sys

from bench.feedback import Feedback
from bench.supervisor import Supervisor


def status_line(t: float, sup: Supervisor, fb: Feedback, u: float, overruns: int,
                rx_bad: int) -> str:
    """One line: time [s], state, y [mm], p1 and p2 [bar], u [V], overruns, bad frames."""
    why = f"  [{sup.fault.name}] {sup.message}" if sup.fault else ""
    return (
        f"t {t:7.2f} s  {sup.state.name:<8} y {1e3 * fb.y:8.3f} mm"
        f"  p1 {fb.p1 / 1e5:6.1f} p2 {fb.p2 / 1e5:6.1f} bar  u {u:+6.2f} V"
        f"  overruns {overruns}  rx bad {rx_bad}{why}"
    )


def print_status(line: str) -> None:
    """Status line on stderr, rewritten in place on a terminal."""
    end = "\r" if sys.stderr.isatty() else "\n"
    sys.stderr.write(line + end)
    sys.stderr.flush()
