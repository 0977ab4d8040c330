"""Fuzzing every subcommand's argument parser and what each checks before it runs anything
(config, reference, durations, run directory), and the config loader on arbitrary files:
only argparse's exit 2 or the bench's own errors (``BenchError``, with their exit codes)
escape, never a traceback."""

from __future__ import annotations

import argparse
import contextlib
import io
import math
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.cli import (
    compare,
    convert,
    demo,
    excite,
    fmu,
    identify,
    panel,
    resim,
    robustness,
    run,
    simulate,
    sweep,
    tune,
)
from bench.cli.common import bus_settings
from bench.cli.main import build_parser
from bench.config import load_config
from bench.errors import BenchError, ConfigError
from bench.offline import RunSpec

PARSER = build_parser()
SUBPARSERS: dict[str, argparse.ArgumentParser] = next(
    a for a in PARSER._actions if isinstance(a, argparse._SubParsersAction)).choices

def _simulate(a: argparse.Namespace) -> RunSpec:
    cfg, _ = simulate.prepare(a)
    return simulate.spec_from_args(a, cfg)


#: What each subcommand checks before it opens a bus or runs a step.
PREPARE = {
    "simulate": _simulate,
    "compare": lambda a: (compare.prepare(a, 1), RunSpec(duration=a.duration,
                                                         changes=tuple(a.change))),
    "run": lambda a: run.prepare(a),
    "demo": lambda a: demo.prepare(a),
    "sim": lambda a: load_config(a.config),
    "ctl": lambda a: bus_settings(load_config(a.config), a),
    "check": lambda a: bus_settings(load_config(a.config), a),
    "report": lambda a: None,
    "runs": lambda a: None,
    "robustness": lambda a: robustness.prepare(a),
    "panel": lambda a: panel.prepare(a),
    "fmu": lambda a: fmu.prepare(a),
    "resim": lambda a: resim.prepare(a),
    "convert": lambda a: convert.prepare(a),
    "excite": lambda a: excite.prepare_excite(a),
    "identify": lambda a: identify.prepare(a),
    "sweep": lambda a: sweep.prepare(a),
    "tune": lambda a: tune.prepare(a),
}

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**15, 10**15).map(str),
    st.sampled_from(["0", "-0", "1e-4", "1e12", "nan", "inf", "-inf", "0.05", "2", "1e308"]),
)
texts = st.text(alphabet=st.characters(blacklist_categories=("Cs",),
                                       blacklist_characters="\x00"), max_size=12)


@st.composite
def value_for(draw, action: argparse.Action) -> str:
    if action.choices is not None and draw(st.booleans()):
        return draw(st.sampled_from(sorted(map(str, action.choices))))
    if action.dest == "change" and draw(st.booleans()):
        return f"{draw(numbers)}:{draw(st.sampled_from(['beta', 'mass', 'b', 'x']))}" \
               f"={draw(numbers)}"
    return draw(st.one_of(numbers, texts))


@st.composite
def argvs(draw, tmp: Path) -> list[str]:
    name = draw(st.sampled_from(sorted(SUBPARSERS)))
    parser = SUBPARSERS[name]
    actions = [a for a in parser._actions if a.dest != "help"]
    argv = [name]
    for a in actions:
        if not a.option_strings:  # a positional: sometimes a real choice, sometimes not
            argv.append(draw(value_for(a)))
    options = [a for a in actions if a.option_strings]  # none: a parser of actions (rac fmu)
    for a in draw(st.lists(st.sampled_from(options), max_size=5)) if options else ():
        flag = a.option_strings[0]
        if a.nargs == 0:
            argv.append(flag)
        elif flag in ("--out", "--log"):
            argv += [flag, str(tmp / draw(st.sampled_from(["new", "new/", "file", "old"])))]
        elif flag in ("--config", "--waypoints", "--trace"):
            argv += [flag, str(tmp / draw(st.sampled_from(["cfg.toml", "wp.csv", "bin",
                                                            "missing", "x.log", "x.txt"])))]
        else:
            argv += [flag, draw(value_for(a))]
    return argv


def _tmp(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("fuzz")
    (tmp / "file").write_text("not a directory")
    (tmp / "old").mkdir()
    (tmp / "old" / "run.json").write_text('{"complete": true}')
    (tmp / "cfg.toml").write_text("[loop]\nrate_hz = 500.0\n")
    (tmp / "wp.csv").write_text("0,0\n0.5,0.01\n1,0\n")
    (tmp / "bin").write_bytes(bytes(range(256)))
    return tmp


def test_only_documented_errors_escape_the_parsers_and_their_checks(tmp_path_factory) -> None:
    tmp = _tmp(tmp_path_factory)
    seen: dict[str, int] = {}

    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
    @given(argv=argvs(tmp))
    def check(argv: list[str]) -> None:
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                args = PARSER.parse_args(argv)
        except SystemExit as exc:
            assert exc.code in (0, 2), (argv, err.getvalue())
            seen["parse error"] = seen.get("parse error", 0) + 1
            return
        try:
            PREPARE[argv[0]](args)
        except BenchError as exc:
            assert str(exc) and getattr(exc, "exit_code", 2) in (2, 6, 7), argv
            seen["bench error"] = seen.get("bench error", 0) + 1
        else:
            seen["accepted"] = seen.get("accepted", 0) + 1
        # nothing was created by the checks: a run directory appears only when a run starts
        assert sorted(p.name for p in tmp.iterdir()) == sorted(
            ["file", "old", "cfg.toml", "wp.csv", "bin"]), argv

    check()
    assert set(seen) == {"parse error", "bench error", "accepted"}, seen  # all three reached


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.one_of(st.binary(max_size=200), texts.map(str.encode),
                      st.builds(lambda k, v: f"[loop]\n{k} = {v}\n".encode(),
                                st.sampled_from(["rate_hz", "safe_command", "x"]), numbers)))
def test_the_config_loader_on_any_file_gives_a_config_or_a_config_error(tmp_path_factory,
                                                                        data) -> None:
    p = tmp_path_factory.mktemp("cfg") / "bench.toml"
    p.write_bytes(data)
    try:
        cfg = load_config(p)
    except ConfigError as exc:
        assert str(exc).startswith(f"{p}: ")  # names the file, then what is wrong
    else:
        assert math.isfinite(cfg.loop.dt)
