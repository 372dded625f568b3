"""Campaign files: what a comparison (``lstmac compare``) runs, validated before any work.

A campaign is a TOML file (the project's own live in ``campaigns/``)::

    title = "every controller on the same benchmark"
    settings = ["ideal", "limits", "real"]
    peers = ["baseline", "ann", "mrac", "cl-mrac", "l1", "deep-mrac", "lb-lstm", "indi", "eso", "kf-dob"]
    bounds = ["oracle", "oracle-measured", "mpc", "mpc-measured", "clairvoyant"]
    mpc_horizon = 0.25          # the receding-horizon bounds' horizon (s)
    tuned = "package"           # the peers' values: the package's tuned.toml, or a tuned file's path

    [[chain]]                   # a training chain: its rows join every case of its plant
    plant = "b747"
    network = "lstm"            # base = "ann", method = "supervised" (the presets' recipe) by default
    seeds = [0, 1, 2]

    [[case]]
    name = "b747-large"
    plant = "b747"
    schedule = "paper-test"     # a schedule preset at a scale, or "random" (the Monte Carlo generator)
    scale = 1.0

    [[case]]
    name = "b747-random"
    plant = "b747"
    schedule = "random"
    runs = 200
    bound_runs = 10         # mpc, mpc-measured and the clairvoyant on the first 10 schedules

    [sweep]
    settings = ["ideal", "limits"]  # the ANN's F = G sweep on paper-test x 1

Every controller of a case runs on the same schedules with the same run seeds; a learned row (a
chain's) is the median over its seeds' models.  On a random case the cheap bounds (``oracle``,
``oracle-measured``) run on every schedule and the others on the first ``bound_runs`` (the
clairvoyant passes over a schedule where its start diverges, and says so).
"""

from __future__ import annotations

import hashlib
import json
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, model_validator

from lstmac._errors import ConfigError
from lstmac._strict import StrictModel, format_errors
from lstmac.experiments.chain import ALL_METHODS, BASES, Chain

__all__ = [
    "Campaign",
    "CaseSpec",
    "ChainSpec",
    "EffortSpec",
    "SweepSpec",
    "load_campaign",
    "CHEAP_BOUNDS",
    "HORIZON_BOUNDS",
]

#: the bounds run on every schedule of a random case; the others on its first ``bound_runs``
CHEAP_BOUNDS = ("oracle", "oracle-measured")
#: the receding-horizon bounds (their horizon is the campaign's ``mpc_horizon``)
HORIZON_BOUNDS = ("mpc", "mpc-measured")
ALL_BOUNDS = (*CHEAP_BOUNDS, *HORIZON_BOUNDS, "clairvoyant")
#: plant -> the length of a fixed schedule's run (s); a random case's runs last 60 s
CASE_DURATION = {"b747": 60.0, "wing-rock": 110.0}
#: the most schedules of one case
MAX_RUNS = 100_000


SettingName = Literal["ideal", "limits", "real"]


def _all_settings() -> list[SettingName]:
    return ["ideal", "limits", "real"]


def _ideal_and_limits() -> list[SettingName]:
    return ["ideal", "limits"]


