"""The robustness suite's rule for the auto-tuned PID column (the runs themselves are a command,
`rac robustness`, not a test)."""

from __future__ import annotations

import json
from typing import Any

import pytest

from bench import robustness
from bench.robustness import case_by_name, pick_tuned


@pytest.mark.parametrize(("tuned_rms", "shipped_rms", "picked"),
                         [(1.0, 2.0, "tuned"), (3.0, 2.0, "shipped"), (2.0, 2.0, "shipped")])
def test_pid_tuned_keeps_the_shipped_gains_where_they_do_better_over_the_whole_run(
        monkeypatch, tuned_rms, shipped_rms, picked) -> None:
    gains = {"kp": 1.0}
    runs: list[tuple[float, Any]] = []

    def run_one(case, controller, latency, duration=10.0, extra=None):
        runs.append((duration, extra))
        return {"rms_um": tuned_rms if extra else shipped_rms}

    monkeypatch.setattr(robustness, "tune_pid", lambda case, latency: ({"pid": gains}, 0.5))
    monkeypatch.setattr(robustness, "run_one", run_one)
    out = pick_tuned(case_by_name("moves"), 1e-3, 10.0)
    assert [d for d, _ in runs] == [10.0, 10.0]  # both judged on the whole run
    assert out["rms_um"] == min(tuned_rms, shipped_rms)
    assert out["tuned"] == (gains if picked == "tuned" else "shipped")
    assert out["tuning_rms_um"] == 0.5


def test_rac_robustness_keeps_every_run_record(tmp_path, capsys) -> None:
    """--out follows the run-record rules: a parent gets one timestamped run per call, with
    run.json complete; a run directory is not replaced without --overwrite (exit 2)."""
    from bench.cli.main import main
    from bench.records import read_record

    args = ["robustness", "--controllers", "pid", "--cases", "nominal", "--latencies", "0",
            "--jobs", "1"]
    parent = tmp_path / "rob"
    assert main([*args, "--out", f"{parent}/"]) == 0
    assert main([*args, "--out", str(parent)]) == 0
    runs = sorted(p for p in parent.iterdir() if p.name != "latest")
    assert len(runs) == 2
    for run in runs:
        rec = read_record(run)
        assert rec is not None and rec["complete"] and rec["kind"] == "robustness"
        assert json.loads((run / "results.json").read_text())[0]["case"] == "nominal"
        assert (run / "robustness.md").is_file() and (run / "robustness.png").is_file()
    assert main([*args, "--out", str(runs[0])]) == 2
    assert "holds a run already" in capsys.readouterr().err


def test_rac_robustness_reuses_an_earlier_run_for_the_controllers_not_run_now(
        tmp_path, capsys) -> None:
    from bench.cli.main import main

    common = ["--cases", "nominal", "--latencies", "0", "--jobs", "1"]
    first, second = tmp_path / "pid", tmp_path / "arc"
    assert main(["robustness", "--controllers", "pid", *common, "--out", str(first)]) == 0
    pid_rms = json.loads((first / "results.json").read_text())[0]["rms_um"]
    assert main(["robustness", "--controllers", "arc", *common, "--reuse", str(first),
                 "--out", str(second)]) == 0
    rows = {r["controller"]: r for r in json.loads((second / "results.json").read_text())}
    assert set(rows) == {"arc", "pid"}
    assert rows["pid"]["reused"] is True and rows["pid"]["rms_um"] == pid_rms
    assert "reused" not in rows["arc"]
    text = (second / "robustness.md").read_text()
    assert "| case | arc | pid | arc/pid |" in text and "(not run now): pid." in text
    # a table without the rows asked for is refused before anything runs
    capsys.readouterr()
    assert main(["robustness", "--controllers", "arc", "--cases", "block 2x", "--latencies",
                 "0", "--reuse", str(first), "--out", str(tmp_path / "x")]) == 2
    assert "no row for pid in case 'block 2x'" in capsys.readouterr().err
