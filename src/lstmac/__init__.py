"""lstmac: LSTM-augmented neural-network adaptive control in JAX.

Public API (see README.md and docs/):

* plants: :class:`LinearPlant`, :func:`b747`, :func:`get_plant`, :func:`matching_gain`
* baseline: :class:`ClosedLoopDesign` (integral augmentation, LQR, reference model, P)
* uncertainty: :class:`Uncertainty`, :class:`Segment`, :func:`get_uncertainty`
* commands: :class:`Step`, :class:`SquareWave`, :class:`Doublet`, :class:`CustomReference`
* controllers: :class:`AdaptiveNN`, :class:`RobustifyingTerm`, :class:`Component`
* actuators: :class:`IdealActuator`, :class:`SaturatingActuator`
* simulation: :class:`Simulator`, :class:`RK4`, :class:`Euler`, :class:`SimulationResult`
"""

from ._jax import jax as _jax  # noqa: F401  (enables float64 first)

__version__ = "0.1.0"

from ._errors import (
    CheckpointError,
    ConfigError,
    DesignError,
    ExpressionError,
    LstmacError,
    PlantError,
    SimulationDiverged,
)
from .actuator import Actuator, IdealActuator, SaturatingActuator
from .baseline import ClosedLoopDesign
from .controllers import AdaptiveNN, Component, Context, RobustifyingTerm
from .plant import ActuatorLimits, LinearPlant, b747, get_plant, matching_gain
from .reference import CustomReference, Doublet, Reference, SquareWave, Step
from .result import BatchResult, SimulationResult
from .simulator import SIGNALS, Simulator
from .solvers import RK4, Euler, Solver
from .uncertainty import Segment, Uncertainty, get_uncertainty

__all__ = [
    "Actuator", "ActuatorLimits", "AdaptiveNN", "BatchResult", "CheckpointError", "ClosedLoopDesign", "Component",
    "ConfigError", "Context", "CustomReference", "DesignError", "Doublet", "Euler", "ExpressionError", "IdealActuator",
    "LinearPlant", "LstmacError", "PlantError", "RK4", "Reference", "RobustifyingTerm", "SIGNALS", "SaturatingActuator",
    "Segment", "SimulationDiverged", "SimulationResult", "Simulator", "Solver", "SquareWave", "Step", "Uncertainty",
    "b747", "get_plant", "get_uncertainty", "matching_gain",
]
