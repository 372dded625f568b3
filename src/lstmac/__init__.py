"""lstmac: LSTM-augmented neural-network adaptive control in JAX.

Public API (see README.md and docs/):

* plants: :class:`LinearPlant`, :func:`b747`, :func:`get_plant`, :func:`matching_gain`
* baseline: :class:`ClosedLoopDesign` (integral augmentation, LQR, reference model, P)
* uncertainty: :class:`Uncertainty`, :class:`Segment`, :func:`get_uncertainty`
* commands: :class:`Step`, :class:`SquareWave`, :class:`Doublet`, :class:`CustomReference`
* controllers: :class:`AdaptiveNN`, :class:`RobustifyingTerm`, :class:`Compensator` (and its
  :class:`LSTMNet`), :class:`Oracle`, the base :class:`Component` with :class:`Role` and
  :class:`Context`, and the registry (:func:`register`, :func:`controller_kinds`)
* actuators: :class:`IdealActuator`, :class:`SaturatingActuator` (with a first-order ``lag``);
  sensors: :class:`Sensors` (noise, transport delay)
* simulation: :class:`Simulator` (``.run``, ``.rollout``, ``.rollout_fn``), :func:`execute`,
  :class:`Trajectory`, :class:`Runs`, :class:`RK4`, :class:`Euler`, :class:`SimulationResult`
* training: :func:`normalisation_constants`, :class:`Normalisation`, :class:`Trainer`,
  :class:`TrainConfig`, :class:`TrainHyperparams`, :func:`run_training`, :class:`TrainingRun`
* model folders: :func:`save_model`, :func:`load_model`, :class:`LoadedModel`
* evaluation: :func:`evaluate_models`, :class:`Evaluation`
* configs: :class:`Config`, :func:`load_config`, :func:`build`

Importing lstmac turns on float64 in JAX (``jax_enable_x64``) and changes no other
process-wide state; :func:`configure_cpu_devices` (called by the command line) spreads
batches over one XLA CPU device per core.
"""

from lstmac._errors import (
    CheckpointError,
    ConfigError,
    DesignError,
    ExpressionError,
    LstmacError,
    PlantError,
    SimulationDiverged,
)
from lstmac._jax import compile_clock, configure_cpu_devices, enable_compilation_cache  # (enables float64 first)
from lstmac._version import __version__  # noqa: F401  (lstmac.__version__)
from lstmac.bounds.oracle import Oracle
from lstmac.config import Config, build, load_config
from lstmac.config.assembly import register_plant
from lstmac.controllers import (
    AdaptiveNN,
    Compensator,
    Component,
    Context,
    LSTMCompensator,
    LSTMNet,
    Planner,
    RobustifyingTerm,
    register,
)
from lstmac.controllers import kinds as controller_kinds
from lstmac.core.actuator import Actuator, IdealActuator, SaturatingActuator
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.plant import ActuatorLimits, LinearPlant, b747, get_plant, matching_gain
from lstmac.core.reference import CustomReference, Doublet, Reference, SquareWave, Step
from lstmac.core.result import BatchResult, SimulationResult
from lstmac.core.sensors import Sensors
from lstmac.core.signals import Role
from lstmac.core.simulator import SIGNALS, RolloutFn, Runs, Simulator, Trajectory, execute
from lstmac.core.solvers import RK4, Euler, Solver
from lstmac.core.uncertainty import Segment, Uncertainty, get_uncertainty
from lstmac.paper.evaluation import Evaluation, evaluate_models
from lstmac.store.model import LoadedModel, load_model, save_model
from lstmac.training import TrainConfig, TrainHyperparams
from lstmac.training.normalisation import Normalisation, normalisation_constants
from lstmac.training.runs import TrainingRun, run_training
from lstmac.training.trainer import Trainer

__all__ = [
    "Actuator",
    "ActuatorLimits",
    "AdaptiveNN",
    "BatchResult",
    "CheckpointError",
    "ClosedLoopDesign",
    "Compensator",
    "Component",
    "Planner",
    "Config",
    "ConfigError",
    "Context",
    "CustomReference",
    "DesignError",
    "Doublet",
    "Euler",
    "Evaluation",
    "ExpressionError",
    "IdealActuator",
    "LSTMCompensator",
    "LSTMNet",
    "LinearPlant",
    "LoadedModel",
    "LstmacError",
    "Normalisation",
    "Oracle",
    "PlantError",
    "RK4",
    "Reference",
    "RobustifyingTerm",
    "Role",
    "RolloutFn",
    "Runs",
    "SIGNALS",
    "SaturatingActuator",
    "Sensors",
    "Segment",
    "SimulationDiverged",
    "SimulationResult",
    "Simulator",
    "Solver",
    "SquareWave",
    "Step",
    "TrainConfig",
    "TrainHyperparams",
    "Trainer",
    "TrainingRun",
    "Trajectory",
    "Uncertainty",
    "b747",
    "build",
    "compile_clock",
    "configure_cpu_devices",
    "enable_compilation_cache",
    "register_plant",
    "controller_kinds",
    "evaluate_models",
    "execute",
    "get_plant",
    "get_uncertainty",
    "load_config",
    "load_model",
    "matching_gain",
    "normalisation_constants",
    "register",
    "run_training",
    "save_model",
]
