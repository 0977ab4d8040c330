"""Waypoint CSV files as the reference."""

import pytest

from bench.config import load_config
from bench.errors import ConfigError
from bench.offline import RunSpec, run_offline
from bench.waypoints import read_waypoints_csv, with_waypoints


def test_csv_with_header_and_comments(tmp_path) -> None:
    f = tmp_path / "w.csv"
    f.write_text("time,position\n# a comment\n0,0\n1,0.01\n2.5,-0.002\n")
    assert read_waypoints_csv(f) == ([0.0, 1.0, 2.5], [0.0, 0.01, -0.002])


@pytest.mark.parametrize("text", ["t,y\n0,0\n", "0,0\n1,x\n"])
def test_bad_files_are_refused(tmp_path, text) -> None:
    f = tmp_path / "w.csv"
    f.write_text(text)
    with pytest.raises(ConfigError):
        read_waypoints_csv(f)


def test_a_run_follows_the_waypoints(tmp_path) -> None:
    f = tmp_path / "w.csv"
    f.write_text("0,0\n1,0.01\n2,0.01\n")
    cfg = with_waypoints(load_config(), f)
    log = run_offline(cfg, RunSpec(plant="control", duration=2.0)).log.to_log()
    assert log["y_d"][-1] == pytest.approx(0.01, abs=1e-6)
    assert abs(log["y_true"][-1] - 0.01) < 20e-6
