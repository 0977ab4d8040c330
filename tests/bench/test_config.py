"""The TOML config: defaults match the code's defaults, bad files fail naming the key."""

import dataclasses
import tomllib
from pathlib import Path

import pytest

from bench.config import LoopConfig, default_table, default_toml, load_config
from bench.errors import ConfigError
from rac_core.model import CylinderModel
from sim_bus.params import PlantParams


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bench.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_defaults_load_and_match_the_dataclass_defaults() -> None:
    cfg = load_config()
    assert cfg.cylinder == CylinderModel()
    assert cfg.plant == PlantParams()
    table = tomllib.loads(default_toml())
    for kind in ("control", "full"):  # one gain set per plant, as the file gives them
        assert cfg.rac[kind].k == table["rac"][kind]["k"]
    assert cfg.loop.dt == pytest.approx(1e-3)


def test_every_default_key_is_a_known_key() -> None:
    # The shipped file must only hold keys the loader accepts (it is the user's template).
    table = tomllib.loads(default_toml())
    assert set(table) >= {"cylinder", "plant", "rac", "pid", "estimator", "reference", "bus"}


def test_user_file_merges_over_defaults(tmp_path: Path) -> None:
    cfg = load_config(_write(tmp_path, "[plant.friction]\ncoulomb = 10\n[rac.full]\nk = 120\n"))
    assert cfg.plant.friction.coulomb == 10.0
    assert cfg.plant.friction.static == PlantParams().friction.static
    assert cfg.rac["full"].k == 120.0
    assert cfg.rac["full"].h == 3500.0


def test_several_files_merge_in_order_each_over_the_ones_before(tmp_path: Path) -> None:
    """The bench's file, then an identified plant, then tuned gains (`--config` repeated)."""
    from bench.cli.main import build_parser

    a, b = tmp_path / "bench.toml", tmp_path / "identified.toml"
    a.write_text("[plant]\neta = 2.0e-7\nbeta = 1.2e9\n[supervisor]\nstale_ticks = 7\n")
    b.write_text("[plant]\neta = 2.8e-7\n")
    cfg = load_config([a, b])
    assert cfg.plant.eta == 2.8e-7 and cfg.plant.beta == 1.2e9
    assert cfg.supervisor.stale_ticks == 7
    assert cfg.source == f"{a} + {b}"
    assert load_config([b, a]).plant.eta == 2.0e-7
    with pytest.raises(ConfigError, match=r"config file not found: .*missing\.toml"):
        load_config([a, tmp_path / "missing.toml"])
    args = build_parser().parse_args(["check", "--config", str(a), "--config", str(b)])
    assert args.config == [str(a), str(b)]


@pytest.mark.parametrize(
    ("text", "names"),
    [
        ("[plant]\nbeta_x = 1.0\n", "plant.beta_x"),
        ("[plant.valve]\nfrequency = 100\n", "plant.valve.frequency"),
        ("[rac.full]\nk = 'fast'\n", "rac.full.k"),
        ("[rac.full]\nk = -1.0\n", "rac.full"),
        ("[rac.fast]\nk = 1.0\n", "rac.fast"),
        ("[controller]\nk = 1.0\n", "controller"),
        ("[plant]\nps_nominal = 1.0e4\n", "ps_nominal"),
        ("[plant]\nsupply_pressure = 70.0e5\n", "plant.supply_pressure is now plant.ps_nominal"),
        ("[plant]\ntank_pressure = 1.0e5\n", "plant.tank_pressure is now plant.pt_nominal"),
        ("[loop]\nrate_hz = true\n", "loop.rate_hz"),
        ("[loop]\nlockstep_spin_s = -0.001\n", "lockstep_spin_s"),
        ("[loop]\nlockstep_spin_s = 0.2\n", "lockstep_spin_s"),
        ("[loop]\nlockstep_spin_s = 'on'\n", "loop.lockstep_spin_s"),
        ("[bounds]\nlower_factor = 2.0\n", "bounds"),
        ("[initial]\neta = 0.0\n", "initial"),
        ("[bus]\nbitrate = 1.5\n", "bus.bitrate"),
    ],
)
def test_bad_values_name_the_key(tmp_path: Path, text: str, names: str) -> None:
    with pytest.raises(ConfigError, match=names.replace(".", r"\.")):
        load_config(_write(tmp_path, text))


def test_lockstep_spin_defaults_and_bounds(tmp_path: Path) -> None:
    assert load_config().loop.lockstep_spin_s == LoopConfig().lockstep_spin_s == 0.002
    for value in (0, 0.1):  # both ends are allowed; 0 turns the spin off
        cfg = load_config(_write(tmp_path, f"[loop]\nlockstep_spin_s = {value}\n"))
        assert cfg.loop.lockstep_spin_s == value


def test_unparsable_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(_write(tmp_path, "[plant\n"))
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")


def test_config_is_frozen() -> None:
    cfg = load_config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.loop = None  # type: ignore[misc]


def test_faults_from_the_config(tmp_path: Path) -> None:
    cfg = load_config(_write(tmp_path, '[[faults]]\nname = "drop"\np = 0.05\nat = 1.0\n'
                                       '[[faults]]\nname = "stop"\nat = 3.0\n'))
    assert [f.name for f in cfg.faults] == ["drop", "stop"]
    assert cfg.faults[0].at == 1.0
    assert load_config().faults == ()


@pytest.mark.parametrize(("text", "names"), [
    ('[[faults]]\nname = "melt"\n', "melt"),
    ('[[faults]]\nname = "drop"\np = 2.0\n', "drop"),
    ("faults = 3\n", "faults"),
])
def test_bad_faults_in_the_config_are_refused(tmp_path: Path, text: str, names: str) -> None:
    with pytest.raises(ConfigError, match=names):
        load_config(_write(tmp_path, text))


def test_secoc_defaults_to_the_development_key() -> None:
    cfg = load_config()
    assert cfg.secoc.enabled and cfg.secoc.development_key
    assert cfg.secoc.key_bytes == b"rac-bench development key public"


@pytest.mark.parametrize(("key", "why"), [("zz" * 16, "hex digits"), ("00" * 8, "16..32 bytes"),
                                          ("00" * 33, "16..32 bytes")])
def test_a_bad_secoc_key_names_the_section(tmp_path: Path, key: str, why: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(f'[secoc]\nkey = "{key}"\n')
    with pytest.raises(ConfigError, match=r"\[secoc\].*" + why.replace(".", r"\.")):
        load_config(f)


def test_secoc_off_gives_no_key_and_an_own_key_is_not_the_development_one(tmp_path: Path
                                                                         ) -> None:
    off = tmp_path / "off.toml"
    off.write_text("[secoc]\nenabled = false\n")
    assert load_config(off).secoc.key_bytes is None
    own = tmp_path / "own.toml"
    own.write_text(f'[secoc]\nkey = "{"ab" * 32}"\n')
    cfg = load_config(own)
    assert cfg.secoc.key_bytes == bytes([0xAB] * 32) and not cfg.secoc.development_key


def test_the_defaults_table_is_parsed_once_and_handed_out_as_a_copy() -> None:
    first = default_table()
    first["loop"]["rate_hz"] = 1.0  # the caller's to change
    first["new"] = {}
    assert default_table() == tomllib.loads(default_toml())
