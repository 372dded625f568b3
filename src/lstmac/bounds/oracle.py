"""The perfect-knowledge canceller (kind ``oracle``): ``u = -K x - f(x, t)`` with the true f.

Nobody can build it: it reads the true uncertainty from the loop (``Context.f_true``) at
every solver stage, so its command is as good as a continuous-time canceller can be.  Sent
through the same actuator as every other controller, it is one of the benchmark's three
bounds, and it is not a floor: under the elevator limits it cancels f rather than
minimising the error, and the causal limit ``mpc`` and the clairvoyant optimum lie below it
(docs/benchmark.md, "Bounds").  Under the b747 elevator limits on f_test x 1 (0-60 s)
it peaks at 0.501 deg/s after the 34 s switch, with RMS e_q 0.074 deg/s and peak e_alpha
0.171 deg (``lstmac simulate --controller oracle --saturation --duration 60``).  docs/method.md
section 3 quotes about 0.54, 0.081 and 0.19: that reading corresponds to a canceller whose
command is held over each step (measured here: 0.532, 0.079 and 0.182 deg/s with the
applied input held over the step).  Without actuator limits it cancels f exactly and the
tracking error stays at rounding level; there no command held over a step can match it.

``oracle-measured`` (:class:`MeasuredOracle`) is the same canceller told of each change of the
uncertainty ``late`` samples late (default 1): at step k it cancels the function of the segment
that was active at ``t_(k-late)``, evaluated at the true state, so the first ``late`` steps of a
segment run on the previous segment's function.  A controller that measures sees a switch at
``t_k`` only in the sample at ``t_(k+1)``: this is the limit such a controller can reach with the
canceller's law, where ``oracle`` is a bound on information nobody has (docs/benchmark.md,
"Bounds").  It reads the noise-free state and the true f, so in the real setting it stays a
lower reference.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
from pydantic import BaseModel, Field

from lstmac._jax import Array
from lstmac._strict import StrictModel
from lstmac.core.component import BuildContext, Component, Context
from lstmac.core.signals import Role

__all__ = ["Oracle", "OracleConfig", "MeasuredOracle", "MeasuredOracleConfig"]

#: the most samples a measured reference may be told late
MAX_LATE = 100


class OracleConfig(StrictModel):
    """The oracle has no config values."""


class Oracle(Component):
    """Cancels the true matched uncertainty: ``u_oracle = -f(x_p, t)`` (CONTROL), ``f_hat_oracle = f`` (ESTIMATE)."""

    kind: ClassVar[str] = "oracle"
    sees_truth: ClassVar[bool] = True
    Config: ClassVar[type[BaseModel]] = OracleConfig

    @classmethod
    def from_config(cls, config: OracleConfig, build: BuildContext) -> Oracle:
        return cls()

    def signal_roles(self) -> dict[str, Role]:
        return {"u_oracle": Role.CONTROL, "f_hat_oracle": Role.ESTIMATE}

    def evaluate(self, cont: None, disc: None, ctx: Context) -> tuple[dict[str, Array], None]:
        return {"u_oracle": -ctx.f_true, "f_hat_oracle": ctx.f_true}, None


class MeasuredOracleConfig(StrictModel):
    """Settings of the canceller told late (``[controller.oracle-measured]``)."""

    late: int = Field(
        1,
        ge=1,
        le=MAX_LATE,
        description="samples by which it learns of each change of the "
        "uncertainty (default 1: what a measurement reveals)",
    )


class MeasuredOracle(Oracle):
    """The canceller told of each switch ``late`` samples late (see the module docstring):
    ``u_oracle = -f_(k-late)(x_p, t)`` (CONTROL), ``f_hat_oracle = f_(k-late)`` (ESTIMATE).

    Arguments:
        late: samples by which it learns of each change of the uncertainty (default 1).
    """

    kind: ClassVar[str] = "oracle-measured"
    Config: ClassVar[type[BaseModel]] = MeasuredOracleConfig

    late: int = eqx.field(static=True, default=1)

    def __init__(self, late: int = 1) -> None:
        from lstmac.core.component import validated

        self.late = int(validated(MeasuredOracleConfig, "MeasuredOracle (oracle-measured)", {"late": late}).late)

    @classmethod
    def from_config(cls, config: MeasuredOracleConfig, build: BuildContext) -> MeasuredOracle:
        return cls(late=config.late)

    @property
    def late_truth(self) -> int:
        return self.late

    def summary(self) -> dict:
        return {"kind": self.kind, "late": self.late}

    def evaluate(self, cont: None, disc: None, ctx: Context) -> tuple[dict[str, Array], None]:
        return {"u_oracle": -ctx.f_late, "f_hat_oracle": ctx.f_late}, None
