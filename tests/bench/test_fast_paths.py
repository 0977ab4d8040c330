"""What makes sweeps and `rac simulate` faster changes no result: a lean offline run logs what a
full one does (but a_true), and the forked figure workers draw the in-process figures byte for
byte."""

from __future__ import annotations

import numpy as np
import pytest

from bench.figure_workers import FigureWorkers
from bench.offline import RunSpec, run_offline
from bench.plots import FIGURE_FILES, paper_figures
from bench.robustness import config_for


def test_a_lean_run_logs_every_column_of_a_full_run_but_the_true_acceleration() -> None:
    cfg = config_for({})
    for controller in ("pid", "arc"):
        spec = RunSpec(plant="full", controller=controller, duration=0.3)
        full = run_offline(cfg, spec).log.to_log()
        lean = run_offline(cfg, spec, lean=True).log.to_log()
        assert lean.columns == full.columns
        for col in full.columns:
            if col == "a_true":
                assert np.isnan(lean[col]).all() and np.isfinite(full[col]).all()
            else:
                assert np.array_equal(lean[col], full[col], equal_nan=True), (controller, col)
    # --state full needs the true acceleration: lean is then ignored
    spec = RunSpec(plant="full", controller="pid", duration=0.1, state="full")
    assert np.isfinite(run_offline(cfg, spec, lean=True).log.to_log()["a_true"]).all()


def test_the_figure_workers_draw_the_figures_of_one_process(tmp_path) -> None:
    cfg = config_for({})
    res = run_offline(cfg, RunSpec(plant="full", controller="rac", duration=0.2))
    log = res.log.to_log()
    paper_figures(log, tmp_path / "here", res.truth)
    with FigureWorkers(2) as workers:
        workers.submit(log, tmp_path / "workers", res.truth)
        workers.wait()
    for name in FIGURE_FILES:
        assert (tmp_path / "workers" / name).read_bytes() == (tmp_path / "here" / name
                                                              ).read_bytes(), name


def test_a_figure_that_fails_in_the_forked_child_is_reported(tmp_path, monkeypatch) -> None:
    from bench import figure_workers, plots

    def draw(log, out_dir, truth, only):  # the child draws only[1::2]: index 3 here
        if 3 in only:
            raise ValueError("no figure 3")
        return [tmp_path / plots.FIGURE_FILES[i] for i in only]

    monkeypatch.setattr(plots, "paper_figures", draw)
    assert figure_workers._draw(None, str(tmp_path), {}, (0, 2)) == [  # type: ignore[arg-type]
        tmp_path / plots.FIGURE_FILES[0], tmp_path / plots.FIGURE_FILES[2]]
    with pytest.raises(RuntimeError, match="ValueError: no figure 3"):
        figure_workers._draw(None, str(tmp_path), {}, (0, 3, 4))  # type: ignore[arg-type]
