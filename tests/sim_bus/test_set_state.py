"""``PlantBase.set_state``: a plant restarted from another's state continues exactly as it
(the multiple-shooting fit of `rac identify` restarts the model at every segment)."""

from __future__ import annotations

import math

from sim_bus.plant import make_plant


def _command(k: int) -> float:
    return 2.0 * math.sin(0.02 * k) + 0.5 * math.sin(0.7 * k)


def test_a_restarted_plant_continues_bit_identically() -> None:
    a = make_plant("full")
    for k in range(300):
        a.step(_command(k), 1e-3)
    b = make_plant("full")
    b.set_state(a.state(), spool=a.spool(), spool_rate=a._xsd)  # the spool's rate: private
    assert b.state() == a.state()
    for k in range(300, 500):
        a.step(_command(k), 1e-3)
        b.step(_command(k), 1e-3)
    assert b.state() == a.state()
    assert b.spool() == a.spool()
