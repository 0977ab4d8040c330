"""Two processes exchange codec frames over ``udp_multicast`` inside a private namespace.

The controller process sends N valve commands; the valve process decodes each and answers
with a position frame (position = u * 10 mm). Both drop their own echoed frames. The file is
also the script the processes run: ``python test_udp_multicast_netns.py ROLE N``.
"""

from __future__ import annotations

import json
import os
import socket
import statistics
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from tests.support.netns import run_in_netns

N = 200
REPO = Path(__file__).resolve().parents[2]
POSITION_PER_VOLT = 0.01  # [m/V] the valve node's answer
BUS = {"interface": "udp_multicast"}


def command(k: int, n: int) -> float:
    """The k-th of n valve commands, spanning -10..10 V."""
    return -10.0 + 20.0 * k / (n - 1)


def _controller(n: int) -> dict[str, object]:
    from canbus.factory import open_bus
    from canbus.receive import recv_foreign
    from dbc.codec import Codec
    from dbc.enums import ControllerState

    codec = Codec.load()
    rx = codec.receiver()
    own = codec.ids_sent_by("CONTROLLER")
    bus = open_bus(BUS)
    try:
        # udp_multicast hears its own frames: show it once, with a frame the valve node ignores
        bus.send(
            codec.encode(
                "CTRL_STATUS",
                {
                    "state": ControllerState.READY,
                    "fault_code": 0,
                    "overrun_count": 0,
                    "rx_error_count": 0,
                },
            )
        )
        echo = bus.recv(10.0)  # its own frame back (a hang guard)
        statuses: Counter[str] = Counter()
        errors: list[str] = []
        rtt: list[float] = []
        for k in range(n):
            u = command(k, n)
            t0 = time.perf_counter()
            bus.send(codec.encode_valve_command(u))
            msg = recv_foreign(bus, own, 10.0)  # a hang guard: a loaded machine is slow
            rtt.append(time.perf_counter() - t0)
            if msg is None:
                errors.append(f"no answer to command {k}")
                break
            result = rx.decode(msg)
            statuses[f"{result.name}:{result.status.name}"] += 1
            y = result.signals.get("position")
            # half a command LSB (0.25 mV) times 10 mm/V, plus half a position LSB
            if result.name != "POS_FB" or y is None or abs(y - u * POSITION_PER_VOLT) > 2.6e-6:
                errors.append(f"command {k}: {result}")
        return {
            "echo_id": None if echo is None else echo.arbitration_id,
            "statuses": dict(statuses),
            "errors": errors[:5],
            "rtt_median_us": 1e6 * statistics.median(rtt) if rtt else None,
        }
    finally:
        bus.shutdown()


def _valve(n: int) -> dict[str, object]:
    from canbus.factory import open_bus
    from canbus.receive import recv_foreign
    from dbc.codec import Codec

    codec = Codec.load()
    rx = codec.receiver()
    own = codec.ids_sent_by("SIMULATOR")
    bus = open_bus(BUS)
    try:
        print("ready", flush=True)
        statuses: Counter[str] = Counter()
        errors: list[str] = []
        received = 0
        deadline = time.monotonic() + 40.0  # hang guard: the controller may start slowly
        while received < n and time.monotonic() < deadline:
            msg = recv_foreign(bus, own, deadline - time.monotonic())
            if msg is None:
                break
            result = rx.decode(msg)
            statuses[f"{result.name}:{result.status.name}"] += 1
            if result.name != "VALVE_CMD":
                continue
            u = result.signals.get("command", float("nan"))
            if abs(u - command(received, n)) > 2.6e-4:  # half a command LSB
                errors.append(f"command {received}: {result}")
            received += 1
            bus.send(codec.encode_position(u * POSITION_PER_VOLT))
        return {"statuses": dict(statuses), "errors": errors[:5], "received": received}
    finally:
        bus.shutdown()


def _driver(n: int) -> dict[str, object]:
    """Runs inside the namespace: starts the valve node, then the controller."""
    argv = [sys.executable, __file__]
    valve = subprocess.Popen([*argv, "valve", str(n)], stdout=subprocess.PIPE, text=True)
    try:
        assert valve.stdout is not None
        ready = valve.stdout.readline().strip()
        if ready != "ready":
            return {"error": f"valve node did not start: {ready!r}"}
        ctrl = subprocess.run(
            [*argv, "controller", str(n)], capture_output=True, text=True, timeout=60, check=False
        )
        valve_out, _ = valve.communicate(timeout=60)
    finally:
        if valve.poll() is None:
            valve.kill()
    return {
        "interfaces": [name for _, name in socket.if_nameindex()],
        "controller": json.loads(ctrl.stdout) if ctrl.returncode == 0 else ctrl.stderr,
        "valve": json.loads(valve_out) if valve.returncode == 0 else valve.returncode,
    }


@pytest.mark.integration
def test_valve_commands_between_processes_over_udp_multicast() -> None:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
    }
    t0 = time.monotonic()
    proc = run_in_netns([sys.executable, __file__, "driver", str(N)], timeout=150, env=env)
    elapsed = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["interfaces"] == ["lo"]  # nothing to leave the namespace through
    ctrl, valve = report["controller"], report["valve"]
    assert isinstance(ctrl, dict), ctrl
    assert isinstance(valve, dict), valve
    assert ctrl["echo_id"] == 0x100  # the bus echoes: ignoring own IDs is needed
    assert ctrl["errors"] == [] and valve["errors"] == []
    assert ctrl["statuses"] == {"POS_FB:OK": N}
    assert valve["received"] == N
    assert valve["statuses"] == {"CTRL_STATUS:OK": 1, "VALVE_CMD:OK": N}
    print(f"udp_multicast round trip median {ctrl['rtt_median_us']:.0f} us, {elapsed:.1f} s")


if __name__ == "__main__":
    role, count = sys.argv[1], int(sys.argv[2])
    run = {"controller": _controller, "valve": _valve, "driver": _driver}[role]
    print(json.dumps(run(count)))
