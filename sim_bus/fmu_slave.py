"""Our plant as an FMI 2.0 co-simulation slave (pythonfmu): the script `rac fmu export` packs.

The FMU's resources hold this file, the packages the plant needs (``sim_bus``, ``rac_core``,
``rac_native``) and ``rac_plant.json``: the model (``full`` or ``control``) and its
``PlantParams`` as the config gave them. Input ``u`` [V]; outputs the true state (no sensor
model: the importer applies its own); parameter ``y0`` [m], the position at rest the plant
starts from. ``do_step`` is ``plant.step(u, h)``: the same integrator, step for step, as
``make_plant`` in the importing process.
"""

from __future__ import annotations

import json
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

#: (name, unit, description) of the outputs, in the order ``PlantTruth`` names them.
OUTPUTS = (
    ("y", "m", "piston position (0: mid-stroke)"),
    ("v", "m/s", "piston velocity"),
    ("a", "m/s2", "piston acceleration (eq. 1)"),
    ("p1", "Pa", "chamber 1 pressure, absolute"),
    ("p2", "Pa", "chamber 2 pressure, absolute"),
    ("ps", "Pa", "supply pressure at the valve, absolute"),
    ("pt", "Pa", "tank pressure at the valve, absolute"),
    ("spool", "V", "effective spool position, volt-equivalent"),
)
#: name -> unit of every variable this slave declares (the export writes them into the XML).
UNITS = {"u": "V", "y0": "m", **{name: unit for name, unit, _ in OUTPUTS}}
PLANT_FILE = "rac_plant.json"


class RacPlant(Fmi2Slave):
    """The bench's plant (sim_bus.make_plant) behind the FMI 2.0 co-simulation interface."""

    author = "rac-bench"
    description = "Electro-hydraulic servo cylinder plant of the rac bench (sim_bus)"

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        from sim_bus.params import PlantParams
        from sim_bus.plant import make_plant

        spec_file = Path(self.resources or ".") / PLANT_FILE
        spec = json.loads(spec_file.read_text()) if spec_file.is_file() else {}
        self.kind = spec.get("kind", "full")
        params = PlantParams.from_dict(spec.get("params", {}))
        self.plant = make_plant(self.kind, params)
        self.u = 0.0
        self.y0 = 0.0
        for name, _, _ in OUTPUTS:
            setattr(self, name, 0.0)
        self.register_variable(Real("u", causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.continuous,
                                    description="valve command (held over a step)"))
        self.register_variable(Real("y0", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed,
                                    description="position at rest at the start"))
        for name, _, text in OUTPUTS:
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        variability=Fmi2Variability.continuous,
                                        description=text))
        self._publish()

    def exit_initialization_mode(self) -> None:
        self.plant.reset(self.y0)
        self._publish()

    def do_step(self, current_time: float, step_size: float) -> bool:
        self.plant.step(self.u, step_size)
        self._publish()
        return True

    def _publish(self) -> None:
        tr = self.plant.truth()
        self.y, self.v, self.a = tr.y, tr.v, tr.a
        self.p1, self.p2, self.ps, self.pt, self.spool = tr.p1, tr.p2, tr.ps, tr.pt, tr.spool
