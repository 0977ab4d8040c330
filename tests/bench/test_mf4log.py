"""log.mf4 from `rac simulate` (``--log-format``, ``[log] format``), read back by asammdf
with every channel's unit, and `rac report` on it; the 1 kHz path loads none of the extras."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.cli.main import main
from bench.errors import ConfigError
from bench.logfile import LOG_COLUMNS, read_csv
from bench.mf4log import CHANNELS, read_mf4

asammdf = pytest.importorskip("asammdf")  # the [mf4] extra: `make` installs it

ROOT = Path(__file__).resolve().parents[2]


def test_every_log_column_has_a_unit_and_a_comment() -> None:
    from bench.loop import BUS_LOG_COLUMNS

    for name in {*LOG_COLUMNS, *BUS_LOG_COLUMNS}:
        unit, comment = CHANNELS[name]
        assert unit and comment, name


def test_rac_simulate_writes_log_mf4_alone_or_beside_the_csv(tmp_path) -> None:
    mf4_only, both = tmp_path / "mf4", tmp_path / "both"
    base = ["simulate", "--plant", "control", "--duration", "0.5", "--no-plots"]
    assert main([*base, "--out", str(mf4_only), "--log-format", "mf4"]) == 0
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('[log]\nformat = "both"\n')
    assert main([*base, "--out", str(both), "--config", str(cfg)]) == 0
    assert not (mf4_only / "log.csv").exists() and (mf4_only / "log.mf4").is_file()
    assert (both / "log.csv").is_file() and (both / "log.mf4").is_file()

    csv = read_csv(both / "log.csv")
    with asammdf.MDF(str(mf4_only / "log.mf4")) as mdf:
        assert {mdf.get(n, 0).unit for n in ("y", "y_d", "y_true")} == {"m"}
        for name in LOG_COLUMNS[1:]:
            sig = mdf.get(name, 0)
            assert sig.unit == CHANNELS[name][0], name
            assert np.allclose(sig.samples, csv[name], rtol=1e-9, equal_nan=True), name
    log, meta = read_mf4(mf4_only / "log.mf4")
    assert meta["extra"]["plant"] == "control"
    assert np.allclose(log["t"], csv["t"])
    # the report of the MF4-only run is the CSV run's (same run: deterministic)
    a = json.loads((mf4_only / "summary.json").read_text())
    b = json.loads((both / "summary.json").read_text())
    assert a["rms_error_um"] == pytest.approx(b["rms_error_um"], rel=1e-9)
    (mf4_only / "summary.json").unlink()
    assert main(["report", str(mf4_only), "--no-plots"]) == 0
    assert (mf4_only / "summary.json").is_file()


def test_a_bad_log_format_is_a_config_error(tmp_path) -> None:
    from bench.config import load_config

    cfg = tmp_path / "cfg.toml"
    cfg.write_text('[log]\nformat = "parquet"\n')
    with pytest.raises(ConfigError, match="format must be one of"):
        load_config(cfg)


def test_the_1khz_path_and_the_config_load_no_extra() -> None:
    """None of fmpy, pythonfmu, asammdf: but python-can's own ``import can`` loads asammdf
    where it is installed (can.io.mf4 tries it), so what counts is what ours add to that."""
    code = ("import sys; import can; extras = ('fmpy', 'pythonfmu', 'asammdf'); "
            "base = {m for m in sys.modules if m.split('.')[0] in extras}; "
            "import bench.loop, bench.lockstep, bench.realtime, bench.config, "
            "bench.offline, sim_bus.node, sim_bus.plant, sim_bus.fmu_plant, bench.mf4log, "
            "bench.cli.main; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in extras and m not in base))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT, timeout=60)
    assert out.stdout.strip() == "[]"


def test_rac_starts_without_importing_asammdf() -> None:
    """`rac`'s entry holds python-can's optional asammdf import back (bench/can_first.py):
    it costs ~1 s a process; bench.mf4log imports it when an MF4 is written or read."""
    code = ("import sys, bench.cli.main; "
            "print(sorted(m for m in sys.modules if m.startswith('asammdf')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT, timeout=60)
    assert out.stdout.strip() == "[]"
