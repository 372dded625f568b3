"""Planners: an input sequence computed before each run with full knowledge of it, around a rollout.

A planner is not a :class:`~lstmac.core.component.Component`: the loop never calls it.  Before a
rollout the :class:`~lstmac.Simulator` hands it the loop it will run in (:class:`LoopModel`) and one
run's uncertainty; the planner may run whole rollouts of its own (through the public
``Simulator``) and returns the discrete state of its *player*, the Component that sends the plan
through the loop, with a report that the simulator keeps in ``Simulator.plan_reports``.  The
``clairvoyant`` bound (:mod:`lstmac.bounds.clairvoyant`) is the planner of this package.
"""

from __future__ import annotations

from typing import Any, ClassVar

from numpy.typing import ArrayLike
from pydantic import BaseModel

from lstmac._jax import Array
from lstmac.core.component import BuildContext, Component, LoopModel
from lstmac.core.uncertainty import Uncertainty

__all__ = ["Planner"]

PyTree = Any


class Planner:
    """Base class of the planners (see the module docstring).

    Subclasses set ``kind`` (the registry key) and ``Config`` (the pydantic model of their
    ``[controller.<kind>]`` table) and implement :meth:`player`, :meth:`plan` and :meth:`from_config`.
    """

    kind: ClassVar[str] = ""
    Config: ClassVar[type[BaseModel] | None] = None
    #: a planner knows the run: it is a bound (``lstmac.bounds``)
    sees_truth: ClassVar[bool] = True

    def player(self) -> Component:
        """The component that sends a plan through the loop; the simulator runs it in the planner's place."""
        raise NotImplementedError(f"{type(self).__name__} has no player")

    def plan(
        self,
        model: LoopModel,
        uncertainty: Uncertainty,
        *,
        duration: float,
        key: Array,
        x_p0: ArrayLike | None,
        u0: ArrayLike | None,
    ) -> tuple[PyTree, dict[str, Any]]:
        """``(the player's discrete state, report)`` of one run in ``model``'s loop, computed before the run."""
        raise NotImplementedError(f"{type(self).__name__} has no plan")

    @classmethod
    def from_config(cls, config: Any, build: BuildContext) -> Planner:
        """Build the planner from its validated config (see :mod:`lstmac.controllers.registry`)."""
        raise NotImplementedError(f"{cls.__name__} has no from_config")

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind or type(self).__name__}
