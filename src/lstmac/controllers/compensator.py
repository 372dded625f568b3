"""The recurrent compensator around a network strategy (paper eqs 21-33, 41-42, Remark 8).

Everything that is not the network lives here, once:

* the inputs (``inputs``, :data:`INPUTS`): the tracking error ``e`` (the paper's, normalised
  ``e_norm = (e - e_min) / (e_max - e_min)``, eq 33), the rate-saturation flag ``u_r`` in
  {+0.1, -0.1, 0} (eqs 41-42, the rate-informed variant), and beyond the paper the nominal model's
  one-step residual ``rho_k = pinv(Gamma) (x_k - Phi x_(k-1) - Gamma_m r_(k-1)) - a_(k-1)``
  (:mod:`lstmac.controllers._observer`; the actuator position ``a`` measured or modelled through
  the known limits, lag and command delay), the measured state ``x`` and the commanded and applied
  inputs ``[u_cmd_(k-1), a_(k-1)]``; every input but the flag is normalised like the error, by the
  extrema of the normalisation rollouts (docs/training.md);
* sampling every ``T`` seconds (``period`` steps) and hold in between (eqs 21, 22);
* the gain ``k_lstm`` (ramped from 0 to 1 in training; the recorded ``u_lstm`` is
  ``k_lstm`` times the network output);
* the zero-error offset (``zero_offset=True``, the default recipe, docs/training.md): the
  output the network gives for the constant input of ``e = 0`` is subtracted, so the
  compensator is exactly 0 while the error has stayed 0;
* the output bound of Remark 8 (:meth:`Compensator.output_bound`);
* the network's precision (``precision="float32"``, :meth:`Compensator.with_precision`): the
  weights, the recurrent state and the recorded internals in float32 while the plant, the
  reference model, the adaptive laws and the compensator's output ``u_lstm`` stay float64.
  The float32 network is a cast of the float64 (master) weights made once per rollout in
  :meth:`Compensator.prepare` and in :meth:`Compensator.offline_outputs` (differentiable, so
  training keeps float64 weights and optimiser state).  ``"float64"`` (the default) casts nothing.

The network (an LSTM now, a GRU next) is a strategy passed in
(:class:`~lstmac.controllers.networks.RecurrentNetwork`).
"""

from __future__ import annotations

import copy
from typing import Any, ClassVar, Literal, NamedTuple

import equinox as eqx
import numpy as np
from numpy.typing import ArrayLike
from pydantic import BaseModel, Field, field_validator

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp
from lstmac._strict import StrictModel
from lstmac.controllers._observer import (
    POSITIONS,
    ActuatorModel,
    Nominal,
    PositionState,
    init_position,
    last_position,
    residual,
)
from lstmac.controllers.networks import RecurrentNetwork
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.component import BuildContext, Component, Context, LoopModel
from lstmac.core.signals import Role

__all__ = [
    "Compensator",
    "CompensatorConfig",
    "CompensatorState",
    "RATE_FLAG_SCALE",
    "PRECISIONS",
    "INPUTS",
    "check_precision",
    "check_inputs",
    "input_widths",
    "cast_floating",
]

RATE_FLAG_SCALE = 0.1  # u_r = +-0.1 when the rate saturates (paper eq 41)

#: The compensator's inputs, in the order of its input vector where they are given in this order:
#: ``error`` (e, n), ``residual`` (rho, m), ``state`` (the measured x, n), ``input`` ([u_cmd_(k-1),
#: a_(k-1)], 2 m) and ``flag`` (the rate flag u_r, 1).
INPUTS = ("error", "residual", "state", "input", "flag")


