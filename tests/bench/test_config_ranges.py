"""Every config value has a physical range; outside it the load stops with the dotted key and
the range, before anything runs (issue 12, finding 5)."""

import math

import pytest

from bench.config import load_config
from bench.config_ranges import RANGES, VALVE_COMMAND_RANGE
from bench.errors import ConfigError
from bench.offline import RunSpec
from dbc.codec import Codec


def _load(tmp_path, text: str):
    p = tmp_path / "bench.toml"
    p.write_text(text, encoding="utf-8")
    return load_config(p)


@pytest.mark.parametrize(("text", "key"), [
    ("[cylinder]\nmass = 0", "cylinder.mass"),
    ("[cylinder]\nmass = -17.0", "cylinder.mass"),
    ("[cylinder]\narea = 0", "cylinder.area"),
    ("[cylinder]\nstroke = 0", "cylinder.stroke"),
    ("[cylinder]\nalpha = 0", "cylinder.alpha"),
    ("[cylinder]\nalpha = -0.085", "cylinder.alpha"),  # the controller's sign inverted
    ("[plant]\nmass = 1e-12", "plant.mass"),  # the plant diverged mid-run
    ("[loop]\nsafe_command = 20", "loop.safe_command"),  # logged 20 V, the bus carried 10 V
    ("[rac.full]\nu_max = 20.0", "rac.full.u_max"),  # the same for the law's own limit
    ("[plant.valve]\ndamping = 1e-9", "plant.valve.damping"),
    ("[supervisor]\nposition_limit = 1.0", "supervisor.position_limit"),  # beyond half stroke
    ("[reference.params.paper-sine]\namplitude = nan", "reference.params.paper-sine.amplitude"),
    ("[reference.params.waypoints]\ntimes = [0.0, inf]", "reference.params.waypoints.times[1]"),
])
def test_a_value_outside_its_range_names_its_key_and_the_range(tmp_path, text, key) -> None:
    with pytest.raises(ConfigError, match=key.replace(".", r"\.").replace("[", r"\[")):
        _load(tmp_path, text)


def test_the_message_gives_the_range(tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"cylinder\.mass = 0 is outside 0\.1\.\.10000 kg"):
        _load(tmp_path, "[cylinder]\nmass = 0")


def test_a_binary_file_is_a_config_error(tmp_path) -> None:
    p = tmp_path / "bench.toml"
    p.write_bytes(bytes(range(256)))
    with pytest.raises(ConfigError, match="not a text file"):
        load_config(p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path)  # a directory


def test_the_defaults_are_inside_every_range() -> None:
    cfg = load_config()
    for key, (lo, hi, _) in RANGES.items():
        value = cfg
        for part in key.split("."):
            value = value[part] if isinstance(value, dict) else getattr(value, part)
        assert lo <= value <= hi, key


def test_the_safe_command_range_is_valve_cmds_in_the_dbc() -> None:
    (name, lo, hi), *_ = Codec.load().frame("VALVE_CMD").clamps
    assert name == "command" and (lo, hi) == VALVE_COMMAND_RANGE


@pytest.mark.parametrize(("change", "match"), [
    ((0.2, "beta", math.nan), "must be finite"),
    ((0.2, "beta", math.inf), "must be finite"),
    ((0.2, "beta", 0.0), "must be > 0"),
    ((0.2, "beta", -1.0), "must be > 0"),
    ((0.2, "beta", 1e-300), r"outside 1e\+07\.\.1e\+11 Pa"),
    ((0.2, "mass", 1e-12), "outside 0.1..10000 kg"),
    ((5.0, "beta", 1e9), "within the run"),  # after the end: was silently ignored
    ((math.nan, "beta", 1e9), "within the run"),
])
def test_a_change_that_cannot_apply_is_refused_before_the_run(change, match) -> None:
    with pytest.raises(ConfigError, match=match):
        RunSpec(duration=1.0, changes=(change,))


def test_a_change_inside_the_run_and_the_range_is_kept() -> None:
    assert RunSpec(duration=1.0, changes=((0.5, "beta", 0.8e9),)).changes[0][2] == 0.8e9
