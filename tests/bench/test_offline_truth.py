"""run_offline: the "true" values it reports are the plant's as it ran, after any --change."""

from __future__ import annotations

from bench.config import load_config
from bench.offline import RunSpec, run_offline
from bench.report import summary


def test_truth_is_the_plant_after_its_changes() -> None:
    cfg = load_config()
    res = run_offline(cfg, RunSpec(plant="full", controller="pid", duration=0.3,
                                   changes=((0.1, "beta", 1.19e9),)))
    assert res.truth["beta"] == 1.19e9 != cfg.plant.beta
    assert summary(res.log.to_log(), res.truth)["beta_true"] == 1.19e9
    assert res.extra["plant"] == "full" and res.extra["controller"] == "pid"
