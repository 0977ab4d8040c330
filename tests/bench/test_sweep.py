"""`rac sweep` and `rac tune`: the spec's expansion, resuming, the local and the Dask engine's
identical tables, and tuned gains that do not lose to the shipped ones on their cases."""

from __future__ import annotations

import json
import math

import pytest

from bench.config import load_config
from bench.errors import ConfigError
from bench.sweep import expand, journal_path, key, read_table, run_sweep, table_format
from bench.tune import cases, toml_fragment, tune, uncertainty

SPEC = {"duration": 0.8, "controller": "pid",
        "grid": {"controller": ["pid", "arc"], "block.scale": [0.5, 2.0]}}


def test_a_grid_runs_every_combination_in_order() -> None:
    runs = expand(SPEC)
    assert [(r["controller"], r["block.scale"]) for r in runs] == [
        ("pid", 0.5), ("pid", 2.0), ("arc", 0.5), ("arc", 2.0)]
    assert [r["index"] for r in runs] == [0, 1, 2, 3]
    assert len({key(r) for r in runs}) == 4


def test_monte_carlo_is_deterministic_per_seed_and_crosses_the_grid() -> None:
    spec = {"grid": {"controller": ["pid", "rac"]},
            "monte_carlo": {"count": 3, "seed": 7,
                            "beta": {"dist": "loguniform", "low": 1e9, "high": 2e9},
                            "friction.coulomb": {"dist": "uniform", "low": 20, "high": 40}}}
    a, b = expand(spec), expand(spec)
    assert len(a) == 6 and a == b
    assert all(1e9 <= r["beta"] <= 2e9 and 20 <= r["friction.coulomb"] <= 40 for r in a)
    assert [r["beta"] for r in a[:3]] == [r["beta"] for r in a[3:]]  # same samples per point
    other = expand({**spec, "monte_carlo": {**spec["monte_carlo"], "seed": 8}})
    assert [r["beta"] for r in other] != [r["beta"] for r in a]


def test_a_bad_spec_is_refused_before_anything_runs() -> None:
    with pytest.raises(ConfigError, match="unknown name"):
        expand({"grid": {"nonsense": [1]}})
    with pytest.raises(ConfigError, match="run 0"):
        expand({"grid": {"beta": [-1.0]}})


def _fake(inputs):
    row = {k: v for k, v in inputs.items() if not k.startswith("_")}
    row["key"] = key(inputs)
    row.update(rms_um=float(inputs["index"]), max_um=0.0, max_u=0.0)
    return row


@pytest.mark.parametrize("name", ["results.csv", "results.parquet"])
def test_an_interrupted_sweep_resumes_without_rerunning_finished_runs(tmp_path, name) -> None:
    if name.endswith(".parquet"):
        pytest.importorskip("pyarrow")
    runs = expand(SPEC)
    table = tmp_path / name
    journal = journal_path(table, table_format(table))  # the CSV table itself, for CSV
    calls = []

    def dies_after_two(inputs):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(inputs["index"])
        return _fake(inputs)

    with pytest.raises(KeyboardInterrupt):
        run_sweep(runs, table, "local", 1, fn=dies_after_two)
    assert len(read_table(journal)) == 2
    assert journal == table or not table.exists()  # a Parquet table is written at the end
    again = []

    def counts(inputs):
        again.append(inputs["index"])
        return _fake(inputs)

    rows = run_sweep(runs, table, "local", 1, fn=counts)
    assert again == [2, 3] and [int(r["index"]) for r in rows] == [0, 1, 2, 3]
    # a finished table (either format) is a resume point: nothing reruns, the rows are equal
    assert run_sweep(runs, table, "local", 1, fn=counts) == rows and again == [2, 3]


@pytest.mark.slow
def test_the_local_pool_and_a_dask_cluster_give_identical_tables(tmp_path) -> None:
    pytest.importorskip("dask.distributed")
    runs = expand(SPEC)
    run_sweep(runs, tmp_path / "local.csv", "local", 2)
    run_sweep(runs, tmp_path / "dask.csv", "dask", 2)
    local = (tmp_path / "local.csv").read_text()
    assert local == (tmp_path / "dask.csv").read_text()
    rows = read_table(tmp_path / "local.csv")
    assert all(math.isfinite(float(r["rms_um"])) for r in rows.values())


