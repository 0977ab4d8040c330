"""`rac ctl arm|stop|reset`: an operator request to a running `rac run` (OPERATOR_CMD);
`rac ctl set NAME=VALUE`: a parameter change (PARAM_SYNC + PARAM_SET, docs/panel.md).

Each call is a new E2E stream (a fresh codec, so its alive counter starts at 0): two NONE
frames first, on which the controller's receiver resynchronises (the first may be refused as
a counter repeat or jump, which the controller does not count as an E2E error), then the
request three times, so that one lost frame does not lose it, at the DBC cycle time. The
controller acts once per request (on the change from NONE). Then, unless ``--no-wait``, it
listens for CTRL_STATUS until the controller reports the state the request leads to.

Exit codes: 0 the state was reached (or ``--no-wait``; for ``set``: ACCEPTED), 1 it was not
within ``--timeout`` (``set``: refused, or no PARAM_ACK), 2 the bus could not be opened or the
frame not sent, or ``set`` names no ``[live]`` parameter.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Callable

import can

from bench.cli.common import add_bus_args, add_config_arg, bus_settings, positive_float
from bench.config import load_config
from bench.errors import BenchError, BusError
from bench.operator import listen, send_param, wait_ack
from canbus.factory import open_bus, resolve
from canbus.receive import BUS_ERRORS
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode, OperatorRequest, ParamResult
from dbc.param_auth import ParamSigner
from dbc.receiver import Decoded

SYNC_FRAMES = 2  # NONE frames before the request: the receiver resynchronises its counter
REPEATS = 3  # frames carrying the request
REQUESTS = {"arm": OperatorRequest.ARM, "stop": OperatorRequest.STOP,
            "reset": OperatorRequest.RESET}
#: The states a request leads to (ARMED passes within the tick; STOP from FAULT stays FAULT).
EXPECTED: dict[OperatorRequest, frozenset[ControllerState]] = {
    OperatorRequest.ARM: frozenset({ControllerState.RUNNING}),
    OperatorRequest.STOP: frozenset({ControllerState.SAFE, ControllerState.FAULT}),
    OperatorRequest.RESET: frozenset({ControllerState.INIT, ControllerState.READY}),
}
EXIT_OK, EXIT_NOT_REACHED = 0, 1


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ctl", help="operator request to a running `rac run`: arm, stop, reset, set NAME=VALUE",
        description="Send OPERATOR_CMD (docs/safety.md, 'Operator path') and wait until "
        "CTRL_STATUS shows its outcome: arm -> RUNNING, stop -> SAFE, reset -> INIT/READY; "
        "or `set NAME=VALUE`: a [live] parameter (docs/panel.md), answered by PARAM_ACK.",
    )
    p.add_argument("request", choices=[*sorted(REQUESTS), "set"])
    p.add_argument("assignment", nargs="?", metavar="NAME=VALUE",
                   help="with set: the [live] parameter and its new value (SI)")
    add_bus_args(p)
    add_config_arg(p)
    p.add_argument("--timeout", type=positive_float, default=1.0, metavar="S",
                   help="how long to wait for the controller's CTRL_STATUS (default 1 s)")
    p.add_argument("--no-wait", action="store_true", help="send and return at once")
    p.set_defaults(func=run)


def send_request(bus: can.BusABC, codec: Codec, request: OperatorRequest, period_s: float,
                 sleep: Callable[[float], None] = time.sleep) -> int:
    """The frames of one request (NONE, NONE, then the request REPEATS times), ``period_s``
    apart; returns how many went out. A python-can error is a BusError."""
    frames = [OperatorRequest.NONE] * SYNC_FRAMES + [request] * REPEATS
    for i, req in enumerate(frames):
        if i:
            sleep(period_s)
        try:
            bus.send(codec.encode("OPERATOR_CMD", {"request": int(req)}))
        except BUS_ERRORS as exc:
            raise BusError(f"OPERATOR_CMD not sent: {type(exc).__name__}: {exc}") from exc
    return len(frames)


def wait_state(bus: can.BusABC, codec: Codec, expected: frozenset[ControllerState],
               timeout_s: float, clock: Callable[[], float] = time.monotonic
               ) -> tuple[tuple[int, int] | None, bool]:
    """Listen for CTRL_STATUS until its state is in ``expected`` or ``timeout_s`` passes;
    returns the last (state, fault code) seen (None if none) and whether it was reached."""
    last: list[tuple[int, int]] = []

    def take(r: Decoded) -> bool:
        if r.name != "CTRL_STATUS":
            return False
        last.append((int(r.signals["state"]), int(r.signals["fault_code"])))
        return last[-1][0] in expected

    reached = listen(bus, codec, timeout_s, take, clock)
    return (last[-1] if last else None), reached


def _name(enum: type[ControllerState] | type[FaultCode], value: int) -> str:
    try:
        return enum(value).name
    except ValueError:  # a code this version does not know: show the number
        return str(value)


def describe(state_fault: tuple[int, int]) -> str:
    """'RUNNING' or 'FAULT [SUPPLY_LOW]'."""
    state, fault = state_fault
    name = _name(ControllerState, state)
    return f"{name} [{_name(FaultCode, fault)}]" if fault else name


def parse_assignment(text: str | None, names: tuple[str, ...]) -> tuple[int, float]:
    """``NAME=VALUE`` into (index in ``names``, value); BenchError saying what is wrong."""
    name, sep, raw = (text or "").partition("=")
    if not sep:
        raise BenchError(f"set needs NAME=VALUE; parameters: {', '.join(names) or 'none'}")
    name = name.strip()
    if name not in names:
        raise BenchError(f"no [live] parameter {name!r}; declared: {', '.join(names) or 'none'}")
    try:
        value = float(raw)
    except ValueError:
        raise BenchError(f"{name}: {raw!r} is not a number") from None
    return names.index(name), value


def run_set(args: argparse.Namespace, cfg, settings) -> int:
    """`rac ctl set NAME=VALUE`: one signed session, then the controller's PARAM_ACK."""
    names = tuple(s.name for s in cfg.live)
    index, value = parse_assignment(args.assignment, names)
    key = cfg.secoc.key_bytes
    if key is None:
        raise BenchError("parameter changes are authenticated: [secoc] must be enabled")
    codec = Codec.load()
    bus = open_bus(settings)
    try:
        send_param(bus, ParamSigner(key), index, value)
        print(f"rac ctl: {names[index]} = {value:g} sent (PARAM_SYNC, PARAM_SET)")
        if args.no_wait:
            return EXIT_OK
        ack = wait_ack(bus, codec, index, args.timeout)
    finally:
        with contextlib.suppress(Exception):
            bus.shutdown()
    if ack is None:
        print(f"rac ctl: no PARAM_ACK within {args.timeout:g} s: is `rac run` on this bus?")
        return EXIT_NOT_REACHED
    result, now = ack
    print(f"controller: {names[index]} {result.name}, now {now:g}")
    return EXIT_OK if result is ParamResult.ACCEPTED else EXIT_NOT_REACHED


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    if args.request == "set":
        return run_set(args, cfg, bus_settings(cfg, args))
    if args.assignment is not None:
        raise BenchError(f"{args.request} takes no NAME=VALUE")
    settings = bus_settings(cfg, args)
    codec = Codec.load()
    request = REQUESTS[args.request]
    bus = open_bus(settings)
    where = resolve(settings)
    try:
        n = send_request(bus, codec, request, codec.frame("OPERATOR_CMD").cycle_time)
        print(f"rac ctl: {request.name} sent ({n} OPERATOR_CMD frames on {where.interface} "
              f"{where.channel})")
        if args.no_wait:
            return EXIT_OK
        expected = EXPECTED[request]
        last, reached = wait_state(bus, codec, expected, args.timeout)
    finally:
        with contextlib.suppress(Exception):
            bus.shutdown()
    if reached and last is not None:
        print(f"controller: {describe(last)}")
        return EXIT_OK
    want = " or ".join(sorted(s.name for s in expected))
    if last is None:
        print(f"rac ctl: no CTRL_STATUS within {args.timeout:g} s: is `rac run` on this bus?")
    else:
        print(f"rac ctl: controller {describe(last)}, not {want}, after {args.timeout:g} s "
              "(its stderr says why)")
    return EXIT_NOT_REACHED
