"""The operator-mode loop against the simulator in one process and virtual time (the
operator and live-parameter tests' shared run)."""

from __future__ import annotations

from collections.abc import Callable

from bench.cli.run import with_arm_mode
from bench.config import load_config
from bench.logfile import read_csv
from bench.loop import ControllerNode
from tests.support.virtual_bench import received, run_options, virtual_bench


def run_operator_loop(tmp_path, monkeypatch, duration: float,
                      script: dict[int, Callable[[str], None]],
                      faults: tuple[str, ...] = ()) -> dict:
    """The loop in operator mode against the simulator; ``script[k](channel)`` runs at the
    start of controller tick k, before the loop drains the bus (so tick k sees its frames)."""
    cfg = with_arm_mode(load_config(), "operator")
    events: list[str] = []
    node: ControllerNode
    with virtual_bench(monkeypatch, cfg, tag="test-op", faults=faults) as vb:
        sim = vb.sim
        mon = vb.bus()

        def peer(now: float) -> None:
            sim.realtime_tick(now)
            k = node.result.ticks
            if k in script and not node.closing:
                script.pop(k)(vb.channel)

        node = vb.controller(cfg, run_options(duration), tmp_path / "run", peer=peer,
                             event=events.append)
        result = node.run()
        frames = received(mon)
    assert not script, f"script steps not run: {sorted(script)}"
    return {"node": node, "result": result, "events": events, "offset": sim.k - result.ticks,
            "frames": frames, "cmds": [r for r in frames if r.name == "VALVE_CMD"],
            "status": [r for r in frames if r.name == "CTRL_STATUS"],
            "log": read_csv(tmp_path / "run" / "log.csv")}
