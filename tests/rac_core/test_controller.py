"""rac_core.controller: every controller keeps the Controller protocol's contract."""

import math

import pytest

from rac_core.arc import ArcBounds, ArcController, ArcGains, ArcPrior
from rac_core.baselines import PidController
from rac_core.controller import TELEMETRY, Controller
from rac_core.model import BAR, CylinderModel, physical_from_theta, theta_from_physical
from rac_core.rac import RacController, RacGains, ThetaBounds

M = CylinderModel()
TRUE = theta_from_physical(2.545e-7, 1.7e9, 400.0, M)
P0 = (35.5 * BAR, 35.5 * BAR, 70.0 * BAR, 1.0 * BAR)
DT = 1e-3


def _rac(adapt: bool = True) -> Controller:
    return RacController(M, RacGains(adapt=adapt), ThetaBounds.around(TRUE, 0.3, 3.0), TRUE)


def _controllers() -> list[Controller]:
    arc = ArcController(M, ArcGains(), ArcPrior(), ArcBounds(), DT)
    return [_rac(), _rac(adapt=False), PidController(model=M), arc]


def test_telemetry_names_are_unique_and_the_lead_s_list() -> None:
    assert TELEMETRY == ("sigma", "th1", "th2", "th3", "eta_h", "beta_h", "b_h", "block_h",
                         "fc_h", "d_h", "lag_h")
    assert len(set(TELEMETRY)) == len(TELEMETRY)


@pytest.mark.parametrize("ctrl", _controllers(), ids=("rac", "nominal", "pid", "arc"))
def test_every_controller_keeps_the_protocol(ctrl: Controller) -> None:
    ctrl.reset(0.01)
    assert ctrl.hold_adaptation is False
    assert type(ctrl.PREDICTED) is bool
    u = ctrl.update((0.011, 0.02, 0.0, 0.0), (0.01, 0.0, 0.0), P0, DT)
    assert type(u) is float and abs(u) <= 10.0
    tel = ctrl.telemetry()
    assert len(tel) == len(TELEMETRY) and all(type(x) is float for x in tel)
    for name, (lo, hi) in ctrl.bounds().items():
        assert name in TELEMETRY and lo < hi
        assert lo <= tel[TELEMETRY.index(name)] <= hi


def test_rac_telemetry_holds_the_physical_estimates_and_nan_for_the_arc_s() -> None:
    rac = _rac()
    rac.update((0.001, 0.05, 1.0, 0.0), (0.0, 0.0, 0.0), P0, DT)
    tel = dict(zip(TELEMETRY, rac.telemetry(), strict=True))
    assert tel["sigma"] != 0.0
    eta, beta, b = physical_from_theta(tel["th1"], tel["th2"], tel["th3"], M)
    assert (tel["eta_h"], tel["beta_h"], tel["b_h"]) == (eta, beta, b)
    assert all(math.isnan(tel[n]) for n in ("block_h", "fc_h", "d_h", "lag_h"))
    assert set(rac.bounds()) == {"th1", "th2", "th3"}


def test_hold_adaptation_freezes_the_rac_estimates() -> None:
    rac = _rac()
    rac.hold_adaptation = True
    before = rac.telemetry()[1:4]
    for _ in range(50):
        rac.update((0.002, 0.05, 1.0, 0.0), (0.0, 0.0, 0.0), P0, DT)
    assert rac.telemetry()[1:4] == before
    rac.hold_adaptation = False
    rac.update((0.002, 0.05, 1.0, 0.0), (0.0, 0.0, 0.0), P0, DT)
    assert rac.telemetry()[1:4] != before


def test_pid_reports_the_position_error_and_no_estimates() -> None:
    pid = PidController(model=M)
    pid.update((0.001, 0.0, 0.0, 0.0), (0.003, 0.0, 0.0), P0, DT)
    sigma, *rest = pid.telemetry()
    assert sigma == pytest.approx(0.002)
    assert all(math.isnan(x) for x in rest)
    assert pid.bounds() == {}
