"""Controller components and their registry.

Built in: the adaptive NN (``ann``) with its robustifying term, the recurrent compensator
(``lstm``) around a network strategy, and the perfect-knowledge canceller (``oracle``).
"""

from ._base import BuildContext, Component, Context
from .ann import AdaptiveNN, ANNConfig
from .compensator import Compensator, CompensatorConfig, LSTMCompensator
from .networks import NETWORKS, LSTMNet, RecurrentNetwork
from .oracle import Oracle
from .registry import build_component, kinds, parse_kind, register, config_for
from .robust import RobustifyingTerm

__all__ = ["ANNConfig", "AdaptiveNN", "BuildContext", "Compensator", "CompensatorConfig", "Component", "Context",
           "LSTMCompensator", "LSTMNet", "NETWORKS", "Oracle", "RecurrentNetwork", "RobustifyingTerm",
           "build_component", "kinds", "parse_kind", "register", "config_for"]