def check_inputs(inputs: Any) -> tuple[str, ...]:
    """``inputs`` as a tuple if it is a non-empty list of distinct names of :data:`INPUTS`, else a ConfigError."""
    if isinstance(inputs, str) or not isinstance(inputs, (list, tuple)) or not inputs:
        raise ConfigError(f"the compensator's inputs must be a non-empty list of {list(INPUTS)}, got {inputs!r}")
    bad = [v for v in inputs if v not in INPUTS]
    if bad:
        raise ConfigError(f"unknown compensator input(s) {bad}; known: {list(INPUTS)}")
    if len(set(inputs)) != len(inputs):
        raise ConfigError(f"the compensator's inputs name one twice: {list(inputs)}")
    return tuple(inputs)


def input_widths(inputs: tuple[str, ...], n: int, m: int) -> dict[str, int]:
    """The width of each input, in order, for a design of n states and m inputs."""
    width = {"error": n, "residual": m, "state": n, "input": 2 * m, "flag": 1}
    return {name: width[name] for name in inputs}


#: The precisions a compensator's network can compute in.
PRECISIONS = ("float64", "float32")


def check_precision(precision: Any) -> str:
    """``precision`` if it is one of :data:`PRECISIONS`, else a :class:`~lstmac.ConfigError`."""
    if not isinstance(precision, str) or precision not in PRECISIONS:
        raise ConfigError(f"the compensator's precision must be one of {list(PRECISIONS)}, got {precision!r}")
    return precision


def cast_floating(tree: Any, dtype: Any) -> Any:
    """``tree`` with every floating-point array cast to ``dtype`` (differentiable: the cotangents
    flow back to the original dtype); other leaves unchanged."""
    return jax.tree.map(lambda a: jnp.asarray(a).astype(dtype) if eqx.is_inexact_array(a) else a, tree)


class CompensatorConfig(StrictModel):
    """Settings of the trained compensator in a loop (``[controller.lstm]``)."""

    model: str | None = Field(None, description="the trained model folder (lstmac train --out DIR)")
    k_lstm: float = Field(1.0, ge=0, description="gain on the network output (default 1)")
    precision: Literal["float64", "float32"] | None = Field(
        None, description="the network's precision in the loop (default: the model folder's own)"
    )
    inputs: list[str] | None = Field(
        None,
        description="the network's inputs, in order, of 'error' (the paper's), 'residual' (the nominal model's "
        "one-step residual), 'state', 'input' (the commanded and the applied input) and 'flag' (the rate "
        "flag); training: default ['error'] (with [train] rate_info, 'flag' after it); a model folder: "
        "its own (a value given must be the model's)",
    )
    position: Literal["measured", "modelled"] | None = Field(
        None,
        description="the actuator position the residual subtracts: the position sensor's ('measured', "
        "the training default) or the compensator's model of the actuator from the loop's commands "
        "through the known limits, lag and command delay ('modelled'); a model folder: its own",
    )

    @field_validator("inputs")
    @classmethod
    def _inputs(cls, v: list[str] | None) -> list[str] | None:
        if v is None:
            return v
        try:
            return list(check_inputs(v))
        except ConfigError as exc:
            raise ValueError(str(exc)) from None


class Memory(NamedTuple):
    """What the inputs beyond the error keep from the last step (in the discrete state)."""

    x_prev: Array  # the measured state at the last sample x_(k-1) (n,)
    r_prev: Array  # the command at the last sample r_(k-1) (s,)
    position: PositionState  # the actuator over the last step (measured or modelled)


class CompensatorState(NamedTuple):
    """The compensator's discrete state after a sample."""

    net: Any  # the network's recurrent state
    held: Array  # the output held until the next sample (m,), float64
    internals: dict[str, Array] | None  # the network's internals (record_internal)
    memory: Memory | None  # what the inputs beyond the paper's keep from the last step
    recorded: Array | None  # the raw input of this sample (record_input)


