"""The component interface: pluggable controllers with their own state in the scan.

A component declares the *role* of each signal it emits (:class:`Role`):

* ``CONTROL``: a contribution to the commanded input; the loop computes
  ``u_cmd = u_bl + (sum of every CONTROL signal)`` (paper eq 13), whatever its name;
* ``ESTIMATE``: an estimate of the matched uncertainty f; the loop records their sum as
  ``f_hat`` (so ``f_tilde = f - f_hat`` is defined for every controller);
* ``INTERNAL``: recorded only (weights, gates, ...).

The metrics, the residual, the energy shares and the plots iterate over the roles.

A component owns a continuous state (integrated by the solver together with the
plant, e.g. the ANN weights) and a discrete state (updated once per step before
integration, e.g. an LSTM sampled every T seconds).  A new controller subclasses
:class:`Component`, sets ``kind`` and ``Config`` (the pydantic model of its config table), and is
registered with :func:`lstmac.controllers.register` (see ``docs/controllers.md``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import numpy as np
from pydantic import BaseModel, ValidationError

from lstmac._errors import ConfigError
from lstmac._jax import Array
from lstmac._strict import format_errors
from lstmac.core.actuator import Actuator
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.reference import Reference
from lstmac.core.sensors import Sensors
from lstmac.core.signals import Role
from lstmac.core.solvers import Solver

__all__ = [
    "Component",
    "Context",
    "Truth",
    "LoopModel",
    "Role",
    "BuildContext",
    "require_design",
    "validated",
    "check_step",
]

PyTree = Any


class Truth(NamedTuple):
    """What only a perfect-knowledge reference may read (``mpc``), at the start of a step.

    Attributes:
        x: the true augmented state [x_p; x_e] (n,) (no noise, no delay).
        x_m: the reference-model state (n,).
        surface: the lagged surface position (m,), or None without an actuator lag.
        pending: the commands already sent that reach the actuator at steps k, k+1, ...,
            k+d-1 (d, m) under a command delay of d steps, or None without one.
        with_f: ``with_f(solve, operand)`` calls ``solve(f, operand)`` with ``f(x_p, t)`` the
            uncertainty function of the segment active now (its gain and matched linear term
            included; a conditional over the schedule's functions); the future switches stay
            unknown.
    """

    x: Array
    x_m: Array
    surface: Array | None
    pending: Array | None
    with_f: Any


class LoopModel(NamedTuple):
    """The loop a component runs in (:meth:`Component.attach`): what a perfect model knows."""

    design: ClosedLoopDesign
    actuator: Actuator
    reference: Reference
    solver: Solver
    sensors: Sensors | None
    dt: float
    sampling: str = "stage"  # "stage" or "step": when the loop evaluates the controllers


class Context(NamedTuple):
    """What a component sees at one evaluation (one solver stage).

    Attributes:
        t: time (s).
        x: augmented state [x_p; x_e] (n,).
        x_m: reference-model state (n,).
        e: tracking error x - x_m (n,).
        x_p: plant state (n_p,).
        r: reference command (s,).
        step: index k of the current step (integer).
        u_bl: the baseline input -K x (m,).
        u_prev: the input the actuator applied at the previous step (m,).
        rate_flag: rate-saturation sign of the previous step (m,), -1/0/+1 (the rate clip bound).
        mag_flag: magnitude-saturation sign of the previous step (m,).
        f_true: the true uncertainty f(x_p, t) at this stage: handed to the bounds alone
            (:attr:`Component.sees_truth`); None for every other component.
        truth: in :meth:`Component.sample` only, the :class:`Truth` of the step (the true
            state and the active uncertainty function), for the perfect-knowledge bounds;
            None at the solver stages.
        surface: in :meth:`Component.sample` only, the actuator position the plant sees at the step
            start (m,): the lagged surface under an actuator lag, else ``u_prev`` (what a position
            sensor on the actuator measures); None at the solver stages.
        f_late: the true uncertainty of the segment that was active ``late`` steps ago, evaluated at
            this stage's true state (the bounds told of a switch late, ``oracle-measured``); zeros
            unless a component asks for it (:attr:`Component.late_truth`).
        u_cmd_prev: in :meth:`Component.sample` only, the command the loop computed at the previous
            step start, ``u_bl + every CONTROL`` (m,) (the initial actuator position at step 0); None
            at the solver stages.
    """

    t: Array
    x: Array
    x_m: Array
    e: Array
    x_p: Array
    r: Array
    step: Array
    u_bl: Array
    u_prev: Array
    rate_flag: Array
    mag_flag: Array
    f_true: Array
    truth: Truth | None = None
    surface: Array | None = None
    f_late: Array | None = None
    u_cmd_prev: Array | None = None


class BuildContext(NamedTuple):
    """What a component's factory gets besides its config.

    Attributes:
        design: the closed-loop design (plant, K, A_m, P).
        dt: the simulation step (s).
        actuator_limits: the plant's actuator limits (or None).
        load_model: reads a trained model folder into a compensator (given by the
            config layer, which sits above the model folders).
    """

    design: ClosedLoopDesign
    dt: float
    actuator_limits: Any = None
    load_model: Any = None


class Component(eqx.Module):
    """Base class of controller components.

    Subclasses set the class attributes ``kind`` (the registry key) and ``Config`` (a
    pydantic model whose defaults are the component's defaults), implement
    :meth:`signal_roles`, :meth:`evaluate` and :meth:`from_config`, and may override
    :meth:`init`, :meth:`sample` and :meth:`prepare`.
    """

    kind: ClassVar[str] = ""
    Config: ClassVar[type[BaseModel] | None] = None
    #: whether the loop hands this component the truth (``ctx.f_true``, ``ctx.f_late``, ``ctx.truth``):
    #: the bounds only (``lstmac.bounds``); every other component sees None there
    sees_truth: ClassVar[bool] = False

    @property
    def late_truth(self) -> int:
        """Steps by which the true uncertainty this component reads lags the switches (``Context.f_late``
        and ``Truth.with_f``): 0 for the bounds told at once and for every realisable controller."""
        return 0

    # ---------------------------------------------------------- signals
    def signal_roles(self) -> Mapping[str, Role]:
        """The signals this component emits, with their roles (insertion order kept)."""
        return {}

    @property
    def signals(self) -> tuple[str, ...]:
        """The names of the signals this component emits."""
        return tuple(self.signal_roles())

    def signal_shape(self, name: str, m: int) -> tuple[int, ...]:
        """Shape of one of this component's signals (default: one value per input)."""
        return (m,)

    def check(self, design: ClosedLoopDesign) -> None:
        """Raise :class:`~lstmac.ConfigError` if this component does not fit ``design``
        (built for another plant or design); the simulator calls it."""

    def sample_time(self) -> float | None:
        """The step this component was built for (a discrete law sampled every step, a model
        error from two states one step apart), or None if it works at any step.  The simulator
        refuses a component built for another step than its own."""
        return None

    def footprint(self, n_steps: int) -> tuple[int, int]:
        """``(bytes, loop iterations)`` that one rollout of ``n_steps`` steps costs this component
        beyond its state (which the simulator sizes itself) and one evaluation per stage: for
        example the minibatches and gradient steps of an inner training loop.  The simulator checks
        them against :mod:`lstmac.core.budget` before any work; the default is nothing."""
        return 0, 0

    def attach(self, model: LoopModel) -> Component:
        """The component that runs in this loop (the simulator calls it once, at construction).
        A law that models the loop's actuator and delays (``indi``, ``kf-dob``, the observers) or
        predicts with a perfect model (``mpc``) keeps what it needs of ``model`` here; the default is
        the component itself."""
        return self

    # ------------------------------------------------------------- loop
    def init(self, key: Array) -> tuple[PyTree, PyTree]:
        """Initial ``(continuous, discrete)`` states (``None`` for none)."""
        return None, None

    def prepare(self, n_steps: int) -> Component:
        """Hook run before a rollout of ``n_steps`` steps (e.g. to precompute a sequence)."""
        return self

    def sample(self, cont: PyTree, disc: PyTree, ctx: Context) -> PyTree:
        """Discrete update at the start of each step; returns the new discrete state."""
        return disc

    def evaluate(self, cont: PyTree, disc: PyTree, ctx: Context) -> tuple[dict[str, Array], PyTree]:
        """Signals and the time derivative of the continuous state at one solver stage."""
        raise NotImplementedError

    # ---------------------------------------------------------- factory
    @classmethod
    def from_config(cls, config: Any, build: BuildContext) -> Component:
        """Build the component from its validated config (see :mod:`lstmac.controllers.registry`)."""
        raise NotImplementedError(f"{cls.__name__} has no from_config")

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind or type(self).__name__}


# ------------------------------------------------------------------ argument checks
def require_design(design: Any, owner: str) -> ClosedLoopDesign:
    """``design`` itself, or a ConfigError naming ``owner`` if it is not a ClosedLoopDesign."""
    if not isinstance(design, ClosedLoopDesign):
        raise ConfigError(
            f"{owner} needs a ClosedLoopDesign (ClosedLoopDesign.from_plant(...)) as its first "
            f"argument, got {type(design).__name__} {design!r:.60}"
        )
    return design


def validated(model: type[BaseModel], owner: str, values: Mapping[str, Any]) -> Any:
    """``values`` validated by a component's config model: the Python constructor refuses exactly
    what the config file refuses, with the same one-line message."""
    try:
        return model.model_validate(dict(values))
    except ValidationError as exc:
        raise ConfigError(f"invalid {owner} arguments: {format_errors(exc)}") from None


def check_step(dt: Any, owner: str) -> float:
    """A positive, finite step in seconds, or a ConfigError naming ``owner``."""
    if (
        isinstance(dt, bool)
        or not isinstance(dt, (int, float, np.integer, np.floating))
        or not (math.isfinite(dt) and dt > 0)
    ):
        raise ConfigError(f"{owner} needs a positive, finite step dt in seconds, got {dt!r}")
    return float(dt)
