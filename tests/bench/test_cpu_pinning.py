"""--cpu of `rac sim` and `rac run`: parsing, and what the affinity step says (bench.rt)."""

from __future__ import annotations

import os
import uuid

import pytest

from bench import rt
from bench.cli import run as run_cli
from bench.cli.main import build_parser, main
from bench.errors import BusError

NO_SUCH_CPU = 999_999


class FakeAffinity:
    """os.sched_setaffinity / sched_getaffinity without touching the test process."""

    def __init__(self, cpus: set[int]) -> None:
        self.machine = cpus
        self.current = set(cpus)
        self.calls: list[list[int]] = []

    def set(self, pid: int, cpus: list[int]) -> None:
        self.calls.append(list(cpus))
        kept = set(cpus) & self.machine
        if not kept:
            raise OSError(22, "Invalid argument")
        self.current = kept

    def get(self, pid: int) -> set[int]:
        return set(self.current)


@pytest.fixture
def affinity(monkeypatch: pytest.MonkeyPatch) -> FakeAffinity:
    fake = FakeAffinity({0, 1})
    monkeypatch.setattr(rt.os, "sched_setaffinity", fake.set)
    monkeypatch.setattr(rt.os, "sched_getaffinity", fake.get)
    return fake


@pytest.mark.parametrize("command", ["sim", "run"])
def test_cpu_is_repeatable_and_defaults_to_none(command: str) -> None:
    parser = build_parser()
    assert parser.parse_args([command]).cpu == []
    assert parser.parse_args([command, "--cpu", "1", "--cpu", "0"]).cpu == [1, 0]


@pytest.mark.parametrize("command", ["sim", "run"])
@pytest.mark.parametrize("text", ["-1", "one", "1.5", ""])
def test_cpu_that_is_not_a_cpu_number_is_an_argparse_error(
    command: str, text: str, capsys: pytest.CaptureFixture
) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, "--cpu", text])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--cpu" in err and "expected a CPU number" in err and "Traceback" not in err


def test_set_affinity_reports_what_it_pinned(affinity: FakeAffinity) -> None:
    step = rt.set_affinity([1, 1])
    assert step == rt.RtStep("affinity", True, "CPUs [1]")
    assert affinity.calls == [[1]]
    step = rt.set_affinity([0, 7])
    assert step.ok and step.detail == "CPUs [0]; of [0, 7] asked, the rest are not available"


def test_set_affinity_refused_names_the_cpus_and_where_the_process_stays(
    affinity: FakeAffinity,
) -> None:
    step = rt.set_affinity([7])
    assert not step.ok
    assert step.detail == "CPUs [7] refused: Invalid argument; it stays on CPUs [0, 1]"
    assert "affinity: no (CPUs [7] refused" in rt.describe([step])


def test_setup_realtime_uses_the_same_affinity_step(
    affinity: FakeAffinity, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(rt.os, "sched_setscheduler", lambda *a: None)
    monkeypatch.setattr(rt, "_libc", lambda: None)
    steps = {s.what: s for s in rt.setup_realtime(cpus=(1,), lock_memory=False)}
    assert steps["affinity"] == rt.RtStep("affinity", True, "CPUs [1]")


def _sim_argv(*extra: str) -> list[str]:
    channel = f"test-cpu-{uuid.uuid4().hex[:8]}"
    return ["sim", "--interface", "virtual", "--channel", channel, "--plant", "control",
            "--duration", "0.005", *extra]


@pytest.mark.realtime
def test_rac_sim_pins_and_says_so(affinity: FakeAffinity, capsys: pytest.CaptureFixture
                                  ) -> None:
    assert main(_sim_argv("--cpu", "1")) == 0
    err = capsys.readouterr().err
    assert "rac sim: affinity: ok (CPUs [1])" in err and "rac sim: done" in err
    assert affinity.calls == [[1]]


@pytest.mark.realtime
def test_rac_sim_on_a_cpu_this_machine_lacks_says_why_and_runs_unpinned(
    capsys: pytest.CaptureFixture,
) -> None:
    before = os.sched_getaffinity(0)
    assert main(_sim_argv("--cpu", str(NO_SUCH_CPU))) == 0  # the real call: refused
    err = capsys.readouterr().err
    assert f"rac sim: affinity: no (CPUs [{NO_SUCH_CPU}] refused: Invalid argument" in err
    assert "Traceback" not in err and "rac sim: done" in err
    assert os.sched_getaffinity(0) == before


@pytest.mark.parametrize(("mode", "extra", "said"), [
    ("lockstep", [], "real-time set-up (lockstep: CPU affinity only): affinity: ok (CPUs [0])"),
    ("realtime", ["--no-rt"], "real-time set-up (--no-rt: CPU affinity only): affinity: ok"),
])
def test_rac_run_pins_in_lockstep_without_the_rest_of_the_real_time_set_up(
    mode: str, extra: list[str], said: str, affinity: FakeAffinity,
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture,
) -> None:
    def no_fifo(*args: object) -> None:
        raise AssertionError("SCHED_FIFO asked for")

    def no_bus(*args: object, **kw: object) -> None:
        raise BusError("no bus in this test")

    monkeypatch.setattr(rt.os, "sched_setscheduler", no_fifo)
    monkeypatch.setattr(run_cli, "setup_realtime", no_fifo)
    monkeypatch.setattr(run_cli, "open_bus", no_bus)
    assert main(["run", "--mode", mode, "--cpu", "0", *extra]) == 2  # stops at the bus
    err = capsys.readouterr().err
    assert said in err and "no bus in this test" in err
    assert affinity.calls == [[0]]


def test_rac_run_without_cpu_pins_nothing_in_lockstep(
    affinity: FakeAffinity, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture,
) -> None:
    def no_bus(*args: object, **kw: object) -> None:
        raise BusError("no bus in this test")

    monkeypatch.setattr(run_cli, "open_bus", no_bus)
    assert main(["run", "--mode", "lockstep"]) == 2
    assert "affinity" not in capsys.readouterr().err and affinity.calls == []