class Compensator(Component):
    """A recurrent network in the loop: inputs, normalisation, sampling period, hold, gain and zero offset.

    Arguments:
        net: the network (:class:`~lstmac.controllers.networks.LSTMNet`, ...).
        e_min, e_max: per-component normalisation constants of the normalised inputs (every input but
            the flag), in order: with the paper's input the error's (n,), from
            :func:`lstmac.normalisation_constants`.
        k_lstm: gain on the output (default 1; ramped from 0 during training).
        period: sampling period T in steps of dt (default 1: T = dt).
        rate_input: feed the rate-saturation flag as an extra input (the inputs' ``flag``).
        inputs: the inputs in order (:data:`INPUTS`); default ``("error",)``, with ``rate_input``
            ``("error", "flag")``.
        design, dt: the design and step of the nominal model; needed with the ``residual`` input.
        position: the actuator position the residual subtracts, ``"measured"`` or ``"modelled"``.
        zero_offset: subtract the output for the constant zero input.
        offset_samples: samples of the zero-input response, then held (default 1000).
        record_internal: also record the network's internals (training reuses them).
        record_input: also record the raw input vector ``<kind>_input`` (training and the
            normalisation read it).
        precision: ``"float64"`` (default) or ``"float32"``: the dtype the network computes in
            (weights, state, internals); its output and everything outside it stay float64.
    """

    kind: ClassVar[str] = "lstm"
    Config: ClassVar[type[BaseModel]] = CompensatorConfig

    net: RecurrentNetwork
    e_min: Array
    e_range: Array
    k_lstm: Array
    offset: Array | None
    proj0: Array | None
    w_delta: Array | None
    Phi: Array | None
    Gamma_m: Array | None
    Gamma_pinv: Array | None
    act: ActuatorModel | None
    period: int = eqx.field(static=True)
    offset_samples: int = eqx.field(static=True)
    input_names: tuple[str, ...] = eqx.field(static=True)
    widths: tuple[int, ...] = eqx.field(static=True)
    zero_offset: bool = eqx.field(static=True)
    record_internal: bool = eqx.field(static=True)
    record_input: bool = eqx.field(static=True)
    position: str = eqx.field(static=True)
    dt: float | None = eqx.field(static=True)
    precision: str = eqx.field(static=True, default="float64")

    def __init__(
        self,
        net: RecurrentNetwork,
        e_min: ArrayLike,
        e_max: ArrayLike,
        *,
        k_lstm: float = 1.0,
        period: int = 1,
        rate_input: bool = False,
        inputs: Any = None,
        design: ClosedLoopDesign | None = None,
        dt: float | None = None,
        position: str = "measured",
        zero_offset: bool = True,
        offset_samples: int = 1000,
        record_internal: bool = False,
        record_input: bool = False,
        precision: str = "float64",
    ) -> None:
        precision = check_precision(precision)
        if inputs is None:
            inputs = ("error", "flag") if rate_input else ("error",)
        inputs = check_inputs(inputs)
        if rate_input and "flag" not in inputs:
            raise ConfigError(f"rate_input = True needs 'flag' among the inputs, got {list(inputs)}")
        if position not in POSITIONS:
            raise ConfigError(f"the residual's position must be one of {list(POSITIONS)}, got {position!r}")
        e_min = np.asarray(e_min, dtype=float)
        e_max = np.asarray(e_max, dtype=float)
        if e_min.shape != e_max.shape or e_min.ndim != 1:
            raise ConfigError(
                f"normalisation constants must be vectors of equal length, got {e_min.shape}, {e_max.shape}"
            )
        rng = e_max - e_min
        if not np.all(np.isfinite(rng)) or np.any(rng <= 0):
            bad = [i for i, v in enumerate(rng) if not (np.isfinite(v) and v > 0)]
            what = "error" if inputs[0] == "error" and len(inputs) <= 2 and inputs[-1] in ("error", "flag") else "input"
            raise ConfigError(f"normalisation range e_max - e_min is zero or invalid for {what} component(s) {bad}")
        self.Phi = self.Gamma_m = self.Gamma_pinv = None
        self.act = None
        if "residual" in inputs or "input" in inputs:
            if design is None or dt is None:
                raise ConfigError(
                    f"the compensator's inputs {list(inputs)} need the design and the step (design=, dt=): "
                    "the residual's nominal model and the input's width"
                )
        if "residual" in inputs:
            assert design is not None and dt is not None
            nom = Nominal.of(design, float(dt))
            self.Phi, self.Gamma_m, self.Gamma_pinv = (
                jnp.asarray(nom.Phi),
                jnp.asarray(nom.Gamma_m),
                jnp.asarray(nom.Gamma_pinv),
            )
            self.act = ActuatorModel.ideal(design.plant.m, float(dt))
        n_norm = int(e_min.shape[0])
        n_flag = 1 if "flag" in inputs else 0
        m = net.output_size
        if design is not None:
            widths = input_widths(inputs, design.n, design.plant.m)
        else:  # the error and the state share what the residual and the input leave of the constants
            free = n_norm - sum(w for name, w in input_widths(inputs, 0, m).items() if name != "flag")
            count = sum(name in ("error", "state") for name in inputs)
            widths = input_widths(inputs, free // count if count else 0, m)
        want = sum(w for name, w in widths.items() if name != "flag")
        if n_norm != want:
            raise ConfigError(
                f"the inputs {list(inputs)} have {want} normalised components, the normalisation constants {n_norm}"
            )
        self.widths = tuple(widths.values())
        expected = n_norm + n_flag
        if net.input_size != expected:
            raise ConfigError(
                f"the {net.kind.upper()} has {net.input_size} inputs but needs {expected} "
                f"({n_norm} normalised components of {', '.join(i for i in inputs if i != 'flag')}"
                f"{' + rate flag' if n_flag else ''})"
            )
        if int(period) < 1:
            raise ConfigError(f"the compensator period must be >= 1 step, got {period}")
        if int(offset_samples) < 2:
            raise ConfigError(f"offset_samples must be >= 2, got {offset_samples}")
        self.net = net
        self.e_min = jnp.asarray(e_min)
        self.e_range = jnp.asarray(rng)
        self.k_lstm = jnp.asarray(float(k_lstm))
        self.period = int(period)
        self.input_names = inputs
        self.position = str(position)
        self.dt = None if dt is None else float(dt)
        self.zero_offset = bool(zero_offset)
        self.offset = None
        self.proj0 = None
        self.w_delta = None
        self.offset_samples = int(offset_samples)
        self.record_internal = bool(record_internal)
        self.record_input = bool(record_input)
        self.precision = precision

    @property
    def rate_input(self) -> bool:
        """Whether the rate flag is an input (the paper's rate-informed variant)."""
        return "flag" in self.input_names

    @property
    def plain(self) -> bool:
        """Whether the inputs are the paper's (the error, and the flag after it): nothing kept between samples."""
        return self.input_names in (("error",), ("error", "flag"))

    @property
    def input_name(self) -> str:
        """The recorded raw input vector (``record_input``): ``lstm_input`` (``<network kind>_input``)."""
        return f"{self.net.kind}_input"

    @classmethod
    def from_config(cls, config: CompensatorConfig, build: BuildContext) -> Compensator:
        """Load the trained model folder ``config.model`` (checked against the design and dt)."""
        if config.model is None:
            raise ConfigError(
                f"the {cls.kind} compensator needs a trained model folder: --model DIR "
                f'or [controller.{cls.kind}] model = "DIR"'
            )
        if build.load_model is None:
            raise ConfigError("no model loader given to build the compensator")
        comp = build.load_model(config.model)
        if comp.net.kind != cls.kind:
            raise ConfigError(
                f"the model folder {config.model} holds a {comp.net.kind.upper()} compensator; "
                f"use the controller kind {comp.net.kind!r} for it, not {cls.kind!r}"
            )
        if config.inputs is not None and tuple(config.inputs) != comp.input_names:
            raise ConfigError(
                f"the model folder {config.model} was trained on the inputs {list(comp.input_names)}, "
                f"[controller.{cls.kind}] inputs gives {config.inputs}: drop it, or train a model on those"
            )
        if config.position is not None and "residual" in comp.input_names and config.position != comp.position:
            raise ConfigError(
                f"the model folder {config.model} was trained with the {comp.position} actuator position, "
                f"[controller.{cls.kind}] position gives {config.position!r}"
            )
        comp = eqx.tree_at(lambda c: c.k_lstm, comp, jnp.asarray(float(config.k_lstm)))
        return comp if config.precision is None else comp.with_precision(config.precision)

    def check(self, design: ClosedLoopDesign) -> None:
        widths = input_widths(self.input_names, design.n, design.plant.m)
        n_norm = sum(w for name, w in widths.items() if name != "flag")
        if self.e_min.shape[0] != n_norm or self.net.output_size != design.plant.m:
            raise ConfigError(
                f"this compensator normalises {self.e_min.shape[0]} input components and has "
                f"{self.net.output_size} output(s); its inputs {list(self.input_names)} on this design have "
                f"{n_norm}, and the design has {design.plant.m} input(s)"
            )

    def sample_time(self) -> float | None:
        """The step of the residual's nominal model (None for the other inputs: any step)."""
        return self.dt if "residual" in self.input_names else None

    def attach(self, model: LoopModel) -> Compensator:
        """The loop's actuator and command delay, for the residual's modelled position."""
        if self.act is None:
            return self
        return eqx.tree_at(lambda c: c.act, self, ActuatorModel.of(model, self.net.output_size))

    # ----------------------------------------------------------- signals
    @property
    def output_name(self) -> str:
        """The recorded control contribution: ``u_lstm`` (``u_<network kind>``)."""
        return f"u_{self.net.kind}"

    def signal_roles(self) -> dict[str, Role]:
        """``u_lstm`` (CONTROL); with ``record_internal`` also the network's internals (INTERNAL)."""
        roles = {self.output_name: Role.CONTROL}
        if self.record_internal:
            roles.update({name: Role.INTERNAL for name in self.net.internal_signals()})
        if self.record_input:
            roles[self.input_name] = Role.INTERNAL
        return roles

    def signal_shape(self, name: str, m: int) -> tuple[int, ...]:
        if name == self.input_name:
            return (self.n_raw,)
        return self.net.internal_signals().get(name, (m,))

    @property
    def n_raw(self) -> int:
        """The length of the raw input vector: the normalised components and the flag."""
        return int(self.e_min.shape[0]) + (1 if self.rate_input else 0)

    def _blocks(self) -> list[tuple[str, int, int, int]]:
        """``(name, start in the raw vector, width, start in e_min)`` of each input, in order."""
        out, pos, norm = [], 0, 0
        for name, w in zip(self.input_names, self.widths):
            out.append((name, pos, w, norm))
            pos += w
            norm += 0 if name == "flag" else w
        return out

    def with_network(self, net: RecurrentNetwork, k_lstm: float | Array | None = None) -> Compensator:
        """The same compensator with other weights (and gain)."""
        k = self.k_lstm if k_lstm is None else jnp.asarray(k_lstm, jnp.float64)
        return eqx.tree_at(lambda c: (c.net, c.k_lstm), self, (net, k))

    # --------------------------------------------------------- precision
    @property
    def dtype(self) -> Any:
        """The dtype the network computes in (``jnp.float64`` or ``jnp.float32``)."""
        return jnp.float32 if self.precision == "float32" else jnp.float64

    def with_precision(self, precision: str) -> Compensator:
        """A copy whose network computes in ``precision`` (``"float64"`` or ``"float32"``).

        The weights given stay as they are (the float64 master weights); the cast happens in
        :meth:`prepare` and :meth:`offline_outputs`.  Call it before :meth:`prepare`.
        """
        precision = check_precision(precision)
        if precision == self.precision:
            return self
        if self.proj0 is not None:
            raise RuntimeError("with_precision needs a compensator that is not prepared yet")
        new = copy.copy(self)
        object.__setattr__(new, "precision", precision)
        return new

    def _to_net(self, tree: Any) -> Any:
        """``tree``'s floating arrays in the network's dtype (nothing at all in float64)."""
        return tree if self.precision == "float64" else cast_floating(tree, self.dtype)

    def _from_net(self, x: Array) -> Array:
        """A network output back in float64 (nothing in float64)."""
        return x if self.precision == "float64" else x.astype(jnp.float64)

    def output_bound(self) -> float:
        """Remark 8 bound on the compensator's output: the network's bound, twice with the zero
        offset (it subtracts a second output of the same network)."""
        return self.net.output_bound() * (2.0 if self.zero_offset else 1.0)

    # ----------------------------------------------------------- inputs
    def inputs(self, d: Array, rate_flag: Array | None = None) -> Array:
        """Network input for raw input vectors ``d`` (..., n_raw) (eq 33, 42).

        With the paper's inputs ``d`` may be the errors alone (..., n), the rate flags (..., m) given
        apart (zeros when None)."""
        if self.rate_input and d.shape[-1] == self.e_min.shape[0]:
            flag = jnp.zeros(d.shape[:-1] + (1,)) if rate_flag is None else rate_flag[..., :1]
            d = jnp.concatenate([d, flag], axis=-1) if self.input_names[-1] == "flag" else d
        parts = []
        for name, a, w, c in self._blocks():
            if name == "flag":
                parts.append(RATE_FLAG_SCALE * d[..., a : a + w])
            else:
                parts.append((d[..., a : a + w] - self.e_min[c : c + w]) / self.e_range[c : c + w])
        return parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=-1)

    def zero_input(self) -> Array:
        """The input for a zero raw input (``e = 0`` and no saturation)."""
        return self.inputs(jnp.zeros(self.n_raw))

    def _scale(self) -> Array:
        """The factor of each raw input component in the network input (1 / range; the flag's 0.1)."""
        parts = []
        for name, _, w, c in self._blocks():
            parts.append(jnp.full(w, RATE_FLAG_SCALE) if name == "flag" else 1.0 / self.e_range[c : c + w])
        return parts[0] if len(parts) == 1 else jnp.concatenate(parts)

    def raw_input(self, disc_memory: Memory | None, ctx: Context) -> tuple[Array, Memory | None]:
        """The raw input vector at this sample, and the memory for the next (the residual's last step)."""
        if disc_memory is None:  # the paper's inputs: nothing kept between samples
            return (jnp.concatenate([ctx.e, ctx.rate_flag[:1]]) if self.rate_input else ctx.e), None
        first = ctx.step == 0
        mem = disc_memory
        u_cmd_prev = ctx.u_prev if ctx.u_cmd_prev is None else ctx.u_cmd_prev
        blocks: list[Array] = []
        position = mem.position
        for name in self.input_names:
            if name == "error":
                blocks.append(ctx.e)
            elif name == "flag":
                blocks.append(ctx.rate_flag[:1])
            elif name == "state":
                blocks.append(ctx.x)
            elif name == "input":
                blocks.append(jnp.concatenate([u_cmd_prev, ctx.u_prev]))
            else:  # the residual of the nominal model over the last step
                assert self.act is not None and self.Gamma_pinv is not None
                assert self.Phi is not None and self.Gamma_m is not None
                p, _, _, position = last_position(self.act, self.position, mem.position, u_cmd_prev, ctx)
                rho = residual(self.Gamma_pinv, self.Phi, self.Gamma_m, ctx.x, mem.x_prev, mem.r_prev, p)
                blocks.append(jnp.where(first, jnp.zeros_like(rho), rho))
        d = blocks[0] if len(blocks) == 1 else jnp.concatenate(blocks)
        if "residual" not in self.input_names:
            return d, mem
        return d, Memory(ctx.x, ctx.r, position)

    # -------------------------------------------------------- component
    def init(self, key: Array) -> tuple[None, CompensatorState]:
        held = jnp.zeros(self.net.output_size)  # the held output: float64 in every precision
        internals = (
            {name: jnp.zeros(shape, dtype=self.dtype) for name, shape in self.net.internal_signals().items()}
            if self.record_internal
            else None
        )
        memory = None
        if not self.plain:  # the residual's last step (empty without the residual)
            m = self.net.output_size
            act = self.act if self.act is not None else ActuatorModel.ideal(m, 1.0)
            n = 0 if self.Phi is None else self.Phi.shape[0]
            s = 0 if self.Gamma_m is None else self.Gamma_m.shape[1]
            memory = Memory(jnp.zeros(n), jnp.zeros(s), init_position(act, m))
        recorded = jnp.zeros(self.n_raw) if self.record_input else None
        return None, CompensatorState(self._to_net(self.net.init_state()), held, internals, memory, recorded)

    def prepare(self, n_steps: int) -> Compensator:
        """Precompute what does not depend on the loop.

        The input projection is split as ``W_ih x + b = proj0 + w_delta^T d`` with
        ``proj0 = W_ih x(d=0) + b`` and ``d`` the raw input vector (the paper's: the error and the
        rate flag; the normalisation scales are folded into ``w_delta``, one row per input).
        Inside the scan, ``w_delta^T d`` is then a sum of a few scaled contiguous rows
        that XLA:CPU fuses with the recurrent product's output: about 0.5 us per step
        cheaper than a second matrix-vector kernel (``lstmac speed --only
        rollout_lstm``).  While ``d = 0`` the projection is exactly ``proj0``, so the
        zero-input response below is the loop's own arithmetic and ``u_lstm`` is
        exactly 0 while ``d`` is exactly 0.

        With ``precision="float32"``, ``proj0`` and ``w_delta`` are computed in float64 and then
        cast, and the prepared compensator holds a float32 copy of the network: the offset scan
        below and the loop then run the same float32 arithmetic.
        """
        W = self.net.input_weight
        proj0 = W @ self.zero_input() + self.net.input_bias
        w_delta = W.T * self._scale()[:, None]
        if self.precision == "float64":
            prepared = eqx.tree_at(lambda c: (c.proj0, c.w_delta), self, (proj0, w_delta), is_leaf=lambda x: x is None)
        else:
            proj0, w_delta = self._to_net((proj0, w_delta))
            prepared = eqx.tree_at(
                lambda c: (c.net, c.proj0, c.w_delta),
                self,
                (self._to_net(self.net), proj0, w_delta),
                is_leaf=lambda x: x is None,
            )
        if not self.zero_offset:
            return prepared
        net = prepared.net

        def body(state: Any, _: Any) -> tuple:
            u, state, _ = net.step_projected(proj0, state)
            return state, u

        _, offset = jax.lax.scan(body, net.init_state(), None, length=self.offset_samples)
        return eqx.tree_at(lambda c: c.offset, prepared, offset, is_leaf=lambda x: x is None)

    def _projection(self, d: Array) -> Array:
        """``W_ih x + b`` for the network input of the raw input ``d``, from the prepared split."""
        if self.proj0 is None or self.w_delta is None:
            raise RuntimeError("Compensator.prepare(n_steps) must run before a rollout")
        if self.precision != "float64":
            d = d.astype(self.dtype)
        if d.shape[0] > 8:
            return self.proj0 + d @ self.w_delta
        proj = self.proj0
        for j in range(d.shape[0]):
            proj = proj + d[j] * self.w_delta[j]
        return proj

    def zero_response(self, params: RecurrentNetwork) -> Array:
        """The network's outputs for the zero-error input over ``offset_samples`` samples.

        The offset subtracted at sample n is ``zero_response[min(n, offset_samples - 1)]``:
        the response settles to a fixed point within a few hundred samples, and holding
        its value after ``offset_samples`` keeps the loss and the loop identical and cheap.
        Computed in the compensator's precision from ``params`` (float64 weights), returned in float64.
        """
        return self._from_net(self._zero_sequence(self._to_net(params)))

    def _zero_sequence(self, net: RecurrentNetwork) -> Array:
        """:meth:`zero_response` of a network already in the compensator's precision, in that precision."""
        x0 = jnp.broadcast_to(self._to_net(self.zero_input()), (self.offset_samples, net.input_size))
        return net.sequence(x0)

    def offset_settled(self) -> float:
        """Change of the zero-error response over its last sample (0 when fully settled)."""
        z = np.asarray(self.zero_response(self.net))
        return float(np.max(np.abs(z[-1] - z[-2])))

    def sample(self, cont: None, disc: tuple, ctx: Context) -> tuple:
        state, held, internals, memory, recorded = disc
        d, memory = self.raw_input(memory, ctx)  # every step: the residual needs the last step

        def update(_: Any) -> tuple:
            u, new_state, inner = self.net.step_projected(self._projection(d), state)
            if self.zero_offset:
                if self.offset is None:
                    raise RuntimeError("Compensator.prepare(n_steps) must run before a rollout")
                n = jnp.minimum(ctx.step // self.period, self.offset.shape[0] - 1)
                u = u - self.offset[n]
            return new_state, self._from_net(u), (inner if self.record_internal else None)

        rec = d if self.record_input else None
        if self.period == 1:
            return CompensatorState(*update(None), memory, rec)
        new = jax.lax.cond(ctx.step % self.period == 0, update, lambda _: (state, held, internals), None)
        return CompensatorState(*new, memory, rec)

    def evaluate(self, cont: None, disc: tuple, ctx: Context) -> tuple[dict[str, Array], None]:
        _, held, internals, _, recorded = disc
        out = {self.output_name: self.k_lstm * held}
        if self.record_internal:
            out.update(internals)
        if self.record_input:
            out[self.input_name] = recorded
        return out, None

    def offline_outputs(
        self, params: RecurrentNetwork, e: Array, rate_flag: Array | None = None, record: dict[str, Array] | None = None
    ) -> Array:
        """The held outputs for a recorded sequence of samples (N, n_raw) of the raw input (the paper's
        inputs: the errors (N, n) with the rate flags apart): what the loop applied / k_lstm.

        ``record``: the loop's recorded internals for these samples (skips the forward pass).
        ``params`` are float64 (master) weights; with ``precision="float32"`` they, the inputs and
        the record are cast to float32, the network runs in float32, and the outputs come back in
        float64 (the gradients with respect to ``params`` flow through the casts, in float64).
        """
        x = self._to_net(self.inputs(e, rate_flag))
        net = self._to_net(params)
        out = net.sequence(x, self._to_net(record))
        if self.zero_offset:
            z = self._zero_sequence(net)
            idx = jnp.minimum(jnp.arange(x.shape[0]), self.offset_samples - 1)
            out = out - z[idx]
        return self._from_net(out)

    def summary(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "network": {"kind": self.net.kind, **self.net.hyperparameters()},
            "period_steps": self.period,
            "rate_input": self.rate_input,
            "inputs": list(self.input_names),
            **({"position": self.position} if "residual" in self.input_names else {}),
            "zero_offset": self.zero_offset,
            "offset_samples": self.offset_samples,
            "k_lstm": float(self.k_lstm),
            "precision": self.precision,
            "e_min": np.asarray(self.e_min).tolist(),
            "e_max": (np.asarray(self.e_min) + np.asarray(self.e_range)).tolist(),
        }


#: The compensator with an LSTM network, under its historical name.
LSTMCompensator = Compensator


class GRUCompensator(Compensator):
    """The compensator of a trained GRU (kind ``gru``: ``--controller ann+gru --model DIR``)."""

    kind: ClassVar[str] = "gru"
