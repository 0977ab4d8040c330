"""Run directories keep every run's record (bench/records.py, `rac runs`, `rac report`)."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import bench.cli.run
import bench.cli.simulate
from bench.cli.main import main
from bench.config import config_from_table, load_config
from bench.errors import BenchError
from bench.logfile import read_csv
from bench.logwriter import read_bin
from bench.records import (
    RUN_NAME,
    list_runs,
    prune,
    read_record,
    write_json,
)
from tests.support.tmpfs import on_tmpfs

REPO = Path(__file__).resolve().parents[2]
SIM = ["simulate", "--duration", "0.05", "--no-plots"]


def _sim(out: Path | str, *extra: str) -> int:
    return main([*SIM, "--out", str(out), *extra])


def _runs(parent: Path) -> list[Path]:
    return sorted(c for c in parent.iterdir() if RUN_NAME.match(c.name))


def test_two_runs_into_one_parent_give_two_complete_directories(tmp_path) -> None:
    parent = tmp_path / "runs"
    parent.mkdir()
    assert _sim(parent) == 0
    assert _sim(parent) == 0
    runs = _runs(parent)
    assert len(runs) == 2
    assert runs[0].name.endswith("-0001") and runs[1].name.endswith("-0002")
    for r in runs:
        assert read_record(r)["complete"] is True
        assert len(read_csv(r / "log.csv")) == 50
        assert (r / "summary.json").is_file() and (r / "meta.json").is_file()
    assert (parent / "latest").resolve() == runs[1].resolve()
    assert not [c for c in parent.iterdir() if c.name.startswith(".")]  # no staging left


def test_a_path_ending_in_a_slash_is_a_parent_and_is_made(tmp_path) -> None:
    assert _sim(f"{tmp_path / 'new'}/") == 0
    assert len(_runs(tmp_path / "new")) == 1


def test_a_run_into_an_existing_run_is_refused_before_anything_runs(tmp_path, monkeypatch,
                                                                     capsys) -> None:
    out = tmp_path / "one"
    assert _sim(out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def never(*args, **kwargs):
        raise AssertionError("ran although the directory holds a run")

    monkeypatch.setattr(bench.cli.simulate, "run_offline", never)
    monkeypatch.setattr(bench.cli.run, "open_bus", never)
    capsys.readouterr()
    assert _sim(out) == 2
    assert str(out) in capsys.readouterr().err
    assert main(["run", "--mode", "lockstep", "--duration", "1", "--log", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(out) in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


@pytest.mark.parametrize("command", ["run", "simulate", "demo", "compare"])
def test_an_existing_file_as_the_directory_is_refused(tmp_path, capsys, command) -> None:
    f = tmp_path / "afile"
    f.write_text("keep me")
    flag = "--log" if command == "run" else "--out"
    assert main([command, "--duration", "1", flag, str(f)]) == 2
    assert f"{f}: exists and is not a directory" in capsys.readouterr().err
    assert f.read_text() == "keep me"


def test_overwrite_replaces_the_whole_old_run(tmp_path) -> None:
    out = tmp_path / "one"
    assert _sim(out) == 0
    (out / "stale.txt").write_text("from the old run")
    assert _sim(out, "--overwrite") == 0
    assert not (out / "stale.txt").exists()
    assert read_record(out)["complete"] is True


def test_offline_output_on_a_full_disk_leaves_the_old_result_whole(tmp_path, monkeypatch,
                                                                    capsys) -> None:
    """ENOSPC injected into the report's write (a namespace tmpfs cannot be made to fill
    between the free-space check and the write): the old run stays as it was, no partial
    directory is left, exit 6."""
    out = tmp_path / "one"
    assert _sim(out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real = bench.cli.simulate.report

    def full(run_dir, plots=True, **kw):
        real(run_dir, plots, **kw)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(bench.cli.simulate, "report", full)
    capsys.readouterr()
    assert _sim(out, "--overwrite", "--seed", "4") == 6
    assert "No space left on device" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one"]


def test_the_record_holds_what_repeats_the_run(tmp_path) -> None:
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text("[reference]\nblend_s = 0.01\n")
    out = tmp_path / "one"
    assert main([*SIM, "--out", str(out), "--seed", "7", "--plant", "control",
                 "--config", str(cfg_file), "--change", "0.01:beta=1.5e9"]) == 0
    rec = read_record(out)
    assert rec["command"][1:] == [*SIM, "--out", str(out), "--seed", "7", "--plant",
                                  "control", "--config", str(cfg_file), "--change",
                                  "0.01:beta=1.5e9"]
    assert rec["seed"] == 7 and rec["plant"] == "control" and rec["controller"] == "rac"
    assert rec["changes"] == [[0.01, "beta", 1.5e9]]
    assert rec["version"] and rec["build"] and rec["host"] and rec["started_utc"]
    assert rec["native"] in (True, False)
    assert rec["git"] is None or len(rec["git"].split("+")[0]) == 40
    cfg = load_config(cfg_file)
    assert config_from_table(rec["config"], cfg.source) == cfg  # the whole effective config


def test_retention_removes_exactly_the_oldest_complete_runs(tmp_path) -> None:
    parent = tmp_path / "runs"
    names = [f"20261217T10000{i}Z-000{i}" for i in range(1, 7)]
    for i, name in enumerate(names):
        d = parent / name
        d.mkdir(parents=True)
        (d / "log.bin").write_bytes(b"\0" * 1000)
        write_json(d / "run.json", {"complete": i != 1, "started_utc": name})  # 2nd: killed
    (parent / "notes").mkdir()  # not a run of ours: never touched
    (parent / "notes" / "run.json").write_text('{"complete": true}')
    removed = prune(parent, keep_runs=3)
    assert [p.name for p in removed] == [names[0], names[2]]
    left = sorted(p.name for p in parent.iterdir())
    assert left == [names[1], *names[3:], "notes"]
    # by size: each run holds ~1 kB (run.json included); 2.5 kB keeps the newest two
    removed = prune(parent, keep_bytes=2500, protect=parent / names[5])
    assert [p.name for p in removed] == [names[3]]
    assert sorted(p.name for p in parent.iterdir()) == [names[1], names[4], names[5], "notes"]


def test_keep_runs_on_the_command_line(tmp_path) -> None:
    parent = tmp_path / "runs"
    for _ in range(3):
        assert _sim(f"{parent}/", "--keep-runs", "2") == 0
    runs = _runs(parent)
    assert [r.name[-4:] for r in runs] == ["0002", "0003"]


def _killed_demo(parent: Path) -> Path:
    """`rac demo` SIGKILLed once its log.bin has rows: the run directory it left."""
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli.main", "demo", "--duration", "60",
                             "--out", f"{parent}/"], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            bins = list(parent.glob("*/log.bin"))
            if bins and bins[0].stat().st_size > 0:
                break
            time.sleep(0.05)
        else:
            raise AssertionError("the demo wrote no log.bin")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    return bins[0].parent.resolve()  # not `latest`


def test_rac_runs_lists_every_run_and_a_killed_one_is_recovered(tmp_path, capsys) -> None:
    parent = tmp_path / "runs"
    assert _sim(f"{parent}/") == 0
    assert main(["compare", "--duration", "0.05", "--controllers", "rac,pid", "--out",
                 f"{parent}/"]) == 0
    killed = _killed_demo(parent)
    capsys.readouterr()
    assert main(["runs", str(parent), "--json"]) == 0
    runs = json.loads(capsys.readouterr().out)
    assert [r["kind"] for r in runs] == ["demo", "compare", "simulate"]  # newest first
    assert [r["complete"] for r in runs] == [False, True, True]
    assert runs[2]["duration_s"] > 0 and runs[2]["rms_second_half_um"] > 0
    assert runs[0]["ticks"] == len(read_bin(killed)) > 0
    assert main(["runs", str(parent)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and "INCOMPLETE" in lines[0] and "simulate" in lines[2]
    assert main(["runs", str(parent), "--incomplete", "--json"]) == 0
    assert [r["path"] for r in json.loads(capsys.readouterr().out)] == [str(killed)]

    assert not (killed / "log.csv").exists()
    assert main(["report", str(killed), "--no-plots"]) == 0
    assert len(read_csv(killed / "log.csv")) == len(read_bin(killed))
    assert (killed / "summary.json").is_file()
    assert read_record(killed)["recovered_rows"] == len(read_bin(killed))
    summary = json.loads((killed / "summary.json").read_text())
    assert summary["reason"] == "killed: recovered from log.bin"
    assert summary["controller"] == "arc" and summary["beta_true"] == 1.7e9  # the demo's default
    assert main(["runs", str(parent), "--kind", "demo"]) == 0
    assert "recovered" in capsys.readouterr().out


@pytest.mark.realtime  # the 0.3 s demo runs on the wall clock
def test_the_free_space_check_refuses_on_a_small_tmpfs_and_arms_when_it_fits(tmp_path) -> None:
    """A real tmpfs in a user namespace: 2 MiB cannot hold a 10 s run (`rac run` refuses with
    exit 7 before the bus opens, nothing written); 16 MiB holds a 0.3 s `rac demo`, which
    arms, runs and completes."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    script = textwrap.dedent(f"""
        import json, os, subprocess, sys
        rac = [sys.executable, "-m", "bench.cli.main"]
        run = subprocess.run([*rac, "run", "--interface", "virtual", "--duration", "10",
                              "--log", "{mnt}/runs/"], capture_output=True, text=True)
        listing = sorted(os.listdir("{mnt}"))
        print(json.dumps({{"rc": run.returncode, "err": run.stderr, "listing": listing}}))
    """)
    done = on_tmpfs(mnt, "2m", [sys.executable, "-c", script], cwd=REPO)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["rc"] == 7, out["err"]
    assert "MiB free, the run needs" in out["err"] and "nothing ran" in out["err"]
    assert out["listing"] == []

    script = textwrap.dedent(f"""
        import json, os, subprocess, sys
        rac = [sys.executable, "-m", "bench.cli.main"]
        demo = subprocess.run([*rac, "demo", "--duration", "0.3", "--out", "{mnt}/runs/"],
                              capture_output=True, text=True)
        latest = os.path.join("{mnt}", "runs", "latest")
        rec = json.load(open(os.path.join(latest, "run.json")))
        meta = json.load(open(os.path.join(latest, "meta.json")))["extra"]
        print(json.dumps({{"rc": demo.returncode, "err": demo.stderr[-2000:],
                          "complete": rec["complete"], "state": rec["final_state"],
                          "fault": rec.get("fault"),
                          "states": meta["transitions"],
                          "files": sorted(os.listdir(latest))}}))
    """)
    done = on_tmpfs(mnt, "16m", [sys.executable, "-c", script], cwd=REPO)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert any("-> RUNNING" in t for t in out["states"]), out  # armed: the check let it
    assert out["complete"] is True
    assert {"log.csv", "log.bin", "meta.json", "summary.json"} <= set(out["files"])
    if out["rc"] == 0:
        assert out["state"] == "SAFE"
    else:  # a loaded machine may not hold the 0.3 s on the wall clock: a timing fault, exit 4
        assert out["rc"] == 4 and out["state"] == "FAULT", out["err"]
        assert out["fault"] in ("RX_JITTER", "RX_TIMEOUT", "OVERRUN"), out


def test_listing_one_run_directory(tmp_path) -> None:
    out = tmp_path / "one"
    assert _sim(out) == 0
    runs = list_runs(out)
    assert len(runs) == 1 and runs[0]["path"] == str(out) and runs[0]["complete"]


def test_config_table_round_trips_the_defaults() -> None:
    from bench.records import config_table

    cfg = load_config()
    assert config_from_table(config_table(cfg), cfg.source) == cfg


def test_the_systemd_unit_runs_into_a_parent_with_retention() -> None:
    """Each `systemctl start` gets its own run directory (it used to replace /var/lib/rac/run)."""
    import shlex

    from bench.cli.main import build_parser

    text = (REPO / "deploy" / "rac-controller.service").read_text()
    joined = text.replace("\\\n", " ")
    line = next(x for x in joined.splitlines() if x.startswith("ExecStart="))
    argv = shlex.split(line.removeprefix("ExecStart="))
    assert argv[0].endswith("/rac")
    args = build_parser().parse_args(argv[1:])
    assert args.command == "run" and args.log.endswith("/") and args.keep_gib > 0
    assert f"StateDirectory={Path(args.log).parts[3]}" in text  # /var/lib/<it>/...


def test_a_live_run_with_overwrite_removes_the_old_run_before_it_starts(tmp_path) -> None:
    from bench.records import LiveRun

    old = tmp_path / "one"
    old.mkdir()
    (old / "log.csv").write_text("t\n0\n")
    (old / "stale.txt").write_text("from the old run")
    with pytest.raises(BenchError, match="holds a run already"):
        LiveRun(old, overwrite=False, n_ticks=10, n_columns=3, report=False)
    live = LiveRun(old, overwrite=True, n_ticks=10, n_columns=3, report=False)
    assert (old / "stale.txt").exists()  # nothing happens until the run starts
    path = live.start("run", load_config(), ["rac", "run"])
    assert path == old.resolve() and sorted(p.name for p in old.iterdir()) == ["run.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one"]


def test_retention_runs_before_the_free_space_check(tmp_path, monkeypatch) -> None:
    """A 10 MiB disk holding three old 2.5 MiB runs has no room for a run that needs 4.8 MiB;
    with --keep-runs 1 the two oldest go first and the run arms."""
    import shutil as sh

    from bench.records import LiveRun, NoSpaceError, bytes_needed, dir_bytes

    parent = tmp_path / "runs"
    for i in range(1, 4):
        d = parent / f"20261217T10000{i}Z-000{i}"
        d.mkdir(parents=True)
        with open(d / "log.bin", "wb") as f:
            f.truncate(5 << 19)  # 2.5 MiB (sparse: the disk below is the model's)
        write_json(d / "run.json", {"complete": True})
    capacity = 10 << 20
    usage = sh.disk_usage(tmp_path)
    monkeypatch.setattr("bench.records.shutil.disk_usage", lambda p: usage._replace(
        free=capacity - dir_bytes(parent)))
    assert bytes_needed(1000, 24) > capacity - dir_bytes(parent)
    with pytest.raises(NoSpaceError):
        LiveRun(f"{parent}/", overwrite=False, n_ticks=1000, n_columns=24, report=True)
    assert len(_runs(parent)) == 3  # refused: nothing removed without a retention setting
    LiveRun(f"{parent}/", overwrite=False, n_ticks=1000, n_columns=24, report=True,
            keep_runs=1)
    assert [r.name[-4:] for r in _runs(parent)] == ["0003"]