class ChainSpec(StrictModel):
    """A training chain (:class:`lstmac.experiments.chain.Chain`): its rows join every case of its plant."""

    plant: str = "b747"
    base: str = Field("ann", description=f"the base law: {', '.join(BASES)}")
    network: Literal["lstm", "gru"] = "lstm"
    method: str = Field("supervised", description=f"the training method: {', '.join(ALL_METHODS)}")
    seeds: list[Annotated[int, Field(ge=0, le=2**63 - 1)]] = Field(
        default_factory=lambda: [0, 1, 2], min_length=1, max_length=16
    )
    episodes: int | None = Field(None, ge=1, le=100_000, description="episodes per stage (None: the recipe)")
    generator: int = Field(8, ge=0, le=1000)
    train: dict[str, Any] = Field(default_factory=dict, description="more [train] values of every stage")
    differentiable: dict[str, Any] = Field(default_factory=dict, description="more [train] values there")

    @model_validator(mode="after")
    def _train_values(self) -> ChainSpec:
        """``train`` and ``differentiable`` hold [train] keys and values, checked here (before any
        stage trains) as a stage reads them: ``train`` in every stage, both in a differentiable one."""
        from lstmac.config.training import TrainConfig

        own = {"method", "episodes", "generator"}  # the chain sets them per stage
        for where, values in (("train", self.train), ("differentiable", self.differentiable)):
            bad = sorted(own & set(values))
            if bad:
                raise ValueError(
                    f"[chain.{where}] {', '.join(bad)}: the chain sets these for each stage: give the chain's own "
                    "method, episodes and generator"
                )
        checks = []
        if self.method in ("supervised", "warm", "fine"):  # the methods with a supervised (recipe) stage
            checks.append(("train", {**self.train, "method": "recipe"}))
        if self.method != "supervised":
            checks.append(("train", {**self.train, "method": "differentiable"}))
            merged = {**self.train, "keep_best": True, **self.differentiable, "method": "differentiable"}  # as a stage
            if merged.get("keep_start", merged["keep_best"]) and not merged["keep_best"]:
                raise ValueError("[chain.differentiable] keep_start = true needs keep_best = true")
            checks.append(("differentiable", merged))
        elif self.differentiable:
            raise ValueError("[chain.differentiable] values for a supervised chain, which has no differentiable stage")
        for where, values in checks:
            try:
                TrainConfig.model_validate(values)
            except ValidationError as exc:
                raise ValueError(f"[chain.{where}]: {format_errors(exc)}") from None
        return self

    inputs: list[str] = Field(
        default_factory=list,
        description="the compensator's inputs (error, residual, state, input; default the paper's error; "
        "the chain adds the rate flag in the limits and real stages)",
    )
    position: Literal["measured", "modelled"] = Field("measured", description="the residual's actuator position")

    def chain(self, settings: tuple[str, ...], quick: bool = False) -> Chain:
        return Chain(
            plant=self.plant,
            base=self.base,
            network=self.network,
            method=self.method,
            seeds=tuple(self.seeds),
            settings=settings,
            episodes=self.episodes,
            generator=self.generator,
            train=self.train or None,
            differentiable=self.differentiable or None,
            inputs=tuple(self.inputs),
            position=self.position,
            quick=quick,
        )


class CaseSpec(StrictModel):
    """One case: a plant and its schedules, run in each of the campaign's settings."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    plant: str = "b747"
    schedule: str = Field(description="a schedule preset (run at `scale`) or 'random' (the generator)")
    scale: float = Field(1.0, gt=0.0, le=1e6)
    runs: int = Field(200, ge=1, le=MAX_RUNS, description="random schedules (schedule = 'random')")
    bound_runs: int = Field(0, ge=0, le=MAX_RUNS, description="schedules mpc and the clairvoyant run on")

    @property
    def random(self) -> bool:
        return self.schedule == "random"

    @property
    def duration(self) -> float:
        return 60.0 if self.random else CASE_DURATION.get(self.plant, 60.0)

    @property
    def label(self) -> str:
        return "random" if self.random else f"{self.schedule} x {self.scale:g}"


class SweepSpec(StrictModel):
    """The ANN's high-gain sweep (F = G over a grid on paper-test x 1)."""

    settings: list[SettingName] = Field(default_factory=_ideal_and_limits)


class EffortSpec(StrictModel):
    """L1 at equal effort: L1 swept over its filter bandwidth on one fixed case (its other values the tuned
    ones), read against each learned row at the same peak |du/dt|."""

    case: str = Field(description="a fixed case of the campaign (its schedule and plant)")
    omegas: list[float] = Field(
        default_factory=lambda: [1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 50.0, 70.0, 100.0],
        min_length=1,
        max_length=100,
    )


