"""Controller components and their registry.

Built in: the adaptive NN (``ann``) with its robustifying term, the recurrent compensator
(``lstm``) around a network strategy, and the
peers (MRAC, CL-MRAC, L1, deep MRAC, Lb-LSTM, INDI, ESO, Kalman DOB); the bounds
(``oracle``, ``mpc``, ``clairvoyant``) live in :mod:`lstmac.bounds`.
"""

from lstmac.controllers.ann import AdaptiveNN, ANNConfig
from lstmac.controllers.compensator import Compensator, CompensatorConfig, LSTMCompensator
from lstmac.controllers.networks import NETWORKS, LSTMNet, RecurrentNetwork
from lstmac.controllers.registry import build_component, config_for, kinds, parse_kind, register
from lstmac.controllers.robust import RobustifyingTerm
from lstmac.core.component import BuildContext, Component, Context
from lstmac.core.planner import Planner

__all__ = [
    "ANNConfig",
    "AdaptiveNN",
    "BuildContext",
    "Compensator",
    "CompensatorConfig",
    "Component",
    "Context",
    "LSTMCompensator",
    "LSTMNet",
    "NETWORKS",
    "Planner",
    "RecurrentNetwork",
    "RobustifyingTerm",
    "build_component",
    "kinds",
    "parse_kind",
    "register",
    "config_for",
]
