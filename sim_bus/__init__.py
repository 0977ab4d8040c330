"""The plant simulator (physics only here; the CAN node lives in its own module)."""

from sim_bus.params import ParamError, PlantParams
from sim_bus.plant import Plant, PlantTruth, make_plant

__all__ = ["ParamError", "Plant", "PlantParams", "PlantTruth", "make_plant"]
