"""Training's configuration: :class:`TrainConfig` (the ``[train]`` table, every default of
training) and :class:`TrainHyperparams`, its resolved form.

Only pydantic and the network registry: reading a config file never imports the trainer,
the optimiser or the worker threads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from lstmac._errors import ConfigError
from lstmac._strict import StrictModel, format_errors
from lstmac.controllers.networks import NETWORKS

__all__ = ["TrainConfig", "TrainHyperparams", "DIFFERENTIABLE_FIELDS", "LATER_DEFAULTS"]

#: the settings only the differentiable method reads (a run of another method does not depend on them)
DIFFERENTIABLE_FIELDS = ("tracking_peak", "tracking_rate", "peak_sharpness", "surrogate", "truncate", "base_gradient")
#: settings added after runs were written, at the value those runs had (left out of a fingerprint there)
LATER_DEFAULTS = {
    "base": "ann",
    "generator": 0,
    "val_generator": 0,
    "truncate": 0.0,
    "base_gradient": True,
    "keep_start": False,
}


class TrainConfig(StrictModel):
    """Compensator training (``lstmac train``, ``[train]``).  Paper values where the paper gives
    them; the rest are lstmac's choices, documented in docs/training.md.  These are the only
    defaults of training: :class:`TrainHyperparams` resolves them."""

    method: Literal["recipe", "paper", "differentiable"] = Field(
        "recipe",
        description="recipe (default: zero-error offset, relative loss, EMA 0.9 of the weights, best "
        "validation after the k_lstm ramp), paper (plain) or differentiable (the tracking cost of the closed loop "
        "itself, its gradient through the whole loop; the recipe's offset, EMA and best validation)",
    )
    tracking_peak: float = Field(
        0.5,
        ge=0,
        description="differentiable: weight of the smooth peak of |e_y| "
        "against the mean square tracking error (default 0.5)",
    )
    tracking_rate: float = Field(
        0.01,
        ge=0,
        description="differentiable: weight of the mean square input rate, relative to the rate limit (default 0.01)",
    )
    peak_sharpness: float = Field(
        20.0,
        gt=0,
        description="differentiable: the smooth peak's sharpness "
        "(log-mean-exp of beta |e_y| / e_scale over the samples, over beta; default 20)",
    )
    surrogate: Literal["straight-through", "smooth"] = Field(
        "straight-through", description="differentiable: the actuator clips' backward pass (lstmac.core.actuator)"
    )
    truncate: float = Field(
        0.0,
        ge=0,
        description="differentiable: truncated backpropagation, in windows of this "
        "many seconds (the gradient stops at the loop's state between them; a whole multiple of "
        "dt; default 0, the whole episode)",
    )
    base_gradient: bool = Field(
        True,
        description="differentiable: the gradient also flows through the base law's "
        "own state (its adaptation) from step to step; false takes that state as given at "
        "each step (default true)",
    )
    episodes: int = Field(600, ge=1, description="training episodes (paper: not given; default 600)")
    ramp_episodes: int = Field(
        30, ge=0, description="k_lstm ramps linearly from 0 to 1 over these episodes (default 30)"
    )
    grad_steps: int = Field(1, ge=1, description="gradient steps per episode on its sequence (default 1)")
    scales: list[Annotated[float, Field(gt=0)]] = Field(
        [0.2, 2.0], min_length=1, description="alternating f_train scales (paper: 0.2, 2)"
    )
    uncertainty: str = Field("paper-train", description="training schedule preset (default paper-train)")
    duration: float = Field(60.0, gt=0, description="seconds per episode (default 60, the length of f_train)")
    hidden_size: int = Field(128, ge=1, le=4096, description="LSTM hidden units (default 128, paper; at most 4096)")
    T: float | None = Field(None, gt=0, description="LSTM sampling time in s (default dt)")
    lr: float = Field(1e-3, gt=0, description="Adam learning rate (default 1e-3, paper)")
    lr_schedule: Literal["constant", "cosine"] = Field(
        "constant", description="constant (default, paper) or cosine: from lr down to lr * lr_final over the episodes"
    )
    lr_final: float = Field(
        0.01, gt=0, le=1, description="the cosine schedule's last rate, a fraction of lr (default 0.01)"
    )
    l2: float = Field(1e-4, ge=0, description="coupled L2 on the weights (default 1e-4, paper)")
    beta1: float = Field(0.9, gt=0, lt=1, description="Adam gradient decay (default 0.9, paper)")
    beta2: float = Field(0.999, gt=0, lt=1, description="Adam squared-gradient decay (default 0.999, paper)")
    clip: float = Field(1.0, gt=0, description="gradient clipping threshold (default 1, paper)")
    clip_mode: Literal["per-parameter", "global", "none"] = Field(
        "per-parameter", description="per-parameter L2 norm (MATLAB's default, used by the paper), global or none"
    )
    zero_offset: bool | None = Field(None, description="subtract the zero-error output (default: on for recipe)")
    keep_best: bool | None = Field(None, description="keep the best-validation parameters (default: on for recipe)")
    keep_best_from: int | None = Field(
        None,
        ge=0,
        description="first episode that may be kept as the best (default: ramp_episodes, the end of the ramp)",
    )
    keep_start: bool = Field(
        False,
        description="with keep_best and a warm start: the start's own weights are a candidate too, scored on "
        "this training's validation before the first episode (the training never keeps worse weights than "
        "it started from; default off)",
    )
    output_penalty: float = Field(0.0, ge=0, description="weight of mean(u_lstm^2) in the loss (default 0)")
    relative_loss: bool | None = Field(
        None, description="divide each episode's MSE by its target power (default: on for recipe)"
    )
    ema: float | None = Field(
        None,
        ge=0,
        lt=1,
        description="moving average of the parameters, validated and kept (default: 0.9 for recipe, 0 = off)",
    )
    offset_samples: int = Field(1000, ge=2, description="samples of the zero-error response, then held")
    val_every: int = Field(5, ge=1, description="validate every N episodes (default 5)")
    val_scales: list[Annotated[float, Field(gt=0)]] = Field(
        [0.5, 1.0], description="f_train scales in the validation set (never f_test)"
    )
    val_random: int = Field(4, ge=0, description="random schedules in the validation set")
    val_random_gain: float = Field(2.0, gt=0, description="random schedules use gains in [-g, g] (default 2)")
    val_generator: int = Field(
        0,
        ge=0,
        le=1000,
        description="validation also on this many schedules of the Monte "
        "Carlo generator's train split at their own scale (never its test split): the first "
        "ones after the training episodes' (see generator) on which the base law alone holds; "
        "a model that breaks one of them scores inf, so the kept model holds at the test's "
        "scale (default 0)",
    )
    checkpoint_every: int = Field(20, ge=1, description="checkpoint every N episodes")
    normalisation_runs: int = Field(
        1000, ge=1, le=100_000, description="z: normalisation runs (default 1000, paper; at most 100 000)"
    )
    rate_info: bool = Field(False, description="feed the rate-saturation flag u_r as a 4th input (Section IV-C)")
    init_model: str | None = Field(None, description="warm start from a trained model folder (extra inputs start at 0)")
    network: str = Field("lstm", description="the compensator's network (default lstm, paper)")
    generator: int = Field(
        0,
        ge=0,
        le=1000,
        description="episodes also run on this many schedules of the Monte "
        "Carlo generator's train split (never its test split), in rotation with the scales of "
        "the training schedule; the first ones on which the base law alone holds (default 0: "
        "the training schedule only)",
    )
    base: str = Field(
        "ann",
        description="the adaptive law the compensator is trained over and runs on, any "
        "registered kind (ann, the paper's and the default; cl-mrac, l1, mrac, deep-mrac, lb-lstm), "
        "with its values from [controller.<base>], or 'baseline' (the LQR alone: the compensator is the "
        "only adaptive element); the supervised target is -f_tilde of its estimate f_hat (-f over the "
        "baseline)",
    )
    precision: Literal["float64", "float32"] = Field(
        "float64",
        description="the network's dtype in the training and validation rollouts (and in the saved "
        "model); the loss, its BPTT, the weights, the optimiser and everything outside the network stay float64 "
        "(default float64)",
    )

    @field_validator("network")
    @classmethod
    def _known_network(cls, v: str) -> str:
        if v not in NETWORKS:
            raise ValueError(f"unknown network {v!r}; known: {sorted(NETWORKS)}")
        return v

    @field_validator("base")
    @classmethod
    def _known_base(cls, v: str) -> str:
        from lstmac.controllers.registry import kinds, model_kinds

        bases = [
            k
            for k in kinds()
            if k not in model_kinds() and k not in ("oracle", "oracle-measured", "mpc", "mpc-measured", "clairvoyant")
        ] + ["baseline"]
        if v not in bases:
            raise ValueError(f"unknown base law {v!r}; a compensator runs over one of: {', '.join(sorted(bases))}")
        return v

    @model_validator(mode="after")
    def _differentiable_fields_need_the_method(self) -> TrainConfig:
        """A field that only the differentiable method reads, set away from its default for another
        method, would change nothing: refused (a resolved config, with every default written out, passes)."""
        if self.method != "differentiable":
            fields = type(self).model_fields
            moved = [n for n in DIFFERENTIABLE_FIELDS if getattr(self, n) != fields[n].default]
            if moved:
                raise ValueError(
                    f"{', '.join(moved)}: read by method = 'differentiable' alone (this training's method is "
                    f"{self.method!r}): drop it or set method = 'differentiable'"
                )
        return self


@dataclass(frozen=True)
class TrainHyperparams:
    """Training hyper-parameters resolved from a :class:`TrainConfig` (which holds the defaults).

    The method's switches are resolved (``recipe`` and ``differentiable`` turn on the zero
    offset, the relative loss, the EMA 0.9 and the best-validation checkpoint; ``paper`` leaves
    them off unless set), and T is converted to ``period`` steps of dt.  Build it with
    :meth:`from_config` or :meth:`defaults`.
    """

    episodes: int
    ramp_episodes: int
    grad_steps: int
    scales: tuple[float, ...]
    duration: float
    hidden_size: int
    period: int
    lr: float
    lr_schedule: str
    lr_final: float
    l2: float
    beta1: float
    beta2: float
    clip: float
    clip_mode: str
    zero_offset: bool
    keep_best: bool
    keep_best_from: int | None
    keep_start: bool
    output_penalty: float
    relative_loss: bool
    ema: float
    offset_samples: int
    val_every: int
    val_scales: tuple[float, ...]
    val_random: int
    val_random_gain: float
    checkpoint_every: int
    rate_info: bool
    network: str
    precision: str = "float64"
    method: str = "recipe"
    tracking_peak: float = 0.5
    tracking_rate: float = 0.01
    peak_sharpness: float = 20.0
    surrogate: str = "straight-through"
    truncate: int = 0  # steps of dt per window of truncated backpropagation (0: the whole episode)
    base_gradient: bool = True
    generator: int = 0
    val_generator: int = 0
    #: the compensator's inputs as given (``[controller.<network>] inputs``); () for the paper's
    inputs: tuple[str, ...] = ()
    position: str = "measured"  # the actuator position the residual subtracts

    @property
    def input_names(self) -> tuple[str, ...]:
        """The network's inputs: as given (default the error), with the rate flag after them under ``rate_info``."""
        names = self.inputs or ("error",)
        return (*names, "flag") if self.rate_info and "flag" not in names else tuple(names)

    @property
    def plain_inputs(self) -> bool:
        """Whether the inputs are the paper's (the error, and the rate flag after it)."""
        return self.input_names in (("error",), ("error", "flag"))

    @classmethod
    def from_config(cls, train: TrainConfig, dt: float) -> TrainHyperparams:
        """Resolve the pydantic training config (T in steps of dt, the method's switches)."""
        recipe = train.method in ("recipe", "differentiable")
        T = dt if train.T is None else train.T
        period = round(T / dt)
        if period < 1 or abs(period * dt - T) > 1e-9:
            raise ConfigError(f"the sampling time T = {T} s must be a whole multiple of dt = {dt} s")
        truncate = round(train.truncate / dt)
        if abs(truncate * dt - train.truncate) > 1e-9 or (train.truncate > 0 and truncate < 1):
            raise ConfigError(f"[train] truncate = {train.truncate} s must be a whole multiple of dt = {dt} s")
        return cls(
            episodes=train.episodes,
            ramp_episodes=train.ramp_episodes,
            grad_steps=train.grad_steps,
            scales=tuple(train.scales),
            duration=train.duration,
            hidden_size=train.hidden_size,
            period=period,
            lr=train.lr,
            lr_schedule=train.lr_schedule,
            lr_final=train.lr_final,
            l2=train.l2,
            beta1=train.beta1,
            beta2=train.beta2,
            clip=train.clip,
            clip_mode=train.clip_mode,
            zero_offset=recipe if train.zero_offset is None else train.zero_offset,
            keep_best=recipe if train.keep_best is None else train.keep_best,
            keep_best_from=train.keep_best_from,
            keep_start=train.keep_start,
            output_penalty=train.output_penalty,
            relative_loss=recipe if train.relative_loss is None else train.relative_loss,
            ema=(0.9 if recipe else 0.0) if train.ema is None else train.ema,
            offset_samples=train.offset_samples,
            val_every=train.val_every,
            val_scales=tuple(train.val_scales),
            val_random=train.val_random,
            val_random_gain=train.val_random_gain,
            checkpoint_every=train.checkpoint_every,
            rate_info=train.rate_info,
            network=train.network,
            precision=train.precision,
            method=train.method,
            tracking_peak=train.tracking_peak,
            tracking_rate=train.tracking_rate,
            peak_sharpness=train.peak_sharpness,
            surrogate=train.surrogate,
            truncate=truncate,
            base_gradient=train.base_gradient,
            generator=train.generator,
            val_generator=train.val_generator,
        )

    @classmethod
    def defaults(cls, dt: float = 0.01, **overrides: Any) -> TrainHyperparams:
        """The defaults of :class:`TrainConfig` with some fields changed (validated)."""
        try:
            return cls.from_config(TrainConfig(**overrides), dt)
        except ValidationError as exc:
            raise ConfigError(f"invalid [train] values: {format_errors(exc)}") from None


def quick_overrides() -> dict[str, Any]:
    """A small version for smoke tests and CI: few episodes and runs, same code paths."""
    return {
        "train": {
            "episodes": 4,
            "ramp_episodes": 2,
            "val_every": 2,
            "checkpoint_every": 2,
            "normalisation_runs": 16,
            "val_random": 1,
            "val_scales": [0.5],
        }
    }


def saturation_quick_overrides() -> dict[str, Any]:
    """The quick budget for the saturation fine-tuning (its validation scale stays inside the elevator's authority)."""
    return {**quick_overrides()["train"], "val_scales": [0.08]}
