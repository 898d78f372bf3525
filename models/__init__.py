"""Plants behind one interface: SUMO (libsumo), multi-region MFD model, LTI systems."""
from . import networks
from .base import Plant, PlantError
from .demand import TriangularDemand
from .lti import LTIPlant
from .mfd import MFDRegionPlant
from .networks import Network, lattice
from .sumo import SumoPlant

__all__ = ["Plant", "PlantError", "LTIPlant", "MFDRegionPlant", "SumoPlant", "Network", "lattice",
           "TriangularDemand", "networks"]
