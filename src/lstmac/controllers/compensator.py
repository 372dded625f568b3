"""The recurrent compensator around a network strategy (paper eqs 21-33, 41-42, Remark 8).

Everything that is not the network lives here, once:

* normalisation of the input: ``e_norm = (e - e_min) / (e_max - e_min)`` (eq 33), plus the
  rate-saturation flag ``u_r`` in {+0.1, -0.1, 0} (eqs 41-42) in the rate-informed variant;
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
from typing import Any, ClassVar, Literal

import equinox as eqx
import numpy as np
from pydantic import BaseModel, Field

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp
from lstmac._strict import StrictModel
from lstmac.controllers.networks import RecurrentNetwork
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.component import BuildContext, Component, Context
from lstmac.core.signals import Role

__all__ = ["Compensator", "CompensatorConfig", "RATE_FLAG_SCALE", "PRECISIONS", "check_precision", "cast_floating"]

RATE_FLAG_SCALE = 0.1  # u_r = +-0.1 when the rate saturates (paper eq 41)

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


class Compensator(Component):
    """A recurrent network in the loop: normalisation, sampling period, hold, gain and zero offset.

    Arguments:
        net: the network (:class:`~lstmac.controllers.networks.LSTMNet`, ...).
        e_min, e_max: per-component normalisation constants (n,), from
            :func:`lstmac.normalisation_constants`.
        k_lstm: gain on the output (default 1; ramped from 0 during training).
        period: sampling period T in steps of dt (default 1: T = dt).
        rate_input: feed the rate-saturation flag as an extra input.
        zero_offset: subtract the output for the constant zero-error input.
        offset_samples: samples of the zero-error response, then held (default 1000).
        record_internal: also record the network's internals (training reuses them).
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
    period: int = eqx.field(static=True)
    offset_samples: int = eqx.field(static=True)
    rate_input: bool = eqx.field(static=True)
    zero_offset: bool = eqx.field(static=True)
    record_internal: bool = eqx.field(static=True)
    precision: str = eqx.field(static=True, default="float64")

    def __init__(
        self,
        net: RecurrentNetwork,
        e_min: Any,
        e_max: Any,
        *,
        k_lstm: float = 1.0,
        period: int = 1,
        rate_input: bool = False,
        zero_offset: bool = True,
        offset_samples: int = 1000,
        record_internal: bool = False,
        precision: str = "float64",
    ) -> None:
        precision = check_precision(precision)
        e_min = np.asarray(e_min, dtype=float)
        e_max = np.asarray(e_max, dtype=float)
        if e_min.shape != e_max.shape or e_min.ndim != 1:
            raise ConfigError(
                f"normalisation constants must be vectors of equal length, got {e_min.shape}, {e_max.shape}"
            )
        rng = e_max - e_min
        if not np.all(np.isfinite(rng)) or np.any(rng <= 0):
            bad = [i for i, v in enumerate(rng) if not (np.isfinite(v) and v > 0)]
            raise ConfigError(f"normalisation range e_max - e_min is zero or invalid for error component(s) {bad}")
        expected = e_min.shape[0] + (1 if rate_input else 0)
        if net.input_size != expected:
            raise ConfigError(
                f"the {net.kind.upper()} has {net.input_size} inputs but needs {expected} "
                f"({e_min.shape[0]} error components{' + rate flag' if rate_input else ''})"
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
        self.rate_input = bool(rate_input)
        self.zero_offset = bool(zero_offset)
        self.offset = None
        self.proj0 = None
        self.w_delta = None
        self.offset_samples = int(offset_samples)
        self.record_internal = bool(record_internal)
        self.precision = precision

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
        comp = eqx.tree_at(lambda c: c.k_lstm, comp, jnp.asarray(float(config.k_lstm)))
        return comp if config.precision is None else comp.with_precision(config.precision)

    def check(self, design: ClosedLoopDesign) -> None:
        if self.e_min.shape[0] != design.n or self.net.output_size != design.plant.m:
            raise ConfigError(
                f"this compensator normalises {self.e_min.shape[0]} error components and has "
                f"{self.net.output_size} output(s); the design has {design.n} and {design.plant.m} input(s)"
            )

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
        return roles

    def signal_shape(self, name: str, m: int) -> tuple[int, ...]:
        return self.net.internal_signals().get(name, (m,))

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
    def inputs(self, e: Array, rate_flag: Array | None = None) -> Array:
        """Network input for errors ``e`` (..., n) and rate flags (..., m) (eq 33, 42)."""
        x = (e - self.e_min) / self.e_range
        if self.rate_input:
            flag = jnp.zeros(x.shape[:-1] + (1,)) if rate_flag is None else rate_flag[..., :1]
            x = jnp.concatenate([x, RATE_FLAG_SCALE * flag], axis=-1)
        return x

    def zero_input(self) -> Array:
        """The input for ``e = 0`` and no saturation."""
        return self.inputs(jnp.zeros_like(self.e_min))

    # -------------------------------------------------------- component
    def init(self, key: Array) -> tuple[None, tuple]:
        held = jnp.zeros(self.net.output_size)  # the held output: float64 in every precision
        internals = (
            {name: jnp.zeros(shape, dtype=self.dtype) for name, shape in self.net.internal_signals().items()}
            if self.record_internal
            else None
        )
        return None, (self._to_net(self.net.init_state()), held, internals)

    def prepare(self, n_steps: int) -> Compensator:
        """Precompute what does not depend on the loop.

        The input projection is split as ``W_ih x + b = proj0 + w_delta^T d`` with
        ``proj0 = W_ih x(e=0) + b`` and ``d = [e, u_r]`` the raw error and rate flag
        (the normalisation scales are folded into ``w_delta``, one row per input).
        Inside the scan, ``w_delta^T d`` is then a sum of a few scaled contiguous rows
        that XLA:CPU fuses with the recurrent product's output: about 0.5 us per step
        cheaper than a second matrix-vector kernel (``lstmac speed --only
        rollout_lstm``).  While ``d = 0`` the projection is exactly ``proj0``, so the
        zero-error response below is the loop's own arithmetic and ``u_lstm`` is
        exactly 0 while ``e`` is exactly 0.

        With ``precision="float32"``, ``proj0`` and ``w_delta`` are computed in float64 and then
        cast, and the prepared compensator holds a float32 copy of the network: the offset scan
        below and the loop then run the same float32 arithmetic.
        """
        W = self.net.input_weight
        scale = 1.0 / self.e_range
        if self.rate_input:
            scale = jnp.concatenate([scale, jnp.full(self.net.input_size - scale.shape[0], RATE_FLAG_SCALE)])
        proj0 = W @ self.zero_input() + self.net.input_bias
        w_delta = W.T * scale[:, None]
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

    def _projection(self, e: Array, rate_flag: Array) -> Array:
        """``W_ih x + b`` for the network input of ``e`` and the rate flag, from the prepared split."""
        if self.proj0 is None or self.w_delta is None:
            raise RuntimeError("Compensator.prepare(n_steps) must run before a rollout")
        d = jnp.concatenate([e, rate_flag[:1]]) if self.rate_input else e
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
        state, held, internals = disc

        def update(_: Any) -> tuple:
            u, new_state, inner = self.net.step_projected(self._projection(ctx.e, ctx.rate_flag), state)
            if self.zero_offset:
                if self.offset is None:
                    raise RuntimeError("Compensator.prepare(n_steps) must run before a rollout")
                n = jnp.minimum(ctx.step // self.period, self.offset.shape[0] - 1)
                u = u - self.offset[n]
            return new_state, self._from_net(u), (inner if self.record_internal else None)

        if self.period == 1:
            return update(None)
        return jax.lax.cond(ctx.step % self.period == 0, update, lambda _: disc, None)

    def evaluate(self, cont: None, disc: tuple, ctx: Context) -> tuple[dict[str, Array], None]:
        _, held, internals = disc
        out = {self.output_name: self.k_lstm * held}
        if self.record_internal:
            out.update(internals)
        return out, None

    def offline_outputs(
        self, params: RecurrentNetwork, e: Array, rate_flag: Array | None = None, record: dict[str, Array] | None = None
    ) -> Array:
        """The held outputs for a recorded sequence of samples (N, n): what the loop applied / k_lstm.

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