class Campaign(StrictModel):
    """A comparison campaign (see the module docstring)."""

    title: str = "lstmac: every controller on the same benchmark"
    settings: list[SettingName] = Field(default_factory=_all_settings, min_length=1)
    peers: list[str] = Field(default_factory=list)
    bounds: list[str] = Field(default_factory=list)
    mpc_horizon: float = Field(0.25, gt=0.0, le=10.0)
    tuned: str = Field("package", description="'package' (the package's tuned.toml) or a tuned file's path")
    chain: list[ChainSpec] = Field(default_factory=list)
    case: list[CaseSpec] = Field(min_length=1)
    sweep: SweepSpec | None = None
    effort: EffortSpec | None = None
    quick: bool = Field(False, description="a smoke test: the chains train with a tiny budget")

    @model_validator(mode="after")
    def _check(self) -> Campaign:
        from lstmac.controllers.registry import kinds
        from lstmac.core.plant import PLANT_PRESETS

        known = set(kinds()) | {"baseline"}
        bad = [k for k in self.peers if k not in known or k in ALL_BOUNDS]
        if bad:
            raise ValueError(f"unknown peers {bad}; known: {', '.join(sorted(known - set(ALL_BOUNDS)))}")
        bad = [k for k in self.bounds if k not in ALL_BOUNDS]
        if bad:
            raise ValueError(f"unknown bounds {bad}; known: {', '.join(ALL_BOUNDS)}")
        for group, names in (("peers", self.peers), ("bounds", self.bounds), ("settings", self.settings)):
            if len(set(names)) != len(names):
                raise ValueError(f"{group} repeat a name: {names}")
        names = [c.name for c in self.case]
        if len(set(names)) != len(names):
            raise ValueError(f"two cases share a name: {names}")
        for c in self.case:
            if c.plant not in PLANT_PRESETS:
                raise ValueError(f"case {c.name}: unknown plant {c.plant!r}; known: {', '.join(PLANT_PRESETS)}")
            if c.bound_runs > c.runs:
                raise ValueError(f"case {c.name}: bound_runs {c.bound_runs} exceeds its {c.runs} runs")
        if self.effort is not None:
            fixed = {c.name: c for c in self.case if not c.random}
            if self.effort.case not in fixed:
                raise ValueError(f"effort.case {self.effort.case!r} is not a fixed case; known: {', '.join(fixed)}")
            if any(not (0 < w < 1e6) for w in self.effort.omegas):
                raise ValueError("effort.omegas must lie in (0, 1e6)")
        labels = [(s.plant, s.chain(tuple(self.settings)).label) for s in self.chain]
        if len(set(labels)) != len(labels):
            raise ValueError(f"two chains give the same rows: {labels}")
        for s in self.chain:
            s.chain(tuple(self.settings))  # its own checks (base, method, episodes)
        return self

    def learned_labels(self, plant: str) -> list[str]:
        """The rows of a plant's chains."""
        return [s.chain(tuple(self.settings)).label for s in self.chain if s.plant == plant]

    def rows(self, plant: str) -> list[str]:
        """The rows of a plant's cases: the peers, the learned rows, the references."""
        learned = [s.chain(tuple(self.settings)).label for s in self.chain if s.plant == plant]
        return [*self.peers[:2], *learned, *self.peers[2:]]

    def bounds_for(self, plant: str, setting: str) -> list[str]:
        """The clairvoyant over stage-evaluated laws refuses a command delay (wing rock, real)."""
        return [r for r in self.bounds if not (plant == "wing-rock" and setting == "real" and r == "clairvoyant")]

    def bound_values(self, plant: str) -> dict[str, dict[str, Any]]:
        """The bounds' values (:func:`bound_values` at the campaign's horizon)."""
        return bound_values(plant, self.mpc_horizon)

    def chain_folder(self, index: int, out: str | Path) -> Path:
        """The folder of the ``index``-th chain under the campaign's run folder ``out``
        (``models/<plant>/<row>``, the row's name made a file name)."""
        label = self.chain[index].chain(tuple(self.settings)).label
        slug = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9+._-]", "_", label.replace("(", "").replace(")", "")))
        return Path(out) / "models" / self.chain[index].plant / slug.strip("_")

    def tuned_path(self) -> str | None:
        return None if self.tuned == "package" else self.tuned


def bound_values(plant: str, horizon: float = 0.25) -> dict[str, dict[str, Any]]:
    """The bounds' values: mpc at its horizon; the clairvoyant over held inputs and over the canceller's
    law (b747), over the baseline's and the canceller's (wing rock, unstable without its baseline)."""
    laws = ["baseline", "canceller"] if plant == "wing-rock" else ["held", "canceller"]
    return {
        "mpc": {"mpc": {"horizon": horizon}},
        "mpc-measured": {"mpc-measured": {"horizon": horizon}},
        "clairvoyant": {"clairvoyant": {"laws": laws}},
    }


def load_campaign(path: str | Path) -> tuple[Campaign, str]:
    """Read and check a campaign file: the campaign and the SHA-256 of its bytes."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read campaign file {path}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(raw.decode())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"malformed campaign file {path}: {exc}") from None
    try:
        campaign = Campaign.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"campaign file {path}: {format_errors(exc)}") from None
    except ValueError as exc:
        raise ConfigError(f"campaign file {path}: {exc}") from None
    if campaign.tuned != "package" and not Path(campaign.tuned).is_file():
        raise ConfigError(f"campaign file {path}: the tuned file {campaign.tuned} does not exist")
    return campaign, hashlib.sha256(raw).hexdigest()


def identity(campaign: Campaign) -> dict[str, Any]:
    """What decides a campaign's numbers (its run folder's identity)."""
    return json.loads(campaign.model_dump_json())
