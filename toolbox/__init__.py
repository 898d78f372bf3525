"""DeePC, regularised DeePC, linear and nonlinear MPC as CasADi problem builders, and the receding-horizon loop."""
from .controller import ControlResult, Controller
from .deepc import DeePC, DeePCOptions
from .ensemble import EnsembleDeePC, EnsembleResult
from .gating import FeedbackGating
from .loop import ClosedLoopResult, ConstantController, closed_loop
from .monitor import PredictionMonitor
from .mpc import LinearMPC
from .nmpc import NonlinearMPC, region_nmpc
from .online import OnlineDeePC
from .predictive import PredictiveOptions, PredictiveResult
from .regime import RegimeDeePC
from .rule import ExcessFeedback
from .solvers import SOLVERS, available_solvers

__all__ = ["Controller", "ControlResult", "DeePC", "DeePCOptions", "LinearMPC", "PredictiveOptions",
           "PredictiveResult", "SOLVERS", "available_solvers", "closed_loop", "ClosedLoopResult",
           "ConstantController", "FeedbackGating", "NonlinearMPC", "region_nmpc", "OnlineDeePC",
           "RegimeDeePC", "PredictionMonitor", "EnsembleDeePC", "EnsembleResult", "ExcessFeedback"]