def _identified(tmp_path):
    plant = tmp_path / "identified.toml"
    plant.write_text("[plant]\neta = 2.8e-7\nb = 520.0\n[plant.block]\nlaminar = 1.4e9\n")
    plant.with_suffix(".json").write_text(json.dumps({
        "identifiable": ["eta", "b"],
        "parameters": {"eta": {"rel_std": 0.001}, "b": {"rel_std": 0.01},
                       "block.laminar": {"rel_std": None}}}))
    return plant


@pytest.mark.slow
def test_tuned_pid_gains_do_not_lose_to_the_shipped_ones_on_their_cases(tmp_path) -> None:
    plant = _identified(tmp_path)
    box = uncertainty(plant)
    assert box.ranges["eta"][1] == pytest.approx(0.02)  # the floor
    assert box.ranges["b"][1] == pytest.approx(0.02)
    assert box.ranges["block.laminar"][1] == pytest.approx(0.3)  # not identified
    cs = cases(plant, box, samples=2)
    assert [c.name for c in cs] == ["identified", "sample 1", "sample 2"]
    result = tune("pid", plant, samples=1, duration=1.5, check_duration=1.5)
    worst = {w: max(v[w] for v in result["check"].values()) for w in ("shipped", "tuned")}
    assert worst["tuned"] <= worst["shipped"]
    frag = tmp_path / "tuned.toml"
    frag.write_text(toml_fragment(result, str(plant)))
    cfg = load_config(frag)
    assert cfg.pid["full"].kp == pytest.approx(result["gains"]["pid"]["full"]["kp"], rel=1e-5)


def test_a_gain_can_be_swept_and_changes_the_run() -> None:
    from bench.sweep import run_single

    runs = expand({"duration": 0.8, "grid": {"pid.full.kp": [3000.0, 12000.0]}})
    assert [r["pid.full.kp"] for r in runs] == [3000.0, 12000.0]
    a, b = (run_single(r) for r in runs)
    assert a["rms_um"] != b["rms_um"]
    assert run_single(runs[0]) == a  # deterministic
    with pytest.raises(ConfigError, match="unknown gain"):
        expand({"grid": {"pid.full.nonsense": [1.0]}})


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["arc", "rac"])
def test_tuned_arc_and_rac_gains_load_and_do_not_lose_on_their_cases(tmp_path,
                                                                       controller) -> None:
    from bench.robustness import KNOBS, SWEEPS, config_for

    plant = _identified(tmp_path)
    result = tune(controller, plant, samples=1, duration=1.0, check_duration=1.0)
    assert result["tuning_cost_um"] <= result["shipped_cost_um"]
    worst = {w: max(v[w] for v in result["check"].values()) for w in ("shipped", "tuned")}
    assert math.isfinite(worst["tuned"])
    # the fragment holds the better of the two on the check runs
    assert result["kept"] == ("tuned" if worst["tuned"] <= worst["shipped"] else "shipped")
    assert worst[result["kept"]] <= worst["shipped"]
    assert result["gains"] == (result["searched"] if result["kept"] == "tuned" else
                               {controller: {"full": {
                                   f: float(getattr(getattr(config_for({}), controller)["full"],
                                                    f))
                                   for f in result["searched"][controller]["full"]}}})
    frag = tmp_path / "tuned.toml"
    frag.write_text(toml_fragment(result, str(plant)))
    tuned = getattr(load_config(frag), controller)["full"]
    shipped = getattr(config_for({}), controller)["full"]  # the config's set: the start
    steps = {a * b for a in (1.0, *SWEEPS[0]) for b in (1.0, *SWEEPS[1])}
    for knob, fields in KNOBS[controller].items():
        for f in fields:
            assert getattr(tuned, f) == pytest.approx(result["gains"][controller]["full"][f],
                                                      rel=1e-5)
            if getattr(shipped, f):  # tuned = shipped x one factor per knob from the sweeps
                ratio = getattr(tuned, f) / getattr(shipped, f)
                assert any(ratio == pytest.approx(s, rel=1e-4) for s in steps), (knob, ratio)


def test_rac_tune_for_the_rac_writes_a_fragment_and_its_figure(tmp_path, capsys) -> None:
    from bench.cli.main import main

    plant = _identified(tmp_path)
    assert main(["tune", "--controller", "rac", "--plant", str(plant), "--samples", "1",
                 "--duration", "0.6", "--check-duration", "0.6"]) == 0
    out = tmp_path / "tuned-rac.toml"
    assert out.is_file() and out.with_suffix(".png").stat().st_size > 10_000
    assert "[rac.full]" in out.read_text()
    cfg = load_config(out)
    assert cfg.rac["full"].k > 0
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["tuning_cost_um"] <= report["shipped_cost_um"]
