"""``lstmac reproduce``: the paper's experiments end to end, written up in report.md.

Steps (each writes into the output folder):

1. normalisation constants (1000 runs of f_train x U[0, 1]);
2. training of N seeds concurrently (``train/seed-<s>/``, with checkpoints and resume);
3. f_test small (0.1) and large (1.0), ANN only against ANN + LSTM, same models for
   both, windows 0-60 s and 0-110 s;
4. the studies (:mod:`lstmac.paper`): the main comparison, the frequency roles, the
   saturation study (with its own fine-tuning in ``train_rate_info/``; it runs in a thread
   beside step 3 and the other studies) and the stability report;
5. their figures (``figures/``), ``comparison.json`` / ``comparison.md``, ``studies.json``,
   ``stability.json``, ``run.json`` and ``report.md`` (:mod:`lstmac.paper.report`).

This module only orchestrates: the numbers come from the studies, the prose from their
results.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lstmac.config import Config, experiment_defaults, load_config
from lstmac.config.training import quick_overrides, saturation_quick_overrides
from lstmac.paper import (
    TARGETS,
    RunSetup,
    StudyResult,
    frequency_roles,
    paper_comparison,
    saturation_study,
    stability_study,
)
from lstmac.paper.evaluation import evaluate_models
from lstmac.paper.report import assemble_report
from lstmac.store.io import atomic_write_text, run_metadata, write_json
from lstmac.store.model import load_model
from lstmac.store.runfolder import lock_folder, refuse_foreign
from lstmac.training.runs import experiment_for_training, run_training

__all__ = ["reproduce", "quick_overrides", "saturation_quick_overrides", "TARGETS"]


class _Beside:
    """Run ``fn`` in a daemon thread now; :meth:`result` waits for it and returns its value or
    raises its error (a daemon, so that Ctrl-C ends the process: its training checkpoints)."""

    def __init__(self, fn: Callable[[], Any]) -> None:
        self._out: dict[str, Any] = {}

        def run() -> None:
            try:
                self._out["value"] = fn()
            except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                self._out["error"] = exc

        self._thread = threading.Thread(target=run, name="lstmac-beside", daemon=True)
        self._thread.start()

    def result(self) -> Any:
        self._thread.join()
        if "error" in self._out:
            raise self._out["error"]
        return self._out["value"]


def reproduce(
    out: str | Path,
    *,
    quick: bool = False,
    seeds: int | None = None,
    resume: bool = False,
    progress: bool = True,
    config: str | Path | None = None,
    saturation: bool = True,
) -> Path:
    """Run the paper's experiments and write ``out/report.md`` (see the module docstring)."""
    refuse_foreign(out, "reproduce")
    with lock_folder(out):  # one writer at a time (a second process is refused at once)
        return _reproduce(
            Path(out), quick=quick, seeds=seeds, resume=resume, progress=progress, config=config, saturation=saturation
        )


def _reproduce(
    out: Path,
    *,
    quick: bool,
    seeds: int | None,
    resume: bool,
    progress: bool,
    config: str | Path | None,
    saturation: bool,
) -> Path:
    t0 = time.perf_counter()
    cfg: Config = load_config(config, quick_overrides() if quick else {}, base=experiment_defaults("reproduce"))
    n_seeds = seeds if seeds is not None else (2 if quick else 3)
    seed_list = [cfg.seed + i for i in range(n_seeds)]
    timings: dict[str, float] = {}

    t = time.perf_counter()
    run = run_training(cfg, out / "train", seeds=seed_list, resume=resume, progress=progress, seed_folders=True)
    timings["normalisation_and_training_s"] = time.perf_counter() - t
    exp = experiment_for_training(cfg)
    labels = [f"seed {sd}" for sd in seed_list]
    models = {
        lb: load_model(d, design=exp.design, dt=cfg.simulation.dt).component for lb, d in zip(labels, run.model_dirs)
    }

    def timed(name: str, fn: Any) -> Any:
        ts = time.perf_counter()
        out_ = fn()
        timings[f"study_{name}_s"] = time.perf_counter() - ts
        return out_

    # The saturation study (its fine-tuning keeps both cores busy) runs in a thread beside the
    # evaluation and the stability study, which are mostly compilation (about 1.3 cores): their
    # numbers do not depend on it (measured: --quick 82.7 -> 66.2 s; the studies of the full
    # reproduction about 120 -> 112 s).
    t_studies = time.perf_counter()
    beside = (
        _Beside(
            lambda: timed(
                "saturation",
                lambda: saturation_study(
                    cfg,
                    out,
                    models=models,
                    labels=labels,
                    seed_list=seed_list,
                    normalisation=run.normalisation,
                    resume=resume,
                    progress=progress,
                    train_overrides=saturation_quick_overrides() if quick else None,
                ),
            )
        )
        if saturation
        else None
    )

    t = time.perf_counter()
    ev = evaluate_models(exp.design, exp.components[0], models, dt=cfg.simulation.dt, seed=cfg.seed)
    timings["evaluation_s"] = time.perf_counter() - t
    tr, nrm, ann = cfg.train, run.normalisation, cfg.controller.ann
    setup = RunSetup(
        plant=exp.plant.name,
        n_hidden=ann.n_hidden,
        F=ann.F,
        G=ann.G,
        hidden_size=tr.hidden_size,
        dt=cfg.simulation.dt,
        method=tr.method,
        episodes=tr.episodes,
        ramp_episodes=tr.ramp_episodes,
        scales=list(tr.scales),
        seeds=list(run.seeds),
        train_seconds=run.seconds,
        normalisation_runs=nrm.runs,
        e_min=[float(v) for v in nrm.e_min],
        e_max=[float(v) for v in nrm.e_max],
        val_scales=list(tr.val_scales),
        val_random=tr.val_random,
    )
    comparison = paper_comparison(
        ev,
        setup=setup,
        labels=labels,
        logs=run.logs,
        best_episode=run.best_episode,
        best_score=run.best_score,
        episodes=tr.episodes,
        seconds=run.seconds,
    )

    t = time.perf_counter()
    fig_dir = out / "figures"
    figures = {comparison.key: comparison.plot(fig_dir)}
    timings["figures_s"] = time.perf_counter() - t
    write_json(out / "comparison.json", comparison.to_dict())
    atomic_write_text(out / "comparison.md", comparison.tables_markdown())

    studies: list[StudyResult] = [timed("frequency", lambda: frequency_roles(ev, labels, comparison.median_label))]
    # quick: the theorem runs over 10 s (the divergence at dt = 0.01 s comes at 1.27 s)
    stability = timed(
        "stability",
        lambda: stability_study(
            cfg, models=models, median_label=comparison.median_label, theorem_duration=10.0 if quick else 60.0
        ),
    )
    if beside is not None:
        studies.append(beside.result())
    studies.append(stability)
    figures.update(timed("figures", lambda: {study.key: study.plot(fig_dir) for study in studies}))
    timings["studies_s"] = time.perf_counter() - t_studies
    data = {study.key: study.to_dict() for study in studies}
    write_json(out / "stability.json", data["stability"])
    write_json(out / "studies.json", data)
    timings["total_s"] = time.perf_counter() - t0
    write_json(out / "run.json", run_metadata(cfg.seed, seeds=seed_list, quick=quick, timings=timings))
    report = assemble_report(comparison, studies, figures, quick=quick, total_seconds=timings["total_s"])
    atomic_write_text(out / "report.md", report)
    return out / "report.md"
