"""``lstmac compare CAMPAIGN.toml --out DIR``: a whole comparison campaign, resumable, on one machine or a cluster.

A campaign (:mod:`lstmac.experiments.campaign`) is split into independent **units**, each saved in the
run folder (:class:`~lstmac.store.runfolder.RunFolder`) the moment it finishes, and run in stages:

1. ``train and tables``: first ``train/<plant>/<label>``, each training chain
   (:func:`lstmac.experiments.chain.train_chain`), its model folders under ``DIR/models/<plant>/<label>/``
   (a chain stopped mid-training resumes its episodes from its checkpoint); then every unit that needs no
   trained model, so that a worker a long chain leaves free runs them meanwhile:
   ``row/<case>/<setting>/<kind>``, one peer or bound on every schedule of a case in a setting;
   ``pick/<case>/<setting>/<i>``: on a random case, the clairvoyant on schedule ``i`` (the bounds'
   schedules are the first ``bound_runs`` on which its start holds); ``bound/<case>/<setting>/<kind>``:
   with a cluster, ``mpc`` and ``mpc-measured`` at once on the first ``bound_runs`` schedules;
   ``sweep/<setting>``: the ANN's high-gain sweep; ``effort/<setting>/<omega>``;
2. ``learned rows``: ``row/<case>/<setting>/<label>``, each chain's models on every schedule;
3. where the clairvoyant's start diverges on a schedule: the next schedules in its place; then the bounds
   on the schedules chosen (with a cluster, only those that ran on other schedules: none where no schedule
   is passed over).

The units of a stage are independent; with a cluster (``--scheduler`` / ``--workers``) they run on
its workers at once, else one after the other here.  A resumed run (``--resume``) takes every finished
unit back and runs only the others, so its tables are those of an uninterrupted run.  Then the
tables are assembled (``DIR/<case>/benchmark_<plant>_<setting>.json``, the bounds' subset in
``refs_<plant>_<setting>.json``) and rendered (:mod:`lstmac.experiments.compare_report`) into
``DIR/report.md``, which names the campaign file and its SHA-256.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import compilation_cache_dir
from lstmac.experiments.benchmark import BenchmarkResult, ControllerRuns, run_benchmark
from lstmac.experiments.campaign import (
    CHEAP_BOUNDS,
    HORIZON_BOUNDS,
    Campaign,
    CaseSpec,
    ChainSpec,
    identity,
    load_campaign,
)
from lstmac.experiments.chain import NETWORK_SHAPE, train_chain
from lstmac.experiments.tuned import tuned_tables
from lstmac.store.io import run_metadata, write_json
from lstmac.store.runfolder import RunFolder, RunFolderError, read_units

if TYPE_CHECKING:
    from lstmac.experiments.cluster import Cluster

__all__ = ["compare", "CampaignRun", "COMPARE_OUTPUTS"]

#: the files a compare folder holds besides its units
COMPARE_OUTPUTS = ("report.md", "run.json")

Log = Callable[[str], None]


# ------------------------------------------------------------------ the units (module-level: they go to workers)
def unit_train(
    campaign: dict[str, Any], index: int, root: str, pretrained: Sequence[str] = (), waiting: Sequence[str] = ()
) -> dict[str, Any]:
    """Train the campaign's ``index``-th chain under ``root`` (``DIR/models/<plant>/<label>``); a finished
    pretraining of ``pretrained`` (the other chains') that is this chain's is copied, not trained again, and
    one of ``waiting`` (the earlier chains of its group) that is training it is waited for."""
    c = Campaign.model_validate(campaign)
    spec = c.chain[index]
    return train_chain(spec.chain(tuple(c.settings), quick=_quick(c)), root, pretrained=pretrained, waiting=waiting)


def _pretraining_group(spec: ChainSpec) -> tuple[Any, ...]:
    """A chain's pretraining group (its plant, base law, network, inputs and network shape): chains of one
    group mostly pretrain the same way (whether they do is the config's and seeds' to say, at the copy)."""
    shape = tuple(sorted((k, str(v)) for k, v in spec.train.items() if k in NETWORK_SHAPE))
    return (spec.plant, spec.base, spec.network, tuple(spec.inputs), shape)


def _spread(units: list[Any], groups: Sequence[Any]) -> list[Any]:
    """The units in turns over their groups (each group's order kept): chains that share a pretraining
    start apart, so that the later ones find it finished and copy it."""
    by: dict[Any, list[Any]] = {}
    for unit, group in zip(units, groups):
        by.setdefault(group, []).append(unit)
    out: list[Any] = []
    while any(by.values()):
        for queue in by.values():
            if queue:
                out.append(queue.pop(0))
    return out


def _quick(c: Campaign) -> bool:
    return c.quick


def _key(unit: str) -> str:
    """A unit's name as a task key."""
    return "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in unit)


def _case(c: Campaign, name: str) -> CaseSpec:
    return next(k for k in c.case if k.name == name)


def _tuned(c: Campaign, plant: str, setting: str) -> dict[str, Any]:
    return {**tuned_tables(plant, setting, c.tuned_path()), **c.bound_values(plant)}


def _schedules(case: CaseSpec) -> list[Any] | None:
    if case.random:
        return None
    from lstmac.core.plant import get_plant
    from lstmac.core.uncertainty import get_uncertainty

    pl = get_plant(case.plant)
    return [get_uncertainty(case.schedule, pl.state_names, scale=case.scale, m=pl.m)]


def _benchmark(c: Campaign, case: CaseSpec, setting: str, kinds: Sequence[str], **kw: Any) -> BenchmarkResult:
    """``run_benchmark`` on a case's schedules (all of them, or those ``kw`` names)."""
    base: dict[str, Any] = dict(
        plant=case.plant, controllers=list(kinds), setting=setting, tuned=_tuned(c, case.plant, setting)
    )
    if "schedules" in kw:
        return run_benchmark(**base, duration=case.duration, **kw)
    if case.random:
        return run_benchmark(**base, n=case.runs, seed=0, **kw)
    return run_benchmark(**base, schedules=_schedules(case), schedule_name=case.label, duration=case.duration, **kw)


def unit_row(campaign: dict[str, Any], case: str, setting: str, row: str, models: dict[str, list[str]]) -> dict:
    """One controller (or learned row) on a case's schedules in a setting: its :class:`ControllerRuns`."""
    c = Campaign.model_validate(campaign)
    spec = _case(c, case)
    kind = row.split(" (")[0]
    res = _benchmark(c, spec, setting, [kind], models=models or None)
    runs = res.controllers[0]
    runs.kind = row
    return runs.to_dict()


def _subset_schedules(c: Campaign, spec: CaseSpec, setting: str) -> tuple[list[Any], list[int]]:
    from lstmac.config.assembly import build
    from lstmac.core.generator import ScheduleGenerator
    from lstmac.experiments.benchmark_result import RANDOM_RUN_SEED_BASE
    from lstmac.experiments.setup import controller_config

    base = build(controller_config(spec.plant, "baseline", setting))
    schedules = ScheduleGenerator(base.design, base.reference, duration=spec.duration).schedules(
        spec.runs, seed=0, split="test"
    )
    return schedules, [RANDOM_RUN_SEED_BASE + i for i in range(spec.runs)]


def unit_pick(campaign: dict[str, Any], case: str, setting: str, i: int) -> dict[str, Any]:
    """The clairvoyant on schedule ``i`` of a random case: ``{"i": i, "row": its runs}``, or ``{"i": i,
    "skipped": why}`` where its start diverges (f stiff there): such a schedule is passed over, and named
    (:func:`pick_of` takes the first ``bound_runs`` that hold)."""
    c = Campaign.model_validate(campaign)
    spec = _case(c, case)
    schedules, seeds = _subset_schedules(c, spec, setting)
    try:
        one = _benchmark(
            c, spec, setting, ["clairvoyant"], schedules=[schedules[i]], run_seeds=[seeds[i]], schedule_name="subset"
        )
    except ConfigError as exc:
        return {"i": i, "skipped": str(exc).split(":")[0]}
    return {"i": i, "row": one.controllers[0].to_dict()}


def pick_of(found: Mapping[int, Any], runs: int, bound_runs: int) -> tuple[dict[str, Any] | None, list[int]]:
    """The clairvoyant's schedules of a random case from its per-schedule units (:func:`unit_pick`):
    the first ``bound_runs`` whose start holds, the generator drawing every schedule independently so that
    the first ones are a random sample.

    Arguments:
        found: the units finished so far, by schedule index.
        runs, bound_runs: the case's schedules and how many the bounds run on.

    Returns:
        ``(pick, [])`` with ``pick = {"idx", "skipped", "rows"}`` once it is decided (fewer than
        ``bound_runs`` where the case has no more schedules), else ``(None, the schedules to run next)``.
    """
    idx: list[int] = []
    skipped: list[list[Any]] = []
    rows: list[dict[str, Any]] = []
    for i in range(runs):
        if len(idx) == bound_runs:
            break
        data = found.get(i)
        if data is None:  # undecided: as many more as still wanted, from this one on
            return None, list(range(i, min(runs, i + bound_runs - len(idx))))
        if "skipped" in data:
            skipped.append([i, data["skipped"]])
        else:
            idx.append(i)
            rows.append(data["row"])
    return {"idx": idx, "skipped": skipped, "rows": rows}, []


def unit_ref(campaign: dict[str, Any], case: str, setting: str, kind: str, idx: list[int]) -> dict:
    """A receding-horizon reference on the clairvoyant's schedules of a random case."""
    c = Campaign.model_validate(campaign)
    spec = _case(c, case)
    schedules, seeds = _subset_schedules(c, spec, setting)
    order = sorted(idx)
    res = _benchmark(
        c,
        spec,
        setting,
        [kind],
        schedules=[schedules[i] for i in order],
        run_seeds=[seeds[i] for i in order],
        schedule_name="subset",
    )
    return {**res.controllers[0].to_dict(), "idx": order}


def unit_effort(campaign: dict[str, Any], setting: str, omega: float) -> dict[str, Any]:
    """L1 at one filter bandwidth on the effort case (its other values the tuned ones): its summary row."""
    c = Campaign.model_validate(campaign)
    assert c.effort is not None
    spec = _case(c, c.effort.case)
    found = tuned_tables(spec.plant, setting, c.tuned_path()).get("l1", {}).get("l1", {})
    values = {**{k: v for k, v in found.items() if k != "omega"}, "omega": float(omega)}
    res = run_benchmark(
        plant=spec.plant,
        controllers=["l1"],
        setting=setting,
        schedules=_schedules(spec),
        schedule_name=spec.label,
        duration=spec.duration,
        tuned={"l1": {"l1": values}},
    )
    row = res.summary()[0]
    medians = [f"{res.shown(k)}_median" for k in ("peak_rate_u", "peak_e_y", "rms_e_y")]
    return {"omega": float(omega), **{k: row[k] for k in medians}, "l1_settings": values}


def unit_sweep(setting: str) -> dict[str, Any]:
    """The ANN's F = G sweep on paper-test x 1 in a setting."""
    from lstmac.experiments.gain_sweep import gain_sweep

    return gain_sweep(setting=setting).to_dict()


def run_unit(fn: Callable[..., Any], cache: str | None, args: tuple[Any, ...]) -> dict[str, Any]:
    """Run one unit (here or on a worker) with the campaign's compilation cache; ``{"data": the unit's
    data, "clock": its wall and compile seconds}`` (:func:`lstmac._jax.compile_clock`)."""
    from lstmac._jax import compile_clock, enable_compilation_cache

    if cache:
        enable_compilation_cache(cache)
    before, t0 = compile_clock(), time.perf_counter()
    data = fn(*args)
    after = compile_clock()
    clock = {k: after[k] - before.get(k, 0.0) for k in after}
    clock["seconds"] = time.perf_counter() - t0
    return {"data": data, "clock": clock}


def add_clock(total: dict[str, float], clock: Mapping[str, float]) -> None:
    """Add a unit's clock (:func:`run_unit`) to a stage's, counting the unit."""
    for k, v in clock.items():
        total[k] = total.get(k, 0.0) + float(v)
    total["units"] = total.get("units", 0.0) + 1


# ------------------------------------------------------------------ the run
class CampaignRun:
    """A campaign's units in a run folder, run stage by stage (here, or on a cluster)."""

    def __init__(
        self,
        campaign: Campaign,
        folder: RunFolder,
        out: Path,
        *,
        cluster: Cluster | None = None,
        log: Log | None = None,
    ):
        self.campaign = campaign
        self.data = identity(campaign)
        self.folder = folder
        self.out = out
        self.cluster = cluster
        self.log = log or (lambda _msg: None)
        #: per unit type (row, pick, bound, sweep, effort, train), the units run now: their count, seconds and
        #: compile seconds (:func:`run_unit`); per stage (``stage rows``, ...) its wall seconds
        self.clocks: dict[str, dict[str, float]] = {}
        #: the timings the folder's earlier runs saved (a resumed run adds its own to them)
        self.before = stage_timings(folder.unit("timings"))
        self.cache = compilation_cache_dir(out)

    def save_timings(self) -> dict[str, dict[str, float]]:
        """Save the folder's ``timings`` unit, the earlier runs' and this run's clocks summed, and return it.
        Saved after every unit, so that a run killed mid-stage keeps its finished units' seconds and its
        stage's wall time up to its last finished unit."""
        timings = {k: dict(v) for k, v in self.before.items()}
        for k, clock in self.clocks.items():
            for field, v in clock.items():
                timings.setdefault(k, {})[field] = timings.get(k, {}).get(field, 0.0) + v
        self.folder.save_unit("timings", timings)
        return timings

    def _stage(
        self,
        name: str,
        units: list[tuple[str, Callable[..., Any], tuple[Any, ...]]],
        current: Callable[[str, Any], bool] | None = None,
    ) -> dict[str, Any]:
        """Run the units the folder does not hold yet (or holds from other values: ``current(unit, data)``
        false); every unit's data, by name."""
        found = {u: self.folder.unit(u) for u, _, _ in units}
        if current is not None:
            stale = [u for u, d in found.items() if d is not None and not current(u, d)]
            for u in stale:
                found[u] = None
            if stale:
                self.log(f"{name}: {len(stale)} unit(s) ran with other values and run again: {', '.join(stale)}")
        todo = [(u, fn, args) for u, fn, args in units if found[u] is None]
        if len(todo) < len(units):
            self.log(f"{name}: {len(units) - len(todo)} of {len(units)} unit(s) taken back")
        t0 = time.perf_counter()
        stage = self.clocks.setdefault(f"stage {name}", {}) if todo else {}
        wall0 = stage.get("wall", 0.0)

        def saved(u: str, ran: dict[str, Any], i: int) -> None:
            self.folder.save_unit(u, ran["data"])
            found[u] = ran["data"]
            clock = ran["clock"]
            add_clock(self.clocks.setdefault(u.split("/")[0], {}), clock)  # per unit type: row, pick, bound, ...
            stage["wall"] = wall0 + time.perf_counter() - t0
            self.save_timings()
            self.log(
                f"{name}: {u} done ({i}/{len(todo)}, {clock['seconds']:.0f} s, "
                f"{clock.get('trace', 0.0) + clock.get('lower', 0.0) + clock.get('compile', 0.0):.0f} s compiling)"
            )

        if self.cluster is not None and len(todo) > 1:
            count = [0]

            def finished(_n: int, _total: int, key: str, res: Any) -> None:
                count[0] += 1
                saved(by_key[key], res, count[0])

            by_key = {_key(u): u for u, _, _ in todo}
            self.cluster.map(  # one map: a worker free takes the next unit, whatever its kind
                run_unit,
                [(fn, self.cache, a) for _, fn, a in todo],
                keys=[_key(u) for u, _, _ in todo],
                progress=finished,
            )
        else:
            for i, (u, fn, args) in enumerate(todo, 1):
                saved(u, run_unit(fn, self.cache, args), i)
        if todo:
            stage["wall"] = wall0 + time.perf_counter() - t0
        return found

    def adopt(self, sources: Sequence[str | Path]) -> list[dict[str, Any]]:
        """Copy into this folder the units another campaign's run folder finished that this campaign would
        compute the same: the peers' and the bounds' rows, the clairvoyant's schedules and the horizon bounds
        of a case of the same name and spec (plant, schedule, scale, runs, bound runs), in a setting of this
        campaign, run with the values this campaign gives them (a peer's tuned values, the bounds' horizon and
        laws).  A chain that is the other campaign's too gets its trained stages (:meth:`_adopt_trainings`);
        learned rows, sweeps and efforts are never taken.  A unit the folder holds already is kept; a taken
        row or bound is checked again as a resumed one is, so one run with other values than now runs again.

        Arguments:
            sources: the other run folders (of ``lstmac compare``), read without being locked or changed.

        Returns:
            Per source folder that gave units: ``{"folder", "units", "trainings", "git_revision", "campaign",
            "sha256"}``.
        """
        from pydantic import ValidationError

        from lstmac.store.io import read_json

        taken: list[dict[str, Any]] = []
        for src in sources:
            if Path(src).resolve() == self.out.resolve():
                raise RunFolderError(f"--reuse {src} is the campaign's own --out (give --resume to continue it)")
            manifest, units = read_units(src, "compare")
            try:
                other = Campaign.model_validate(manifest.get("identity"))
            except ValidationError as exc:
                raise RunFolderError(
                    f"--reuse {src}: its campaign is not one this lstmac reads ({exc.error_count()} error(s))"
                ) from None
            names = [u for u, d in units.items() if self.folder.unit(u) is None and self._adoptable(other, u, d)]
            for u in names:
                self.folder.save_unit(u, units[u])
            chains = self._adopt_trainings(other, Path(src))
            if not names and not chains:
                continue
            meta = Path(src) / "run.json"
            info = read_json(meta) if meta.is_file() else {}
            taken.append(
                {
                    "folder": str(src),
                    "units": len(names),
                    "trainings": chains,
                    "git_revision": info.get("git_revision"),
                    "campaign": info.get("campaign"),
                    "sha256": info.get("sha256"),
                }
            )
            self.log(f"reuse: {len(names)} unit(s) and {len(chains)} chain(s)' trainings taken from {src}")
        return taken

    def _adopt_trainings(self, other: Campaign, src: Path) -> list[str]:
        """Copy the stage folders of ``other``'s chains that are this campaign's too (the same plant, base law,
        network, method, seeds, episodes and values) where this folder has not trained the chain yet; the
        chain's unit then takes back each stage whose fingerprint matches (and trains the others): the labels
        of the chains copied."""
        c = self.campaign
        copied = []
        for i, spec in enumerate(c.chain):
            if self.folder.unit(f"train/{spec.plant}/{spec.chain(tuple(c.settings)).label}") is not None:
                continue
            mine = c.chain_folder(i, self.out)
            if mine.exists():
                continue
            same = [j for j, o in enumerate(other.chain) if o.model_dump() == spec.model_dump()]
            if not same or other.quick != c.quick:
                continue
            theirs = other.chain_folder(same[0], src)
            if not theirs.is_dir():
                continue
            mine.parent.mkdir(parents=True, exist_ok=True)
            staged = mine.with_name(f".{mine.name}.copying")
            shutil.rmtree(staged, ignore_errors=True)
            shutil.copytree(theirs, staged, ignore=shutil.ignore_patterns("*.lock"))
            staged.rename(mine)
            copied.append(spec.chain(tuple(c.settings)).label)
        return copied

    def _adoptable(self, other: Campaign, unit: str, data: Any) -> bool:
        """Whether ``other``'s unit is one this campaign computes the same (:meth:`adopt`)."""
        c = self.campaign
        kind, _, rest = unit.partition("/")
        parts = rest.split("/")
        if kind not in ("row", "pick", "bound") or len(parts) < 2 or not isinstance(data, dict):
            return False
        case, setting, tail = parts[0], parts[1], "/".join(parts[2:])
        mine = next((k for k in c.case if k.name == case), None)
        theirs = next((k for k in other.case if k.name == case), None)
        if mine is None or mine != theirs or setting not in c.settings:
            return False
        refs = c.bounds_for(mine.plant, setting)
        if kind == "row":
            if tail in c.learned_labels(mine.plant) or tail not in [*c.peers, *refs]:
                return False
            return self._current(unit, data, (None, case, setting, tail, {}))
        if kind == "bound":
            return tail in refs and self._current(unit, data, (None, case, setting, tail, data.get("idx", [])))
        # a clairvoyant schedule (pick/<case>/<setting>/<i>), or an earlier version's whole pick
        if "clairvoyant" not in refs or other.bound_values(mine.plant) != c.bound_values(mine.plant):
            return False
        rows = [data["row"]] if "row" in data else list(data.get("rows", []))
        probe = f"row/{case}/{setting}/clairvoyant"
        return all(self._current(probe, r, (None, case, setting, "clairvoyant", {})) for r in rows) and (
            bool(rows) or "skipped" in data
        )

    def train_units(self) -> list[tuple[str, Callable[..., Any], tuple[Any, ...]]]:
        """The chains' training units, those that share a pretraining apart (:func:`_spread`)."""
        c = self.campaign
        groups = [_pretraining_group(spec) for spec in c.chain]
        units = []
        for i, spec in enumerate(c.chain):
            label = spec.chain(tuple(c.settings)).label
            root = c.chain_folder(i, self.out)
            # the other chains' pretrainings: one chain per base law and network trains it, where the
            # chains do not start at once (the same config and seeds give the same weights)
            others = [str(c.chain_folder(j, self.out) / "ideal") for j in range(len(c.chain)) if j != i]
            # the earlier chains of its group start before it (the order below): it waits for the one that trains
            # its pretraining rather than train the same weights beside it
            earlier = [str(c.chain_folder(j, self.out) / "ideal") for j in range(i) if groups[j] == groups[i]]
            units.append((f"train/{spec.plant}/{label}", unit_train, (self.data, i, str(root), others, earlier)))
        return _spread(units, groups)

    def models_of(self, done: Mapping[str, Any]) -> dict[str, dict[str, dict[str, list[str]]]]:
        """The chains' models from their finished training units: ``{plant: {setting: {label: [folders]}}}``."""
        models: dict[str, dict[str, dict[str, list[str]]]] = {}
        for spec in self.campaign.chain:
            label = spec.chain(tuple(self.campaign.settings)).label
            for setting, dirs in done[f"train/{spec.plant}/{label}"]["models"].items():
                models.setdefault(spec.plant, {}).setdefault(setting, {})[label] = dirs
        return models

    def train(self) -> dict[str, dict[str, dict[str, list[str]]]]:
        """Every chain, in a stage of its own; ``{plant: {setting: {label: [model folders]}}}``."""
        return self.models_of(self._stage("train", self.train_units()))

    def tables(
        self,
        models: Mapping[str, Any] | None = None,
        *,
        train: Sequence[tuple[str, Callable[..., Any], tuple[Any, ...]]] = (),
    ) -> dict[str, dict[str, Any]]:
        """Every row, the clairvoyant's schedules, the sweeps and, with a cluster, the horizon bounds
        (``mpc`` on the first ``bound_runs`` schedules, which are the clairvoyant's unless its start diverges on
        one), in one stage, the longest units first; then the schedules that replace those passed over, and
        the bounds on the schedules chosen (with a cluster only those that ran on others).

        Arguments:
            models: the chains' trained models (:meth:`train`), or None with ``train`` (None without it: no
                learned rows).
            train: the chains' training units (:meth:`train_units`): they run first in the same stage as every
                unit that needs no model, so that a worker a long chain leaves free runs the peers and the
                bounds meanwhile; the learned rows then run in a stage of their own, on the models trained.
                Each unit computes what it computes alone (the same numbers); only the order differs.

        Returns:
            Every unit's data by name (the training units' too, with ``train``).
        """
        c = self.campaign
        deferred = models is None and bool(train)  # the learned rows wait for the chains of this stage
        models = models or {}
        rows: list[tuple[str, Callable[..., Any], tuple[Any, ...]]] = []
        picks: list[tuple[str, Callable[..., Any], tuple[Any, ...]]] = []
        bounds: list[tuple[str, Callable[..., Any], tuple[Any, ...]]] = []
        learned_rows: list[tuple[str, str, str]] = []  # (case, setting, row) to run once the chains trained
        chosen: dict[str, dict[str, Any]] = {}  # pick/<case>/<setting>: its schedules, once decided
        open_picks: list[tuple[CaseSpec, str]] = []
        for case in c.case:
            for setting in c.settings:
                learned = models.get(case.plant, {}).get(setting, {})
                refs = c.bounds_for(case.plant, setting)
                every = [
                    *c.rows(case.plant),
                    *(refs if not case.random else [r for r in refs if r in CHEAP_BOUNDS]),
                ]
                chains = c.learned_labels(case.plant)
                for row in every:
                    unit_models: dict[str, list[str]] = {}
                    if row in chains and deferred:
                        learned_rows.append((case.name, setting, row))
                        continue
                    if row in chains:
                        if row not in learned:
                            continue  # its chain trains no model of this setting
                        unit_models = {row.split(" (")[0].split("+")[-1]: learned[row]}
                    args = (self.data, case.name, setting, row, unit_models)
                    rows.append((f"row/{case.name}/{setting}/{row}", unit_row, args))
                if not (case.random and case.bound_runs and any(r not in CHEAP_BOUNDS for r in refs)):
                    continue
                name = f"pick/{case.name}/{setting}"
                whole = self.folder.unit(name)  # an earlier version's pick, all its schedules in one unit
                if whole is not None:
                    chosen[name] = whole
                elif "clairvoyant" not in refs:
                    chosen[name] = {"idx": list(range(min(case.bound_runs, case.runs))), "skipped": [], "rows": []}
                else:  # what the folder already holds decides the pick, or the schedules still to run
                    held: dict[int, Any] = {}
                    for i in range(case.runs):
                        unit = self.folder.unit(f"{name}/{i}")
                        if unit is None:
                            break
                        held[i] = unit
                    pick, todo = pick_of(held, case.runs, case.bound_runs)
                    if pick is not None:
                        chosen[name] = pick
                    else:
                        open_picks.append((case, setting))
                    picks += [(f"{name}/{i}", unit_pick, (self.data, case.name, setting, i)) for i in (*held, *todo)]
                # the bounds' schedules: the pick's, or those held so far and those to run (guessed to hold)
                idx = (
                    chosen[name]["idx"] if name in chosen else [i for i, d in held.items() if "skipped" not in d] + todo
                )
                bounds += [
                    (f"bound/{case.name}/{setting}/{kind}", unit_ref, (self.data, case.name, setting, kind, idx))
                    for kind in refs
                    if kind in HORIZON_BOUNDS
                ]
        other: list[tuple[str, Callable[..., Any], tuple[Any, ...]]] = []
        if c.sweep is not None:
            other += [(f"sweep/{s}", unit_sweep, (s,)) for s in c.sweep.settings]
        if c.effort is not None:
            other += [
                (f"effort/{s}/{w:g}", unit_effort, (self.data, s, w)) for s in c.settings for w in c.effort.omegas
            ]
        # the longest first, so that no worker idles at the end; with a cluster the bounds run at once on their
        # first schedules (again only where the clairvoyant passes one over), here after the pick, once
        units = [*(bounds if self.cluster is not None else []), *picks, *other, *rows]
        unit_args: dict[str, tuple[Any, ...]] = {u: a for u, _, a in [*units, *bounds]}

        def current(u: str, d: Any) -> bool:
            return u.startswith("train/") or self._current(u, d, unit_args[u])

        done = self._stage("train and tables" if train else "tables", [*train, *units], current=current)
        if deferred and learned_rows:
            trained = self.models_of(done)
            after: list[tuple[str, Callable[..., Any], tuple[Any, ...]]] = []
            for case_name, in_setting, row in learned_rows:
                learned = trained.get(_case(c, case_name).plant, {}).get(in_setting, {})
                if row not in learned:
                    continue  # its chain trains no model of this setting
                unit = f"row/{case_name}/{in_setting}/{row}"
                unit_args[unit] = (
                    self.data,
                    case_name,
                    in_setting,
                    row,
                    {row.split(" (")[0].split("+")[-1]: learned[row]},
                )
                after.append((unit, unit_row, unit_args[unit]))
            done.update(self._stage("learned rows", after, current=current))
        while open_picks:  # a schedule passed over: the next ones in its place
            more = []
            for case, where in list(open_picks):
                name = f"pick/{case.name}/{where}"
                found = {int(u.rsplit("/", 1)[1]): d for u, d in done.items() if u.startswith(f"{name}/")}
                pick, todo = pick_of(found, case.runs, case.bound_runs)
                if pick is None:
                    more += [(f"{name}/{i}", unit_pick, (self.data, case.name, where, i)) for i in todo]
                else:
                    chosen[name] = pick
                    open_picks.remove((case, where))
            if more:
                done.update(self._stage("picks", more))
        again = []
        for u, fn, args in bounds:
            name = "pick/" + u.split("/", 1)[1].rsplit("/", 1)[0]
            args = (*args[:4], chosen[name]["idx"])
            unit_args[u] = args
            if u not in done or not current(u, done[u]):
                again.append((u, fn, args))
        if again:  # here: every bound; with a cluster: those on schedules that replaced one passed over
            done.update(self._stage("bounds", again, current=current))
        done.update(chosen)
        return done

    def _current(self, unit: str, data: Any, args: tuple[Any, ...]) -> bool:
        """Whether a saved row would run with the same values and models now (a retuned peer's, or a
        retrained chain's, runs again; every other row is taken back)."""
        if unit.startswith("effort/"):
            _, setting, _ = unit.split("/")
            spec = _case(self.campaign, self.campaign.effort.case)  # type: ignore[union-attr]
            found = tuned_tables(spec.plant, setting, self.campaign.tuned_path()).get("l1", {}).get("l1", {})
            return {k: v for k, v in found.items() if k != "omega"} == {
                k: v for k, v in data.get("l1_settings", {}).items() if k != "omega"
            }
        if not unit.startswith(("row/", "bound/")):
            return True
        if unit.startswith("bound/") and "idx" in data and sorted(data["idx"]) != sorted(args[4]):
            return False  # other schedules (an earlier version's bound, without them, ran on its folder's pick)
        from lstmac.experiments.benchmark import controller_values
        from lstmac.store.io import to_jsonable

        _, case, setting, row = unit.split("/", 3)
        spec = _case(self.campaign, case)
        models = args[4] if unit.startswith("row/") else {}
        config, labels = controller_values(
            spec.plant, row.split(" (")[0], setting, tuned=_tuned(self.campaign, spec.plant, setting), models=models
        )
        return to_jsonable(config) == to_jsonable(data.get("config")) and labels == list(
            (data.get("members") or {}).get("labels", [])
        )

    def assemble(self, done: Mapping[str, Any]) -> dict[str, list[Path]]:
        """Each case's tables from its units (no computation but the table's own bookkeeping), saved."""
        c = self.campaign
        written: dict[str, list[Path]] = {}
        for case in c.case:
            for setting in c.settings:
                rows = {
                    u.rsplit("/", 1)[1]: ControllerRuns.from_dict(d)
                    for u, d in done.items()
                    if u.startswith(f"row/{case.name}/{setting}/")
                }
                if not rows:
                    continue
                order = [k for k in (*c.rows(case.plant), *c.bounds_for(case.plant, setting)) if k in rows]
                # by row name: two rows of one kind (two chains of ann+lstm) are two rows
                res = _benchmark(c, case, setting, order, done={k: rows[k] for k in order})
                folder = self.out / case.name
                folder.mkdir(parents=True, exist_ok=True)
                path = folder / f"benchmark_{case.plant}_{setting}.json"
                write_json(path, res.to_dict())
                written.setdefault(case.name, []).append(path)
                pick = done.get(f"pick/{case.name}/{setting}")
                if pick is not None:
                    sub = self._subset(case, setting, res, pick, done)
                    (folder / "refs").mkdir(parents=True, exist_ok=True)
                    path = folder / f"refs_{case.plant}_{setting}.json"
                    write_json(path, sub.to_dict())
                    written[case.name].append(path)
        return written

    def _subset(
        self, case: CaseSpec, setting: str, res: BenchmarkResult, pick: Mapping[str, Any], done: Mapping[str, Any]
    ) -> BenchmarkResult:
        from lstmac.experiments.compare_report import subset_label

        idx = list(pick["idx"])
        order = list(np.argsort(idx))
        idx_sorted = [idx[j] for j in order]
        note = (
            ""
            if not pick["skipped"]
            else (
                "; passed over, where the clairvoyant's start diverges: "
                + ", ".join(str(i) for i, _ in pick["skipped"])
            )
        )
        sub = res.subset(idx_sorted, schedule=subset_label(idx_sorted, case.runs, note))
        for kind in self.campaign.bounds_for(case.plant, setting):
            data = done.get(f"bound/{case.name}/{setting}/{kind}")
            if data is not None:
                sub.controllers.append(ControllerRuns.from_dict(data))
        rows = [ControllerRuns.from_dict(r) for r in pick["rows"]]
        if rows:
            met = {k: np.concatenate([np.asarray(rows[j].metrics[k]) for j in order]) for k in rows[0].metrics}
            sub.controllers.append(ControllerRuns("clairvoyant", met, sum(r.seconds for r in rows), rows[0].config))
        return sub


def stage_timings(saved: Any) -> dict[str, dict[str, float]]:
    """A folder's ``timings`` unit, ``{stage: {"wall", "units", "seconds", "trace", "lower", "compile",
    "saved", "cache_hits"}}`` (a folder of an earlier version kept only each stage's wall seconds)."""
    out: dict[str, dict[str, float]] = {}
    for k, v in (saved or {}).items():
        if isinstance(v, Mapping):
            out[k] = dict(v)
        else:  # an earlier version's stage wall time, under the stage's own name
            out[f"stage {k}"] = {"wall": out.get(f"stage {k}", {}).get("wall", 0.0) + float(v)}
    return out


def compare(
    campaign_path: str | Path,
    out: str | Path,
    *,
    resume: bool = False,
    overwrite: bool = False,
    cluster: Cluster | None = None,
    log: Log | None = None,
    reuse: Sequence[str | Path] = (),
) -> Path:
    """Run a campaign file into ``out`` and write ``out/report.md`` (see the module docstring).

    Arguments:
        campaign_path: the campaign's TOML file.
        out: its run folder.
        resume: take back the units a previous (interrupted) run of the same campaign finished.
        overwrite: replace a folder that holds another run.
        cluster: an open :class:`lstmac.experiments.cluster.Cluster` for the units, or None (here).
        log: called with a line per finished unit.
        reuse: other campaigns' run folders whose matching units are taken (:meth:`CampaignRun.adopt`).

    Returns:
        The report's path.
    """
    from lstmac.experiments.compare_report import render

    campaign, digest = load_campaign(campaign_path)
    out = Path(out)
    t0 = time.perf_counter()
    with RunFolder(
        out, command="compare", identity=identity(campaign), resume=resume, overwrite=overwrite, outputs=COMPARE_OUTPUTS
    ) as folder:
        cache = compilation_cache_dir(out)
        if cache is not None:  # once the folder is ours; before this process's first compilation
            from lstmac._jax import enable_compilation_cache

            enable_compilation_cache(cache)
        run = CampaignRun(campaign, folder, out, cluster=cluster, log=log)
        reused = list(folder.unit("reused") or [])
        taken = run.adopt(reuse)
        if taken:
            folder.save_unit("reused", [*reused, *taken])
            reused += taken
        done = run.tables(train=run.train_units())
        models = run.models_of(done)
        written = run.assemble(done)
        sweeps = {u.split("/", 1)[1]: d for u, d in done.items() if u.startswith("sweep/")}
        effort: dict[str, list[dict[str, Any]]] = {}
        for u, d in done.items():
            if u.startswith("effort/"):
                effort.setdefault(u.split("/")[1], []).append(d)
        timings = run.save_timings()
        report = render(
            campaign,
            out,
            campaign_file=str(campaign_path),
            digest=digest,
            sweeps=sweeps,
            effort=effort,
            timings=timings,
            reused=reused,
        )
        meta = out / "run.json"
        write_json(
            meta,
            run_metadata(
                seed=0, campaign=str(campaign_path), sha256=digest, models=models, seconds=time.perf_counter() - t0
            ),
        )
        files = [report, meta, *(p for paths in written.values() for p in paths)]
        files += [
            p for p in out.rglob("*") if p.is_file() and p.suffix in (".png", ".csv", ".md") and "models" not in p.parts
        ]
        folder.finish(files)
    return report
