"""`rac identify`: the multiple-shooting fit recovers a plant that is not its data sheet, says
what it cannot see, and writes a fragment --config takes (bench.identify, bench.excite)."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from bench.config import load_config
from bench.excite import Design
from bench.identify import (
    FIT_PARAMS,
    Record,
    _covariance,
    correlation_time,
    fit,
    segments,
    toml_fragment,
)
from bench.logfile import read_csv
from bench.offline import RunSpec, run_offline
from bench.robustness import config_for
from sim_bus.params import PlantParams

#: The bench that is not its data sheet: several parameters off at once, and a position
#: sensor with noise besides its 1 um quantisation (pressure noise 0.05 bar: the default).
TRUE = {"eta": 2.8e-7, "beta": 1.3e9, "b": 520.0,
        "friction": {"coulomb": 40.0, "static": 55.0},
        "block": {"laminar": 1.4e9, "turbulent": 4.5e13},
        "valve": {"natural_frequency_hz": 120.0, "damping": 0.8}, "leakage": 3.0e-13,
        "sensors": {"position_noise_std": 0.5e-6}}


def excite_record(design: Design, duration: float, plant: dict = TRUE, seed: int = 3
                  ) -> tuple[Record, PlantParams]:
    """What `rac excite` records on that plant: (record, true parameters)."""
    cfg = config_for({"plant": plant, **design.config_table()})
    spec = RunSpec(plant="full", controller="pid", trajectory=design.trajectory(),
                   duration=duration, gains="full", seed=seed, dither=design.dither())
    return Record.from_log(run_offline(cfg, spec).log.to_log()), cfg.plant


def data_sheet() -> PlantParams:
    return load_config().plant


def test_segments_tile_the_record_after_the_skip() -> None:
    assert segments(1000, 200, 150) == [(150, 350), (350, 550), (550, 750), (750, 950)]
    assert segments(951, 200, 150)[-1] == (750, 950)  # k1 is a row of the record
    assert segments(300, 200, 150) == []


def test_a_direction_the_data_do_not_see_has_infinite_variance() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(200, 1))
    jac = np.hstack([a, 2.0 * a, rng.normal(size=(200, 1))])  # columns 0, 1: one direction
    std, corr = _covariance(jac, 200.0, 200)
    assert math.isinf(std[0]) and math.isinf(std[1])
    assert math.isfinite(std[2]) and 0.05 < std[2] < 0.1  # 1/sqrt(200) = 0.071
    assert corr[2, 2] == 1.0


def test_correlation_time_of_white_and_of_smoothed_noise() -> None:
    rng = np.random.default_rng(1)
    white = rng.normal(size=(3, 5000))
    assert correlation_time(white) < 1.3
    smooth = np.apply_along_axis(lambda x: np.convolve(x, np.ones(10) / 10, "same"), 1, white)
    assert 8.0 < correlation_time(smooth) < 12.0  # a 10-sample moving average: tau = 10


@pytest.mark.slow  # 20-40 s; fast cousins fit eta and b: the CLI and the CAN-trace tests
def test_fit_recovers_flow_gain_bulk_modulus_and_friction_within_10_percent() -> None:
    """Four parameters off by 10-33 % at once, fitted from 1 s of the excitation (the others
    at their true values: this checks the fit, the slow test the whole list)."""
    rec, true = excite_record(Design(), 2.0)
    names = ("eta", "beta", "b", "friction.coulomb")
    base = data_sheet()
    for n in PlantParams.param_names():
        if n not in names and n != "sensors.position_noise_std":
            base = base.with_value(n, true.get(n))
    res = fit(rec.head(1.5), base, names, skip_s=0.5)
    assert set(res.identifiable) == set(names)
    for n in names:
        assert abs(res.values[n] / true.get(n) - 1.0) < 0.10, (n, res.values[n], true.get(n))
        assert abs(res.start[n] / true.get(n) - 1.0) > 0.09  # it had something to find
    assert res.rms["y"] < 0.1 * res.rms_start["y"]
    # the fragment: identifiable values set, loadable by --config, values as fitted
    table = tomllib.loads(toml_fragment(res, "test"))
    assert table["plant"]["eta"] == pytest.approx(res.values["eta"], rel=1e-5)
    assert table["plant"]["friction"]["coulomb"] == pytest.approx(
        res.values["friction.coulomb"], rel=1e-5)


def test_fragment_comments_out_what_is_not_identifiable(tmp_path) -> None:
    rec, _ = excite_record(Design(), 1.5)
    res = fit(rec.head(1.1), data_sheet(), ("eta", "leakage"), skip_s=0.5, max_nfev=8)
    assert "leakage" not in res.identifiable
    text = toml_fragment(res, "test")
    assert "# leakage = 2e-13  # not identifiable from this run" in text
    path = tmp_path / "identified.toml"
    path.write_text(text)
    cfg = load_config(path)
    assert cfg.plant.leakage == data_sheet().leakage
    if "eta" in res.identifiable:
        assert cfg.plant.eta == pytest.approx(res.values["eta"], rel=1e-5)


def test_excite_then_identify_on_the_command_line(tmp_path, capsys) -> None:
    """`rac excite` on a plant changed with --change, then `rac identify` on its run: the
    fragment, report, figure and json are written and the fragment loads with --config."""
    from bench.cli.main import main

    run = tmp_path / "excite"
    assert main(["excite", "--duration", "1.5", "--out", str(run), "--no-plots",
                 "--change", "0:eta=2.8e-7", "--change", "0:b=520"]) == 0
    assert (run / "log.csv").is_file() and (run / "excite.json").is_file()
    out = tmp_path / "fit" / "plant.toml"
    assert main(["identify", str(run), "--params", "eta,b", "--max-seconds", "0.6",
                 "--out", str(out)]) == 0
    for suffix in (".toml", ".md", ".png", ".json"):
        assert out.with_suffix(suffix).is_file()
    report = out.with_suffix(".md").read_text()
    assert "| eta |" in report and "2.8e-07" in report  # the 'true' column from run.json
    cfg = load_config(out)
    assert cfg.plant.eta == pytest.approx(2.8e-7, rel=0.02)
    printed = capsys.readouterr().out
    assert "Identifiable from this run: eta" in printed
    assert "Commands: each command acts at its sample." in printed  # latency 0 (meta.json)
    # the experiment for the bench: its reference as a fragment over the bench's config,
    # and the identified plant over both
    bench = tmp_path / "bench.toml"
    bench.write_text("[supervisor]\nstale_ticks = 7\n")
    cfg = load_config([bench, run / "excite.toml", out])
    assert cfg.reference.trajectory == "multisine" and cfg.supervisor.stale_ticks == 7
    assert cfg.reference.params["multisine"] == Design().config_table()["reference"][
        "params"]["multisine"]
    assert cfg.plant.eta == pytest.approx(2.8e-7, rel=0.02)
    header = (run / "excite.toml").read_text().splitlines()[1]
    assert "rac run --config BENCH.toml --config excite.toml --controller pid" in header
    assert f"--dither {Design().dither_v:g} --dither-seed 0" in header


def test_excite_refuses_a_design_that_leaves_the_stroke() -> None:
    from bench.errors import ConfigError

    with pytest.raises(ConfigError, match="end stops"):
        Design(y_max=0.16).check(0.33, 10.0)
    with pytest.raises(ConfigError, match="dither"):
        Design(dither_v=1.0).check(0.33, 10.0)


@pytest.mark.slow
def test_the_excitation_identifies_the_bench_within_10_percent() -> None:
    """Every parameter of the issue's list off at once, position noise and quantisation, the
    pressures' noise: each parameter the fit calls identifiable is within 10 % of the truth,
    and the excitation makes at least these identifiable (measured: docs/commissioning.md)."""
    rec, true = excite_record(Design(), 3.0)
    res = fit(rec, data_sheet(), FIT_PARAMS, skip_s=0.5)
    errors = {n: res.values[n] / true.get(n) - 1.0 for n in FIT_PARAMS}
    for n in res.identifiable:
        assert abs(errors[n]) < 0.10, (n, errors)
    assert {"eta", "beta", "b", "friction.coulomb", "block.turbulent",
            "valve.natural_frequency_hz", "valve.damping"} <= set(res.identifiable), (
        res.identifiable, res.rel_std_all)
    assert res.rms["y"] < 2e-6 and res.rms["p1"] < 0.1e5  # the noise level, not a bias


@pytest.mark.slow
def test_the_paper_sine_leaves_all_but_the_flow_gain_and_bulk_modulus_unidentified() -> None:
    """The paper's single sine (10 mm, 10 rad/s, no dither), position only (what the paper's
    adaptation sees): eta, and beta through the loop's own noise response, are identifiable,
    nothing else (measured: docs/commissioning.md); the fit says so rather than pretend."""
    rec, true = excite_record(Design(design="paper-sine"), 4.0)
    res = fit(rec, data_sheet(), FIT_PARAMS, skip_s=0.5, channels=("y",))
    assert "eta" in res.identifiable and set(res.identifiable) <= {"eta", "beta"}, (
        res.identifiable, res.rel_std_all)
    for n in res.identifiable:
        assert abs(res.values[n] / true.get(n) - 1.0) < 0.10


def test_a_can_trace_is_read_as_the_loop_saw_it_and_fitted(tmp_path) -> None:
    """A run whose commands act 0.5 ms after their sample (an on-arrival valve), its frames as
    the bus carries them (the DBC's resolution, the tank pressure every 10th tick, PRES_FB
    then POS_FB, stamped when each frame is through at 1 Mbit/s, the command when it reaches
    the valve), written with python-can's logger (.asc): the record read back is the run at
    that resolution with each command where it acted, and the fit of eta and b from it is
    within 10 %."""
    import can

    from bench.identify import load_record
    from bench.timing import loop_latency
    from dbc.codec import Codec

    arrival = 0.5e-3
    cfg = config_for({"plant": TRUE, **Design().config_table(),
                      "timing": {"valve_policy": "on-arrival"}})
    spec = RunSpec(plant="full", controller="pid", trajectory=Design().trajectory(),
                   duration=1.6, gains="full", seed=3, dither=Design().dither(),
                   latency=arrival, valve_policy="on-arrival")
    log = run_offline(cfg, spec).log.to_log()
    rec = Record.from_log(log, arrival, "on-arrival")
    assert rec.lag is not None and np.all(rec.lag[1:] == pytest.approx(arrival))
    timing = loop_latency(cfg)
    codec = Codec.load()
    path = tmp_path / "run.asc"
    logger = can.Logger(str(path))
    for k in range(len(log)):
        t = float(log["t"][k])
        if k % 10 == 0:
            frame = codec.encode("PRES_TANK_FB", {"tank_status": 0, "pt": float(log["pt"][k])})
            frame.timestamp = t + 0.1 * timing.feedback_s
            logger.on_message_received(frame)
        for msg, at in ((codec.encode_pressures(float(log["p1"][k]), float(log["p2"][k]),
                                                float(log["ps"][k])), 0.5 * timing.feedback_s),
                        (codec.encode_position(float(log["y"][k])), timing.feedback_s),
                        (codec.encode_valve_command(float(log["u"][k])), arrival)):
            msg.timestamp = t + at
            logger.on_message_received(msg)
    logger.stop()
    got = load_record(path, cfg)
    assert len(got) == len(rec) and got.valid is not None and got.valid.all()
    assert np.max(np.abs(got.y - rec.y)) <= 0.5e-7 + 1e-12  # 0.1 um steps
    assert np.max(np.abs(got.p1 - rec.p1)) <= 500.0 + 1e-6  # 1000 Pa steps
    assert np.max(np.abs(got.u - rec.u)) <= 0.25e-3 + 1e-9  # 0.5 mV steps
    assert got.lag is not None and np.allclose(got.lag[1:], arrival, atol=1e-6)
    assert np.allclose(got.t, rec.t - rec.t[0], atol=1e-6)
    base = cfg.plant.with_value("eta", data_sheet().eta).with_value("b", data_sheet().b)
    res = fit(got.head(1.1), base, ("eta", "b"), skip_s=0.5, max_nfev=20)
    for n in ("eta", "b"):
        assert n in res.identifiable and abs(res.values[n] / cfg.plant.get(n) - 1.0) < 0.10


def test_valve_input_places_each_command_where_it_acted() -> None:
    """next-cycle: from the first sample instant at or after its arrival; on-arrival: from its
    arrival, the one before held until then (several in one tick: the last, from the first's
    instant); before the first command, u0."""
    from bench.identify import valve_input

    dt = 1e-3
    tau = np.arange(5) * dt
    u = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    got, lag = valve_input(tau, tau + 0.4e-3, u, "next-cycle", dt)
    assert got.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0] and not lag.any()
    got, lag = valve_input(tau, tau, u, "next-cycle", dt)  # arriving at its sample instant
    assert got.tolist() == u.tolist() and not lag.any()
    got, lag = valve_input(tau, tau + 0.4e-3, u, "on-arrival", dt)
    assert got.tolist() == u.tolist() and lag == pytest.approx([0.4e-3] * 5)
    late = np.array([0.4, 2.3, 2.6, 3.4, 4.4]) * dt  # command 1 late, 2 in the same tick
    got, lag = valve_input(tau, late, u, "next-cycle", dt)
    assert got.tolist() == [0.0, 1.0, 1.0, 3.0, 4.0]
    got, lag = valve_input(tau, late, u, "on-arrival", dt)
    assert got.tolist() == [1.0, 1.0, 3.0, 4.0, 5.0]
    assert lag == pytest.approx([0.4e-3, 0.0, 0.3e-3, 0.4e-3, 0.4e-3])


def test_segments_span_valid_rows_only() -> None:
    valid = np.ones(30, dtype=bool)
    valid[14] = False  # a gap: row 14 is not one tick after row 13 (or a stale sample)
    assert segments(30, 5, 2) == [(2, 7), (7, 12), (12, 17), (17, 22), (22, 27)]
    assert segments(30, 5, 2, valid) == [(2, 7), (7, 12), (17, 22), (22, 27)]


@pytest.mark.slow  # 30 s: a 2.5 s run on the bus and three fits
def test_a_run_on_the_bus_is_identified_from_its_trace_and_from_its_log(
        tmp_path, monkeypatch) -> None:
    """`rac run --trace` in real time against `rac sim` on the plant off its data sheet (both
    nodes in virtual time on python-can's `virtual` bus, the valve taking each command at
    its next cycle: a tick after its sample), the excitation's multisine and dither: eta and
    b come back within 10 % from the .blf trace and from log.csv with its meta.json. Taken
    as acting at its sample, each command a tick early, the fit misses b (measured: 5x, at 36 um
    and 0.9 bar residual RMS against 0.7 um and 0.055 bar)."""
    import dataclasses

    from bench.cli.run import write_meta
    from bench.identify import load_record
    from bench.trace import CanTrace
    from tests.support.virtual_bench import run_options, virtual_bench

    design = Design()
    cfg = config_for(design.config_table())  # the controller's: the data sheet
    sim_cfg = dataclasses.replace(cfg, plant=config_for({"plant": TRUE}).plant)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    opts = dataclasses.replace(run_options(2.5, "pid", "bench"), dither=design.dither())
    with virtual_bench(monkeypatch, sim_cfg, plant="full", tag="test-ident") as vb:
        trace = CanTrace(run_dir / "trace.blf")
        node = vb.controller(cfg, opts, run_dir, trace=trace.record)
        node.run()
        trace.close()
    assert node.result.ticks == 2500 and node.sup.fault.name == "NONE", node.sup.message
    assert write_meta(run_dir, cfg, opts, node)
    # the rest of the plant as it is (the fit of eta and b alone, as in the trace test above)
    base = sim_cfg.plant.with_value("eta", cfg.plant.eta).with_value("b", cfg.plant.b)
    for source in (run_dir / "trace.blf", run_dir):
        rec = load_record(source, cfg)
        assert rec.valid is not None and rec.valid[1:].mean() > 0.99
        res = fit(rec.head(2.2), base, ("eta", "b"), skip_s=1.0, max_nfev=20)
        for n in ("eta", "b"):
            assert n in res.identifiable, (source, res.rel_std)
            assert abs(res.values[n] / sim_cfg.plant.get(n) - 1.0) < 0.10, (source, res.values)
    early = Record.from_log(read_csv(run_dir / "log.csv"))  # each command at its sample
    res = fit(early.head(2.2), base, ("eta", "b"), skip_s=1.0, max_nfev=20)
    assert abs(res.values["b"] / sim_cfg.plant.b - 1.0) > 0.5, res.values
