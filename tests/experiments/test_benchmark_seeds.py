"""Learned rows over several trained models, and the benchmark's fixed schedule against the studies."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import lstmac as L
from lstmac.core.actuator import SaturatingActuator
from lstmac.experiments.benchmark import (
    BenchmarkResult,
    expand_model_dirs,
    models_for,
    parse_model_specs,
    plan_benchmark,
    run_benchmark,
)
from lstmac.experiments.setup import controller_config
from lstmac.paper.evaluation import evaluate_models

DURATION = 6.0


@pytest.fixture(scope="module")
def seed_models(tmp_path_factory, b747_design):
    """Three small untrained LSTM models in a multi-seed training folder (seed-<s>/model)."""
    root = tmp_path_factory.mktemp("train")
    for s in (0, 1, 2):
        net = L.LSTMNet(3, 4, 1, key=jax.random.PRNGKey(s))
        comp = L.Compensator(net, [-0.05, -0.2, -0.08], [0.07, 0.19, 0.08], offset_samples=20)
        L.save_model(root / f"seed-{s}" / "model", comp, design=b747_design, dt=0.01, seed=s, normalisation={})
    return root


def test_model_specs_expand_seed_folders_and_settings(seed_models):
    dirs = expand_model_dirs(seed_models)
    assert [d.split("/")[-2] for d in dirs] == ["seed-0", "seed-1", "seed-2"]
    specs = parse_model_specs([f"lstm={dirs[0]}", f"limits:lstm={seed_models}"])
    assert specs["lstm"] == [dirs[0]] and specs["limits:lstm"] == dirs
    assert models_for(specs, "limits") == {"lstm": dirs} and models_for(specs, "ideal") == {"lstm": [dirs[0]]}
    with pytest.raises(L.ConfigError, match="one model per kind"):
        parse_model_specs([f"lstm={seed_models}"], several=False)
    with pytest.raises(L.ConfigError, match="runs the settings limits only"):
        plan_benchmark(controllers=["ann+lstm"], models={"real:lstm": dirs}, schedule="paper-test", duration=1.0)


@pytest.fixture(scope="module")
def seeded(seed_models):
    """ann+lstm with the three models on paper-test x 1 under the limits: one run per model."""
    sched = L.get_uncertainty("paper-test", ("alpha", "q"), m=1)
    return run_benchmark(
        controllers=["ann+lstm"],
        setting="limits",
        schedules=[sched],
        schedule_name="paper-test x 1",
        duration=DURATION,
        models={"lstm": expand_model_dirs(seed_models)},
    )


def test_a_learned_row_is_the_median_over_its_models(seed_models, seeded):
    """The row's median is the middle model's, the spread the lowest and highest, and the models survive
    the JSON, the table and the per-run CSV."""
    dirs = expand_model_dirs(seed_models)
    row = seeded.get("ann+lstm")
    peaks = np.asarray(row.metrics["peak_e_y"])
    assert row.members == dirs and list(row.member) == [0, 1, 2] and len(peaks) == 3
    assert len(set(np.round(peaks, 12))) == 3  # three different models
    summ = seeded.summary()[0]
    assert summ["peak_e_y_median"] == np.sort(peaks)[1] and summ["models"] == 3 and summ["runs"] == 3
    assert (summ["peak_e_y_seed_min"], summ["peak_e_y_seed_max"]) == (peaks.min(), peaks.max())
    back = BenchmarkResult.from_dict(seeded.to_dict())  # the seeds survive the JSON
    assert back.get("ann+lstm").members == dirs and back.summary()[0]["peak_e_y_median"] == summ["peak_e_y_median"]
    assert "3: " in seeded.table_markdown() and ",model," in seeded.runs_csv().splitlines()[0]
    sub = seeded.subset([0])  # a subset keeps every model's run
    assert list(sub.get("ann+lstm").metrics["peak_e_y"]) == list(peaks)


def test_the_benchmarks_fixed_schedule_equals_the_saturation_studys_evaluation(seed_models, seeded, b747_design):
    """The same model, schedule and setting give the same number in `lstmac benchmark --schedule paper-test`
    and in the saturation study's evaluation (lstmac.paper.evaluation.evaluate_models under the limits): the
    preset's run 0 uses seed 0, the study's seed, where it used 10000 before; and a model run as one of
    several gives what it gives alone."""
    model = expand_model_dirs(seed_models)[0]
    exp = L.build(controller_config("b747", "ann+lstm", "limits", models={"lstm": model}))
    ann, comp = exp.components
    act = exp.actuator
    assert isinstance(act, SaturatingActuator)
    ev = evaluate_models(b747_design, ann, {"m": comp}, actuator=act, scales={"large": 1.0}, duration=DURATION, seed=0)
    peak = ev.lstm["m"]["large"].metrics([(0.0, DURATION)])["windows"][f"0-{DURATION:g}"]["peak_e_q"]
    assert seeded.run_seeds == [0]
    # one name, one unit: the benchmark's peak_e_q is the evaluation's (rad/s), peak_e_y (q) the same
    met = seeded.get("ann+lstm").metrics
    assert met["peak_e_q"][0] == pytest.approx(peak, rel=1e-12) and met["peak_e_y"][0] == met["peak_e_q"][0]
    assert met["peak_e_q_deg"][0] == pytest.approx(np.degrees(peak), rel=1e-12)
