"""The probe's commands (issue 12, findings 6 and 7): a clear message and a documented exit
code, never a traceback, and nothing run or opened when the input is wrong."""

from __future__ import annotations

import dataclasses
import json

import pytest

import bench.cli.run
from bench.cli.main import main
from bench.loop import LoopOptions
from bench.records import read_record

REPO_RUN = ["run", "--interface", "virtual", "--mode", "lockstep"]


def _exit(argv: list[str]) -> int:
    """main()'s code, or argparse's SystemExit code."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


@pytest.fixture
def no_bus(monkeypatch):
    def never(*args, **kwargs):
        raise AssertionError("the bus was opened")

    monkeypatch.setattr(bench.cli.run, "open_bus", never)


@pytest.mark.parametrize("argv", [
    ["simulate", "--duration", "inf"], ["simulate", "--duration", "1e12"],
    ["simulate", "--duration", "nan"], ["simulate", "--duration", "-1"],
    ["run", "--duration", "-1"], ["run", "--duration", "0"], ["run", "--duration", "nan"],
    ["run", "--duration", "inf"], ["demo", "--duration", "-1"],
    ["compare", "--duration", "0"], ["ctl", "arm", "--timeout", "-1"],
    ["run", "--rt-priority", "1000"], ["run", "--rt-priority", "0"],
    ["demo", "--rt-priority", "0"], ["demo", "--rt-priority", "100"],
    ["simulate", "--change", "nan:beta=1e9"], ["simulate", "--change", "0.2:beta=inf"],
    ["simulate", "--keep-runs", "0"], ["run", "--keep-gib", "nan"],
], ids=lambda a: " ".join(a))
def test_a_bad_argument_is_argparse_exit_2(argv, capsys, no_bus) -> None:
    assert _exit(argv) == 2
    err = capsys.readouterr().err
    assert "error: argument" in err and "Traceback" not in err


@pytest.mark.parametrize("command", ["simulate", "compare"])
def test_a_run_too_short_for_a_tick_is_refused(command, tmp_path, capsys) -> None:
    assert _exit([command, "--duration", "0.0001", "--out", str(tmp_path / "o")]) == 2
    assert "a run needs at least 2" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_an_unwritable_place_is_refused(tmp_path, capsys) -> None:
    assert _exit(["simulate", "--duration", "0.01", "--out", "/proc/no/such"]) == 2
    assert "cannot create /proc/no/such" in capsys.readouterr().err


def test_rac_run_refuses_a_bad_trace_and_a_file_log_before_the_bus_opens(tmp_path, capsys,
                                                                          no_bus) -> None:
    assert _exit([*REPO_RUN, "--trace", str(tmp_path / "x.txt"),
                  "--log", str(tmp_path / "r")]) == 2
    assert "--trace" in capsys.readouterr().err
    f = tmp_path / "f"
    f.write_text("")
    assert _exit([*REPO_RUN, "--log", str(f)]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def test_a_reference_beyond_the_stroke_is_refused_with_where_and_by_how_much(tmp_path,
                                                                              capsys) -> None:
    wp = tmp_path / "wp.csv"
    wp.write_text("0,0\n4,0.3\n8,0\n")  # +0.3 m: beyond the 0.165 m half stroke, slowly
    assert _exit(["simulate", "--waypoints", str(wp), "--duration", "8", "--out",
                  str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "leaves the stroke (+-165 mm" in err and "mm beyond" in err and "t = " in err


def test_the_spline_overshooting_its_points_is_refused(tmp_path, capsys) -> None:
    wp = tmp_path / "wp.csv"
    wp.write_text("0,0\n0.001,0.1\n1,0.1\n")  # gave y_d = 1.46e6 m: 0.59 m/s at 10 ms now
    assert _exit(["simulate", "--waypoints", str(wp), "--duration", "2", "--out",
                  str(tmp_path / "o")]) == 2
    assert "reference 'waypoints' asks for a velocity of" in capsys.readouterr().err
    wp.write_text("0,0\n1,0.05\n2,0.05\n3,0\n")  # slow, but the spline passes 50 mm
    assert _exit(["simulate", "--waypoints", str(wp), "--duration", "3", "--out",
                  str(tmp_path / "o")]) == 2
    assert "overshoots its points' range 0..50 mm at t = " in capsys.readouterr().err
    cfg = tmp_path / "stop.toml"
    cfg.write_text('[reference.params.waypoints]\nmethod = "stop"\n')  # no overshoot: runs
    assert _exit(["simulate", "--waypoints", str(wp), "--config", str(cfg), "--duration",
                  "3", "--out", str(tmp_path / "o"), "--no-plots"]) == 0


def test_waypoints_that_are_not_finite_are_refused(tmp_path, capsys) -> None:
    for bad in ("nan", "inf"):
        wp = tmp_path / "wp.csv"
        wp.write_text(f"0,0\n1,{bad}\n")
        assert _exit(["simulate", "--waypoints", str(wp), "--out", str(tmp_path / "o")]) == 2
        assert f"{wp}:2: time and position must be finite" in capsys.readouterr().err


@pytest.fixture
def one_run(tmp_path):
    out = tmp_path / "one"
    assert main(["simulate", "--duration", "0.05", "--no-plots", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize(("damage", "message"), [
    (lambda d: (d / "log.csv").write_text((d / "log.csv").read_text()[:-30]),
     "log.csv: the number of columns changed"),
    (lambda d: (d / "log.csv").write_text((d / "log.csv").read_text().splitlines()[0] + "\n"),
     "log.csv: a header and no rows"),
    (lambda d: (d / "log.csv").write_text(""), "log.csv: empty file"),
    (lambda d: (d / "meta.json").write_text("{"), "meta.json: not valid JSON"),
    (lambda d: (d / "meta.json").write_text("[1, 2]"), "meta.json: expected an object"),
    (lambda d: (d / "log.csv").write_bytes(b"\xff\xfe"), "log.csv"),
], ids=["truncated", "header-only", "zero-byte", "bad-json", "not-an-object", "binary"])
def test_rac_report_names_the_bad_file(one_run, capsys, damage, message) -> None:
    damage(one_run)
    capsys.readouterr()
    assert _exit(["report", str(one_run), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert message in err and str(one_run) in err and "Traceback" not in err


def test_a_run_without_feedback_says_what_happened(tmp_path, monkeypatch, capsys) -> None:
    """No simulator on the bus: exit 2, and meta.json and run.json say why (was "SAFE / NONE
    run ended")."""
    quick = dataclasses.replace(LoopOptions(), start_timeout_s=0.05)
    monkeypatch.setattr(bench.cli.run, "LoopOptions",
                        lambda **kw: dataclasses.replace(quick, **kw))
    log = tmp_path / "r"
    assert _exit(["run", "--interface", "virtual", "--channel", f"none-{tmp_path.name}",
                  "--no-rt", "--duration", "1", "--log", str(log)]) == 2
    assert "no valid POS_FB and PRES_FB within 0.05 s" in capsys.readouterr().err
    meta = json.loads((log / "meta.json").read_text())["extra"]
    assert meta["reason"].startswith("error: no valid POS_FB and PRES_FB")
    rec = read_record(log)
    assert rec["complete"] and rec["exit_code"] == 2 and "no valid POS_FB" in rec["error"]


def test_a_trace_that_cannot_be_written_is_an_error_and_no_run_directory(tmp_path,
                                                                         capsys) -> None:
    log = tmp_path / "r"
    assert _exit(["run", "--interface", "virtual", "--channel", f"tr-{tmp_path.name}", "--no-rt",
                  "--duration", "1", "--trace", "/proc/no/such.log", "--log", str(log)]) == 2
    err = capsys.readouterr().err
    assert "--trace /proc/no/such.log: cannot be written" in err and "Traceback" not in err
    assert not log.exists()


def test_a_reference_faster_than_the_valve_can_follow_is_refused(tmp_path, capsys) -> None:
    """0.01*sin(50 t): 0.5 m/s, beyond the 0.40 m/s of the full command (eqs. 2-4)."""
    cfg = tmp_path / "fast.toml"
    cfg.write_text("[reference]\nblend_s = 0.0\n[reference.params.paper-sine]\nomega = 50.0\n")
    assert _exit(["simulate", "--config", str(cfg), "--duration", "1", "--out",
                  str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "asks for a velocity of 0.5 m/s at t = 0 s, beyond the 0.4018 m/s" in err
    cfg.write_text("[reference]\nblend_s = 0.0\n[reference.params.paper-sine]\n"
                   "amplitude = 0.001\nomega = 700.0\n")  # 0.7 m/s, 490 m/s^2
    assert _exit(["simulate", "--config", str(cfg), "--duration", "1", "--out",
                  str(tmp_path / "o")]) == 2
    assert "asks for a velocity" in capsys.readouterr().err
    cfg.write_text("[reference]\nblend_s = 0.0\n[reference.params.paper-sine]\n"
                   "amplitude = 0.0003\nomega = 1300.0\n")  # 0.39 m/s but 507 m/s^2
    assert _exit(["simulate", "--config", str(cfg), "--duration", "1", "--out",
                  str(tmp_path / "o")]) == 2
    assert ("asks for an acceleration of -488.5 m/s^2 at t = 0.001 s, beyond the 405.9 m/s^2"
            in capsys.readouterr().err)
    cfg.write_text("[reference]\nblend_s = 0.0\n[reference.params.paper-sine]\n"
                   "amplitude = 0.0004\nomega = 1000.0\n")  # 0.4 m/s (inside), 400 m/s^2
    assert _exit(["simulate", "--config", str(cfg), "--duration", "0.05", "--no-plots",
                  "--out", str(tmp_path / "o")]) == 0
