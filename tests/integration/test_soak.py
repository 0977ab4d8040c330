"""The 60 s soak in CI (benchmarks/soak.py; the 10-minute one is a benchmark, not a test).

Real time, `rac sim` + `rac run` over udp_multicast in a namespace: the loop runs to its end
and its memory does not grow while it runs (the log is preallocated, the heap frozen and the
collector off: growth would be garbage the loop keeps making). Tracking is reported, not
judged here (the real-time test judges it when the machine keeps time).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from tests.support.netns import require_netns

pytestmark = [pytest.mark.integration, pytest.mark.realtime, pytest.mark.slow]

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))


def test_sixty_seconds_in_real_time_without_memory_growth(tmp_path) -> None:
    require_netns()
    from soak import soak

    r = soak(60.0, tmp_path, controller="pid")
    print(r)
    assert r["ticks"] + r["overruns"] == 60_000  # ran to its end
    assert r["rss_samples"] >= 50
    assert r["rss_growth_during_loop_mib"] < 2.0
    if r["exit_code"] in (4, 5) and r["fault"] in ("OVERRUN", "RX_TIMEOUT", "RX_JITTER"):
        pytest.skip(f"machine could not hold 1 kHz ({r['overruns']} overruns of 60000): the "
                    f"supervisor stopped the run ({r['fault']}), as it must; memory checked")
    assert r["exit_code"] == 0, r
