"""A recorded lockstep run over an FMU plant, end to end: `rac sim --plant fmu:` equals the
offline full plant, the run's log.mf4 (units, meta, the CAN trace decodable with our DBC),
`rac report` on it, `rac convert` of its trace, and `rac resim` of its trace (docs/interop.md).

One run of `rac sim` + `rac run` (2 s in lockstep, in a private netns) serves every test.
"""

from __future__ import annotations

import json
import shutil

import can
import numpy as np
import pytest

from bench.cli.main import main
from bench.config import load_config
from bench.fmu_export import export_fmu
from bench.logfile import read_csv
from bench.mf4log import CHANNELS, read_mf4, units
from bench.offline import RunSpec, run_offline
from dbc.codec import DEFAULT_DBC, Codec
from tests.support.hil import sim_and_run

pytestmark = pytest.mark.integration
asammdf = pytest.importorskip("asammdf")  # the [mf4] extra (`make` installs it)
pytest.importorskip("fmpy")  # the [fmu] extra

DURATION = 2.0
BUS = ["--interface", "udp_multicast"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("interop")
    fmu = export_fmu(load_config(), tmp / "RacPlant.fmu", "full")
    run_dir, trace = tmp / "run", tmp / "trace.log"
    done = sim_and_run(
        [*BUS, "--mode", "lockstep", "--plant", f"fmu:{fmu}", "--seed", "0"],
        [*BUS, "--mode", "lockstep", "--gains", "full", "--duration", str(DURATION),
         "--log", str(run_dir), "--trace", str(trace), "--log-format", "both", "--no-report"],
        tmp,
    )
    assert done.returncode == 0, done.stdout + done.stderr + (tmp / "sim.err").read_text()
    assert "sim-exit 0" in done.stdout
    return tmp, run_dir, trace


def test_rac_sim_with_an_fmu_plant_in_lockstep_equals_the_offline_full_plant(recorded):
    _, run_dir, _ = recorded
    bus = read_csv(run_dir / "log.csv")
    off = run_offline(load_config(), RunSpec(plant="full", duration=DURATION, bus_frames=True,
                                             gains="full")).log.to_log()
    assert len(bus) == len(off) == round(DURATION * 1000)
    for col in ("y", "p1", "p2", "u", "theta1_hat"):
        scale = np.max(np.abs(off[col]))
        assert np.max(np.abs(bus[col] - off[col])) <= 1e-8 * scale, col  # the CSV's 10 digits


def test_the_runs_mf4_has_every_column_with_its_unit_the_meta_and_the_decodable_trace(
        recorded, tmp_path):
    _, run_dir, trace = recorded
    csv = read_csv(run_dir / "log.csv")
    mf4 = run_dir / "log.mf4"
    valve_id = Codec.load().frame("VALVE_CMD").frame_id
    n_cmd = sum(m.arbitration_id == valve_id for m in can.LogReader(str(trace)))
    with asammdf.MDF(str(mf4)) as mdf:  # asammdf itself, not our reader
        for name in csv.columns:
            if name == "t":
                continue
            sig = mdf.get(name, 0)  # group 0: the per-tick log (the CAN groups follow)
            assert sig.unit == CHANNELS[name][0] != "", name
            assert sig.comment == CHANNELS[name][1], name
            assert np.array_equal(sig.samples, csv[name], equal_nan=True) or np.allclose(
                sig.samples, csv[name], rtol=1e-9, equal_nan=True), name
        assert "<e name=\"controller\">rac</e>" in mdf.header.comment
        decoded = mdf.extract_bus_logging({"CAN": [(str(DEFAULT_DBC), 0)]})
        pos = decoded.get("CAN1.POS_FB.position")
        assert pos.unit == "m" and len(pos) >= len(csv)
        cmd = decoded.get("CAN1.VALVE_CMD.command")
        # every command of the trace: one a tick, one a re-sent tick, the safe one at the end
        assert cmd.unit == "V" and len(cmd) == n_cmd >= len(csv) + 1
        decoded.close()
    assert set(units(mf4)) >= set(csv.columns) - {"t"}
    log, meta = read_mf4(mf4)
    assert meta == json.loads((run_dir / "meta.json").read_text())
    assert log.columns == csv.columns

    # `rac report` on the MF4 alone gives the summary the CSV gives
    only = tmp_path / "mf4only"
    only.mkdir()
    for f in ("log.mf4", "meta.json"):
        shutil.copy(run_dir / f, only / f)
    both = tmp_path / "csv"
    both.mkdir()
    for f in ("log.csv", "meta.json"):
        shutil.copy(run_dir / f, both / f)
    assert main(["report", str(only), "--no-plots"]) == 0
    assert main(["report", str(both), "--no-plots"]) == 0
    a = json.loads((only / "summary.json").read_text())
    b = json.loads((both / "summary.json").read_text())
    assert a["rms_error_um"] == pytest.approx(b["rms_error_um"], rel=1e-9)
    assert a["rows"] == b["rows"] == len(csv)


def test_rac_convert_decodes_the_trace_with_our_dbc(recorded):
    tmp, _, trace = recorded
    out = tmp / "trace.mf4"
    assert main(["convert", str(trace), str(out)]) == 0
    with asammdf.MDF(str(out)) as mdf:
        p1 = mdf.get("CAN1.PRES_FB.p1")
        assert p1.unit == "Pa" and 30e5 < float(np.median(p1.samples)) < 40e5


def test_resim_with_the_recorded_controller_reproduces_its_commands_frame_for_frame(
        recorded, capsys):
    tmp, run_dir, trace = recorded
    out = tmp / "resim-same"
    assert main(["resim", str(trace), "--out", str(out), "--no-plots"]) == 0
    s = json.loads((out / "resim.json").read_text())
    assert s["identical"] and s["commands_differing"] == 0
    # a command a tick, one a re-sent tick (the simulator's timeout), the safe one at the end
    assert s["commands_recorded"] == s["commands_resim"] >= round(DURATION * 1000) + 1
    again = read_csv(out / "log.csv")
    rec = read_csv(run_dir / "log.csv")
    assert np.array_equal(again["u"], rec["u"])  # and the log's commands, tick for tick
    assert np.array_equal(again["state"], rec["state"])  # the supervisor's decisions
    assert "identical to the recorded ones" in capsys.readouterr().out


@pytest.mark.slow  # two more resims (~4 s each, more under load); the frame-for-frame one stays
@pytest.mark.parametrize("change", [["--controller", "pid"], ["--gains", "bench"]])
def test_resim_with_another_controller_or_gains_shows_the_difference(recorded, change):
    tmp, _, trace = recorded
    out = tmp / f"resim-{change[1]}"
    assert main(["resim", str(trace), "--out", str(out), *change]) == 0
    s = json.loads((out / "resim.json").read_text())
    assert not s["identical"]
    assert s["commands_differing"] > 1000 and s["max_abs_du_v"] > 0.1
    assert s["commands_recorded"] == s["commands_resim"]  # the same ticks, other commands
    rows = (out / "commands.csv").read_text().splitlines()
    assert len(rows) == s["commands_recorded"] + 1
    assert (out / "commands.png").stat().st_size > 10_000


def test_a_blf_copy_of_the_trace_converts_and_resimulates_alike(recorded):
    """The trace as a Vector .blf (python-can's writer): `rac convert` decodes it, and
    `rac resim` on it reproduces the recorded commands as on the candump .log."""
    tmp, _, trace = recorded
    blf = tmp / "trace.blf"
    with can.Logger(str(blf)) as out:
        for msg in can.LogReader(str(trace)):
            out.on_message_received(msg)
    assert main(["convert", str(blf), str(tmp / "blf.mf4")]) == 0
    with asammdf.MDF(str(tmp / "blf.mf4")) as mdf:
        assert mdf.get("CAN1.POS_FB.position").unit == "m"
    out_dir = tmp / "resim-blf"
    assert main(["resim", str(blf), "--out", str(out_dir), "--no-plots"]) == 0
    assert json.loads((out_dir / "resim.json").read_text())["identical"]


def test_rac_panel_log_reads_the_trace_rac_run_named_in_meta_json(recorded) -> None:
    """`rac run --trace` names its trace in meta.json; `rac panel --log DIR` reads it beside
    the log: the frame rates, the controller's timing windows, its estimates' bounds."""
    from bench.panel.hub import Hub
    from bench.panel.sources import load_run

    _, run_dir, trace = recorded
    meta = json.loads((run_dir / "meta.json").read_text())["extra"]
    assert meta["trace"] == str(trace.resolve())
    assert set(meta["estimate_bounds"]) == {"th1", "th2", "th3"}
    hub = Hub("log", live=False)
    load_run(run_dir, hub)
    assert hub.feed.count == round(DURATION * 1000)  # the log's rows
    assert hub.counters["trace"] == trace.name and hub.rates["VALVE_CMD"] > 0
    assert len(hub.windows["compute_s"]) == round(DURATION * 10)  # one window per 100 ms
    assert hub.est_labels == ["theta1_hat", "theta2_hat", "theta3_hat"]
