"""SIM_STATUS fault flags: which flag a changed plant parameter raises, and the set raised."""

from __future__ import annotations

from collections.abc import Iterable

from sim_bus.params import PlantParams

#: Which SIM_STATUS fault flag a changed parameter raises (exact names, or prefixes ending
#: in "." or "_").
FAULT_FLAGS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("fault_supply", ("ps_nominal", "supply_line.")),
    ("fault_beta", ("beta",)),
    ("fault_friction", ("b", "friction.")),
    ("fault_block", ("block.",)),
    ("fault_pos_sensor", ("sensors.position_",)),
    ("fault_pres_sensor", ("sensors.pressure_",)),
    ("fault_valve", ("valve.", "eta")),
    ("fault_bus", ()),
)


def fault_flag(name: str) -> str | None:
    """The SIM_STATUS fault flag a change of parameter ``name`` raises, or None."""
    for flag, patterns in FAULT_FLAGS:
        for p in patterns:
            if name == p or (p[-1] in "._" and name.startswith(p)):
                return flag
    return None


class ParamFlags:
    """Plant parameters set away from their initial values, and the flags they raise."""

    def __init__(self, initial: PlantParams | None) -> None:
        self._initial = initial  # None: every change counts as one
        self.changed: dict[str, float] = {}
        self.flags: set[str | None] = set()

    def set(self, name: str, value: float) -> None:
        initial = self._initial.get(name) if self._initial is not None else None
        if initial is not None and value == initial:
            self.changed.pop(name, None)
        else:
            self.changed[name] = value
        self.flags = {fault_flag(n) for n in self.changed}

    def write(self, status: dict[str, float | int], extra: Iterable[str] = ()) -> None:
        """Set each flag in the SIM_STATUS signals ``status`` (``extra``: the injector's)."""
        more = frozenset(extra)
        for flag, _ in FAULT_FLAGS:
            status[flag] = int(flag in self.flags or flag in more)
