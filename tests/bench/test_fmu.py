"""FMU plants: our exported plant run back through ``--plant fmu:``, an FMU that is not ours
with its own mapping, and the errors of FMUs that do not fit (docs/interop.md)."""

from __future__ import annotations

import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from bench.cli.main import main
from bench.config import load_config
from bench.errors import ConfigError
from bench.fmu_export import declare_units, export_fmu, validate
from bench.logfile import read_csv
from bench.offline import RunSpec, run_offline
from sim_bus.fmu_plant import FmuError, FmuMapping, FmuPlant, FmuSignal

pytest.importorskip("fmpy")  # the [fmu] extra: `make` installs it, so CI runs these


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    return export_fmu(load_config(), tmp_path_factory.mktemp("fmu") / "RacPlant.fmu", "full")


#: An FMU of another model: the control model (eqs. 1-4) with another mass, bulk modulus and
#: damping, its variables named and scaled as another tool would (mV, mm, bar).
OTHER_SLAVE = textwrap.dedent('''
    from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
    from sim_bus.control_model import ControlModelPlant
    from sim_bus.params import PlantParams

    OUT = ("x_mm", "pA_bar", "pB_bar", "pS_bar", "pT_bar")


    class OtherCylinder(Fmi2Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.plant = ControlModelPlant(PlantParams.from_dict(
                {"mass": 25.0, "beta": 1.2e9, "b": 900.0}))
            self.valve_mV = 0.0
            self.x0_mm = 0.0
            self.register_variable(Real("valve_mV", causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous))
            self.register_variable(Real("x0_mm", causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
            for name in OUT:
                setattr(self, name, 0.0)
                self.register_variable(Real(name, causality=Fmi2Causality.output,
                                            variability=Fmi2Variability.continuous))
            self._publish()

        def exit_initialization_mode(self):
            self.plant.reset(self.x0_mm * 1e-3)
            self._publish()

        def do_step(self, current_time, step_size):
            self.plant.step(self.valve_mV * 1e-3, step_size)
            self._publish()
            return True

        def _publish(self):
            tr = self.plant.truth()
            self.x_mm = tr.y * 1e3
            self.pA_bar, self.pB_bar = tr.p1 / 1e5, tr.p2 / 1e5
            self.pS_bar, self.pT_bar = tr.ps / 1e5, tr.pt / 1e5
''')
OTHER_UNITS = {"valve_mV": "mV", "x0_mm": "mm", "x_mm": "mm", "pA_bar": "bar",
               "pB_bar": "bar", "pS_bar": "bar", "pT_bar": "bar"}
OTHER_CONFIG = textwrap.dedent('''
    [plant]          # the same physics for the comparison run with --plant control
    mass = 25.0
    beta = 1.2e9
    b = 900.0

    [fmu]
    command = { name = "valve_mV", unit = "mV" }
    position = { name = "x_mm", unit = "mm" }
    p1 = { name = "pA_bar", unit = "bar" }
    p2 = { name = "pB_bar", unit = "bar" }
    ps = { name = "pS_bar", unit = "bar" }
    pt = { name = "pT_bar", unit = "bar" }
    velocity = { name = "" }
    acceleration = { name = "" }
    start_position = "x0_mm"
''')


@pytest.fixture(scope="module")
def other(tmp_path_factory) -> tuple[Path, Path]:
    from pythonfmu import FmuBuilder

    tmp = tmp_path_factory.mktemp("other")
    script = tmp / "other_cylinder.py"
    script.write_text(OTHER_SLAVE)
    fmu = FmuBuilder.build_FMU(script, dest=tmp / "OtherCylinder.fmu")
    declare_units(Path(fmu), OTHER_UNITS)
    cfg = tmp / "other.toml"
    cfg.write_text(OTHER_CONFIG)
    return Path(fmu), cfg


def test_the_exported_fmu_passes_fmpys_validation_and_declares_its_units(exported) -> None:
    import fmpy

    assert validate(exported) == []
    md = fmpy.read_model_description(str(exported))
    units = {v.name: (v.causality, v.unit) for v in md.modelVariables}
    assert units["u"] == ("input", "V")
    assert units["y"] == ("output", "m")
    assert units["p1"] == ("output", "Pa")
    assert units["y0"] == ("parameter", "m")
    assert md.coSimulation is not None and md.modelExchange is None


@pytest.mark.parametrize("latency", [0.0, 0.000475])
def test_our_full_plant_through_its_fmu_equals_the_full_plant_in_a_closed_loop(
        exported, latency) -> None:
    """The FMU's steps are the plant's, ticks split at the latency included: the closed loop
    is the same to far below the integration tolerance (docs/plant.md: ~1e-9 m)."""
    cfg = load_config()
    runs = [run_offline(cfg, RunSpec(plant=plant, duration=1.5, latency=latency,
                                     valve_policy="on-arrival", gains="full")).log.to_log()
            for plant in ("full", f"fmu:{exported}")]
    ours, fmu = runs
    for col in ("y_true", "v_true", "a_true", "p1", "p2", "ps", "u"):
        scale = max(1.0, float(np.max(np.abs(ours[col]))))
        assert np.max(np.abs(fmu[col] - ours[col])) <= 1e-12 * scale, col
    assert np.max(np.abs(ours["y_true"] - ours["y_d"])) < 1e-3  # it tracked: a real loop


