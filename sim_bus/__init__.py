"""The plant simulator (physics only here; the CAN node lives in its own module)."""

from rac_native import activate

__path__ = activate(__name__, __path__)

# the compiled modules (if any) come first on __path__ from here on
from sim_bus.params import ParamError, PlantParams
from sim_bus.plant import Plant, PlantTruth, make_plant

__all__ = ["ParamError", "Plant", "PlantParams", "PlantTruth", "make_plant"]
