"""Plants behind one interface: SUMO (libsumo; generated demand or a user's scenario), multi-region MFD model, LTI systems."""
from . import networks
from .base import Plant, PlantError
from .city import scenario_plant
from .demand import RouteDemand, TriangularDemand
from .lti import LTIPlant
from .mfd import MFDRegionPlant
from .networks import Network, lattice
from .scenario import ScenarioError, SumoScenario
from .sumo import SumoPlant

__all__ = ["Plant", "PlantError", "LTIPlant", "MFDRegionPlant", "SumoPlant", "Network", "lattice",
           "TriangularDemand", "RouteDemand", "SumoScenario", "ScenarioError", "scenario_plant",
           "networks"]
