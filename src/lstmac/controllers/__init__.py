"""Controller components: the adaptive NN, its robustifying term, and (later) the LSTM."""

from ._base import Component, Context
from .ann import AdaptiveNN
from .robust import RobustifyingTerm

__all__ = ["AdaptiveNN", "Component", "Context", "RobustifyingTerm"]