def test_an_fmu_that_is_not_ours_runs_with_its_own_mapping(other, tmp_path) -> None:
    """mV, mm and bar through the mapping: the same closed loop as our control model with
    the FMU's parameters, up to the units' rounding; `rac simulate` runs it end to end."""
    fmu, cfg_file = other
    cfg = load_config(cfg_file)
    spec = {"duration": 1.5, "gains": "control", "controller": "rac"}
    theirs = run_offline(cfg, RunSpec(plant=f"fmu:{fmu}", **spec))
    ours = run_offline(cfg, RunSpec(plant="control", **spec)).log.to_log()
    log = theirs.log.to_log()
    assert np.all(np.isnan(log["v_true"]))  # velocity not mapped: not invented
    assert theirs.truth == {"eta": None, "beta": None, "b": None}
    assert np.max(np.abs(log["y_true"] - ours["y_true"])) < 1e-9
    assert np.max(np.abs(log["p1"] - ours["p1"])) < 1e-3  # [Pa]
    assert np.max(np.abs(log["u"] - ours["u"])) < 1e-6

    with pytest.raises(ConfigError, match="--state full needs the true velocity"):
        run_offline(cfg, RunSpec(plant=f"fmu:{fmu}", state="full", **spec))

    out = tmp_path / "run"
    assert main(["simulate", "--plant", f"fmu:{fmu}", "--config", str(cfg_file),
                 "--gains", "control", "--duration", "1", "--out", str(out),
                 "--no-plots"]) == 0
    cli = read_csv(out / "log.csv")
    assert len(cli) == 1000 and np.all(np.isfinite(cli["y_true"]))


def _rewrite(src: Path, dst: Path, edit) -> Path:
    """A copy of the FMU with ``edit(name, data) -> data | None`` applied (None drops it)."""
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w") as out:
        for info in z.infolist():
            data = edit(info.filename, z.read(info.filename))
            if data is not None:
                out.writestr(info.filename, data)
    return dst


def _md(fn):
    return lambda name, data: fn(data) if name == "modelDescription.xml" else data


def test_an_fmu_that_does_not_fit_is_refused_naming_what_is_missing(exported, tmp_path) -> None:
    m = FmuMapping()
    with pytest.raises(FmuError, match="no variable 'x_mm' for \\[fmu\\] position"):
        FmuPlant(exported, FmuMapping(position=FmuSignal("x_mm", "mm")))
    with pytest.raises(FmuError, match="'y' is in 'm', the mapping says 'mm'"):
        FmuPlant(exported, FmuMapping(position=FmuSignal("y", "mm")))
    with pytest.raises(FmuError, match=r"'y' .* is a output Real; expected a Real input"):
        FmuPlant(exported, FmuMapping(command=FmuSignal("y", "V")))
    with pytest.raises(FmuError, match="no Real parameter 'stiffness'"):
        FmuPlant(exported, FmuMapping(parameters={"stiffness": 1.0}))
    with pytest.raises(FmuError, match="no such FMU file"):
        FmuPlant(tmp_path / "missing.fmu", m)

    me_only = _rewrite(exported, tmp_path / "me.fmu", _md(lambda d: d.replace(
        b"<CoSimulation", b"<ModelExchange")))
    with pytest.raises(FmuError, match="model exchange only"):
        FmuPlant(me_only, m)
    fmi1 = _rewrite(exported, tmp_path / "fmi1.fmu", _md(lambda d: d.replace(
        b'fmiVersion="2.0"', b'fmiVersion="1.0"')))
    with pytest.raises(FmuError, match=r"FMI 1\.0"):
        FmuPlant(fmi1, m)
    no_binary = _rewrite(exported, tmp_path / "nobin.fmu",
                         lambda name, d: None if name.startswith("binaries/linux64") else d)
    with pytest.raises(FmuError, match="no binary for this platform \\(linux64\\); it has win64"):
        FmuPlant(no_binary, m)
    # from the CLI: one line naming it, exit 2, nothing run
    assert main(["simulate", "--plant", f"fmu:{no_binary}", "--duration", "0.1",
                 "--out", str(tmp_path / "r"), "--no-plots"]) == 2
    assert not (tmp_path / "r").exists()


def test_rac_fmu_export_from_the_cli(tmp_path, capsys) -> None:
    out = tmp_path / "ctl.fmu"
    assert main(["fmu", "export", str(out), "--plant", "control"]) == 0
    assert "fmpy's validation passes" in capsys.readouterr().out
    plant = FmuPlant(out, FmuMapping())
    plant.reset(0.01)  # y0 through start_position
    assert plant.truth().y == pytest.approx(0.01)
    plant.close()
    assert main(["fmu", "export", str(tmp_path / "x.zip")]) == 2


def test_a_file_that_is_no_fmu_is_refused(tmp_path) -> None:
    junk = tmp_path / "junk.fmu"
    junk.write_bytes(b"not a zip")
    with pytest.raises(FmuError, match="not an FMU"):
        FmuPlant(junk, FmuMapping())


def test_the_export_carries_the_configs_plant_parameters(tmp_path) -> None:
    """--config: the FMU integrates the config's [plant], step for step as make_plant does."""
    from sim_bus.plant import make_plant

    cfg_file = tmp_path / "cfg.toml"
    cfg_file.write_text("[plant]\nbeta = 1.1e9\nb = 700.0\nps_nominal = 90.0e5\n")
    out = tmp_path / "cfg.fmu"
    assert main(["fmu", "export", str(out), "--plant", "control", "--config", str(cfg_file)]) == 0
    cfg = load_config(cfg_file)
    fmu, ours = FmuPlant(out, FmuMapping()), make_plant("control", cfg.plant)
    for k in range(300):
        u = 2.0 if (k // 50) % 2 else -1.5
        fmu.step(u, 1e-3)
        ours.step(u, 1e-3)
    a, b = fmu.truth(), ours.truth()
    assert (a.y, a.v, a.p1, a.ps) == (b.y, b.v, b.p1, b.ps)
    assert b.ps == pytest.approx(90.0e5, rel=0.05)  # the config's supply, not the default's
    fmu.close()
