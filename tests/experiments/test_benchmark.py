"""The Monte Carlo generator, the benchmark and the tuning searches (small and fast)."""

import json
import math

import numpy as np
import pytest

import lstmac as L
from lstmac.core.generator import FAMILIES, ScheduleGenerator
from lstmac.experiments.benchmark import batch_metrics, run_benchmark, save_benchmark, tuned_tables


@pytest.fixture(scope="module")
def generator(b747_design):
    return ScheduleGenerator(b747_design, L.Step(0.1, 1.0), duration=30.0)


def test_generator_is_seeded_and_splits_are_disjoint(generator):
    a = generator.schedules(5, seed=3)
    b = generator.schedules(5, seed=3)
    assert [u.summary() for u in a] == [u.summary() for u in b]
    train = generator.schedules(5, seed=3, split="train")
    other = generator.schedules(5, seed=4)
    as_text = lambda us: {json.dumps(u.summary()["segments"]) for u in us}  # noqa: E731
    assert not as_text(a) & as_text(train) and not as_text(a) & as_text(other)


def test_generated_schedules_are_contiguous_sized_and_share_one_function_table(generator):
    uncs = generator.schedules(40, seed=0)
    fns = set()
    for u in uncs:
        segs = u.segments
        assert segs[0].start == 0.0 and segs[0].label == "0" and 2.0 <= segs[1].start <= 5.0
        for s0, s1 in zip(segs, segs[1:]):
            assert math.isclose(s0.end, s1.start)
        for seg in segs[1:]:
            value = abs(float(np.asarray(seg.fn.numpy(generator.typical, 0.0)).reshape(-1)[0]))
            size = abs(seg.gain) * (1.0 if seg.label.split("*(", 1)[-1].startswith("sin(") else value)
            assert (
                generator.size_min * generator.u_typ * (1 - 1e-9)
                <= size
                <= generator.size_max * generator.u_typ * (1 + 1e-9)
            )
        fns |= {seg.fn for seg in segs}
    # every family is drawn, from one shared table (one compiled loop for the whole batch)
    drawn = {seg.label.split("*(", 1)[-1] for u in uncs for seg in u.segments[1:]}
    assert len(drawn) >= len(FAMILIES)
    assert len(fns) <= 1 + sum(len(v) for v in generator._table.values())


def test_generator_refuses_bad_input(b747_design):
    with pytest.raises(L.ConfigError, match="family"):
        ScheduleGenerator(b747_design, L.Step(0.1, 1.0), families=("nope",))
    with pytest.raises(L.ConfigError, match="positive integer"):
        ScheduleGenerator(b747_design, L.Step(0.1, 1.0)).schedules(0)


def test_batch_metrics_by_hand():
    t = np.arange(5) * 0.1
    e = np.zeros((2, 5, 3))
    e[0, :, 1] = [0, 0.1, -0.2, 0.1, 0]
    e[1, 2, 1] = np.nan
    u = np.zeros((2, 5, 1))
    u[0, :, 0] = [0, 0.1, 0.0, 0.2, 0.2]
    sig = {"t": t, "e": e, "u": u, "rate_sat": np.zeros((2, 5, 1))}
    C = np.zeros((3, 1))
    C[1, 0] = 1.0
    m = batch_metrics(
        sig, np.array([-1, -1]), dt=0.1, C_out=C, state_names=("a", "q"), state_units=("rad", "rad/s"), input_unit="rad"
    )
    r2d = 180 / math.pi
    # the names and units of compute_metrics: SI, and each angle's degrees under _deg
    assert math.isclose(m["peak_e_y"][0], 0.2) and math.isclose(m["peak_e_y_deg"][0], 0.2 * r2d)
    assert math.isclose(m["rms_e_y"][0], math.sqrt(0.06 / 5))
    assert math.isclose(m["rms_e_y_deg"][0], math.sqrt(0.06 / 5) * r2d)
    assert math.isclose(m["peak_rate_u"][0], 2.0) and math.isclose(m["peak_rate_u_deg"][0], 2.0 * r2d)  # 0.2 / 0.1
    assert math.isclose(m["total_variation_u"][0], 0.4) and math.isclose(m["total_variation_u_deg"][0], 0.4 * r2d)
    assert math.isclose(m["peak_e_q"][0], 0.2) and "peak_e_a_deg" in m and m["frac_rate_sat"][0] == 0.0
    assert m["diverged"].tolist() == [0.0, 1.0] and math.isinf(m["peak_e_y"][1]) and math.isinf(m["peak_e_y_deg"][1])
    metres = batch_metrics(
        sig, np.array([-1, -1]), dt=0.1, C_out=C, state_names=("a", "q"), state_units=("m", "m/s"), input_unit="N"
    )
    assert not any(k.endswith("_deg") for k in metres) and metres["peak_e_y"][0] == m["peak_e_y"][0]


def test_benchmark_runs_every_controller_on_the_same_schedules(tmp_path):
    res = run_benchmark(controllers=["baseline", "ann", "oracle"], setting="limits", n=3, seed=1, duration=8.0)
    rows = {r["controller"]: r for r in res.summary()}
    assert rows["oracle"]["peak_e_y_x_oracle"] in (None, pytest.approx(1.0))  # None where it is exact
    assert rows["oracle"]["peak_e_y_deg_median"] < rows["baseline"]["peak_e_y_deg_median"]
    assert res.shown("peak_e_y") == "peak_e_y_deg" and res.shown("frac_rate_sat") == "frac_rate_sat"
    assert all(r["runs"] == 3 for r in rows.values())
    assert res.rate_limit == pytest.approx(37.0)
    assert rows["oracle"]["peak_rate_u_deg_p90"] <= 37.0 + 1e-6  # deg/s, as the rate limit is given
    report = save_benchmark([res], tmp_path)
    text = report.read_text()
    assert "`oracle`" in text and "seed 1" in text
    for name in (
        "table_b747_limits.md",
        "table_b747_limits.csv",
        "runs_b747_limits.csv",
        "benchmark_b747_limits.json",
        "run.json",
        "figures/boxes_b747_limits.png",
        "figures/tradeoff_b747_limits.png",
    ):
        assert (tmp_path / name).exists(), name
    data = json.loads((tmp_path / "benchmark_b747_limits.json").read_text())
    assert len(data["runs"]["ann"]["peak_e_y"]) == 3
    from lstmac.experiments.benchmark import BenchmarkResult

    again = BenchmarkResult.from_dict(data)  # a saved result renders the same table
    assert again.table_markdown() == res.table_markdown()
    # a file of the names before one set of names (degrees under the bare names, peak_dudt, tv_u,
    # rate_sat) is read under the names now and renders the same table
    rename = {"peak_rate_u": "peak_dudt", "total_variation_u": "tv_u", "frac_rate_sat": "rate_sat"}
    old = json.loads(json.dumps(data))
    for kind, met in old["runs"].items():
        old["runs"][kind] = {rename.get(k, k): met.get(f"{k}_deg", met[k]) for k in met if not k.endswith("_deg")}
    assert "peak_dudt" in old["runs"]["ann"] and "peak_e_y_deg" not in old["runs"]["ann"]
    before = BenchmarkResult.from_dict(old)
    assert before.table_markdown() == res.table_markdown()
    assert list(before.get("ann").metrics) == list(res.get("ann").metrics)
    np.testing.assert_allclose(before.get("ann").metrics["peak_e_q"], res.get("ann").metrics["peak_e_q"], rtol=1e-15)


def test_no_ratio_to_an_exact_canceller():
    from lstmac.experiments.benchmark import BenchmarkResult, ControllerRuns

    def runs(kind, peak):
        return ControllerRuns(
            kind, {"peak_e_y": np.array([peak]), "rms_e_y": np.array([peak]), "diverged": np.array([0.0])}, 1.0
        )

    res = BenchmarkResult(
        "b747",
        "ideal",
        "x",
        1,
        0,
        [0],
        1.0,
        0.01,
        "q",
        {"y": "deg/s", "u": "deg"},
        [runs("ann", 0.1), runs("oracle", 1e-15)],
        None,
    )
    assert res.summary()[0]["peak_e_y_x_oracle"] is None
    res.controllers[1] = runs("oracle", 0.05)
    assert res.summary()[0]["peak_e_y_x_oracle"] == pytest.approx(2.0)


def test_the_gap_is_per_run_ratios_to_the_measured_limit_on_the_same_runs():
    from lstmac.experiments.benchmark import BenchmarkResult, ControllerRuns

    def runs(kind, peak, rms, members=()):
        k = max(1, len(members))
        return ControllerRuns(
            kind,
            {"peak_e_y": np.tile(peak, k), "rms_e_y": np.tile(rms, k), "diverged": np.zeros(3 * k)},
            1.0,
            {},
            list(members),
            None if not members else np.repeat(np.arange(k), 3),
        )

    ref = np.array([1.0, 2.0, 4.0])
    res = BenchmarkResult(
        "b747",
        "limits",
        "x",
        3,
        0,
        [0, 1, 2],
        1.0,
        0.01,
        "q",
        {"y": "deg/s", "u": "deg"},
        [
            runs("l1", ref * [1.5, 1.1, 1.2], ref),
            runs("cl-mrac", ref * [1.0, 1.3, np.inf], ref * 2),
            runs("ann+lstm", ref * [1.05, 1.05, 1.05], ref, members=("s0", "s1")),
            runs("oracle", ref * 0.9, ref),
            runs("mpc-measured", ref, ref),
        ],
        None,
    )
    gap = res.gap()
    assert [g["controller"] for g in gap] == ["ann+lstm", "l1", "cl-mrac"]  # the bounds left out
    l1 = gap[1]
    assert l1["runs"] == 3 and l1["peak_ratio_median"] == pytest.approx(1.2) and l1["peak_ratio_p90"] == 1.5
    assert gap[2]["peak_ratio_p90"] == np.inf and gap[2]["rms_ratio_median"] == pytest.approx(2.0)
    assert gap[0]["runs"] == 6 and gap[0]["peak_ratio_p90"] == pytest.approx(1.05)
    assert res.subset([0]).gap("oracle")[0]["controller"] == "cl-mrac"
    res.controllers.pop()
    assert res.gap() == []


def test_tuned_tables_reach_the_controllers(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text("[b747.limits.l1.l1]\nomega = 55.0\n")
    assert tuned_tables("b747", "limits", p) == {"l1": {"l1": {"omega": 55.0}}}
    res = run_benchmark(
        controllers=["l1"], setting="limits", n=1, seed=0, duration=2.0, tuned=tuned_tables("b747", "limits", p)
    )
    assert res.controllers[0].config["l1"]["omega"] == 55.0
    p.write_text("[b747\n")
    with pytest.raises(L.ConfigError, match="malformed"):
        tuned_tables("b747", "limits", p)


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_tuning_search_improves_on_the_defaults_on_training_schedules():
    pytest.importorskip("optuna")
    from lstmac.experiments.tuning import tune, tuning_objective

    res = tune("l1", setting="ideal", trials=4, duration=10.0)
    assert res.schedule == "paper-train" and res.scales == (0.2, 2.0)
    assert res.trials[0]["params"] == {"l1.omega": 20.0, "l1.predictor_input": "commanded"}  # the defaults first
    assert res.best_value == min(t["J"] for t in res.trials) <= res.trials[0]["J"]
    assert res.best["l1"]["omega"] > 0
    # the objective of a table found elsewhere: the search's best scores its own J again
    assert tuning_objective("l1", res.best, setting="ideal", duration=10.0) == res.best_value


@pytest.mark.slow
def test_values_without_a_design_score_as_diverged_and_a_search_of_none_is_an_error(monkeypatch):
    """A trial whose values give the controller no design (kf-dob's Riccati equation unsolved, say)
    scores DIVERGED_J with its reason and the search goes on; a search where no trial builds fails."""
    pytest.importorskip("optuna")
    from lstmac import ConfigError
    from lstmac.experiments import objective, tuning

    real_build = objective.build

    def build(cfg):
        if cfg.controller.kind == "l1" and cfg.controller.component_config("l1").omega != 20.0:
            raise ConfigError("no design for this omega")  # all but the defaults
        return real_build(cfg)

    monkeypatch.setattr(objective, "build", build)  # where a trial builds its controller
    res = tuning.tune("l1", setting="ideal", trials=5, duration=2.0)
    failed = [t for t in res.trials if "error" in t]
    assert failed and all(t["J"] == tuning.DIVERGED_J and "omega" in t["error"] for t in failed)
    assert len(failed) == 4 and res.best_value < tuning.DIVERGED_J and res.best["l1"]["omega"] == 20.0

    def never(cfg):
        if cfg.controller.kind == "l1":
            raise ConfigError("never")
        return real_build(cfg)

    monkeypatch.setattr(objective, "build", never)
    with pytest.raises(ConfigError, match="no trial of the l1 search built a controller; the first: never"):
        tuning.tune("l1", setting="ideal", trials=2, duration=2.0)


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_the_objective_on_the_generators_train_split_draws_schedules_the_canceller_holds_never_the_test_split():
    pytest.importorskip("optuna")
    from lstmac._errors import ConfigError
    from lstmac.config.assembly import build
    from lstmac.core.generator import ScheduleGenerator
    from lstmac.experiments.setup import controller_config
    from lstmac.experiments.tuning import generator_schedules, plan_tuning, tune

    base = build(controller_config("b747", "baseline", "limits"))
    uncs, idx = generator_schedules(base, "limits", duration=10.0, dt=0.01, n=3)
    gen = ScheduleGenerator(base.design, base.reference, duration=10.0)
    assert len(uncs) == 3 and idx == sorted(idx)
    for u, i in zip(uncs, idx):
        assert u.name == gen.schedule(i, seed=0, split="train").name != gen.schedule(i, seed=0, split="test").name
    res = tune("l1", setting="limits", trials=2, duration=10.0, schedules="generator")
    assert res.scales == () and res.schedule.startswith("the generator's train split") and np.isfinite(res.best_value)
    assert res.to_dict()["objective_schedules"] == "generator"
    assert plan_tuning(kinds=["l1"], schedules="generator").identity()["schedules"] == "generator"
    assert "schedules" not in plan_tuning(kinds=["l1"]).identity()  # earlier tune folders stay valid
    with pytest.raises(ConfigError, match="schedules"):
        plan_tuning(kinds=["l1"], schedules="test")


def test_a_search_at_a_smaller_step_widens_the_rates_by_the_same_factor():
    from lstmac._errors import ConfigError
    from lstmac.cli import build_parser
    from lstmac.experiments.tuning import NYQUIST_PARAMETERS, RATE_PARAMETERS, SPACES, space_for

    for kind, space in SPACES.items():
        fine = space_for(kind, 0.0025)
        for name, rng in space.items():
            if name in RATE_PARAMETERS:
                # a digital filter's cut-off also stays under 0.9 of the step's Nyquist frequency
                top = min(4 * rng[1], 0.9 * np.pi / 0.0025) if name in NYQUIST_PARAMETERS else 4 * rng[1]
                assert fine[name] == (rng[0], top)
            else:
                assert fine[name] == rng  # sizes, scales, bounds and choices stay
    assert space_for("l1", 0.01) == SPACES["l1"]
    with pytest.raises(ConfigError, match="dt"):
        space_for("l1", 0.0)
    args = build_parser().parse_args(["tune", "--dt", "0.0025", "--out", "x"])
    assert args.dt == 0.0025


def _result(setting, rows):
    """A hand-made benchmark result: ``rows`` is {kind: (peak_e_y runs, total_variation_u runs)}."""
    from lstmac.experiments.benchmark import BenchmarkResult, ControllerRuns

    runs = []
    for kind, (peak, tv) in rows.items():
        peak, tv = np.asarray(peak, float), np.asarray(tv, float)
        met = {
            "peak_e_y": peak,
            "rms_e_y": peak / 3,
            "peak_rate_u": tv / 10,
            "total_variation_u": tv,
            "frac_rate_sat": 0 * tv,
            "diverged": np.isinf(peak).astype(float),
        }
        runs.append(ControllerRuns(kind, met, 1.0))
    return BenchmarkResult(
        "b747",
        setting,
        "random schedules",
        len(peak),
        0,
        list(range(len(peak))),
        60.0,
        0.01,
        "q",
        {"y": "deg/s", "u": "deg"},
        runs,
        37.0 if setting != "ideal" else None,
    )


def test_tradeoff_figure_has_a_panel_per_setting_one_legend_and_a_floor_for_exact_zeros(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from lstmac.experiments.benchmark import tradeoff_figure

    ideal = _result(
        "ideal",
        {
            "oracle": ([1e-14, 2e-14, 1e-14], [50, 60, 55]),
            "l1": ([0.1, 0.2, 0.3], [70, 80, 90]),
            "ann": ([np.inf, np.inf, 1.0], [100, 100, 100]),
        },
    )
    limits = _result(
        "limits",
        {
            "oracle": ([0.5, 0.6, 0.7], [60, 70, 80]),
            "l1": ([0.6, 0.7, 0.8], [90, 95, 99]),
            "ann": ([1.0, 2.0, 3.0], [300, 400, 500]),
        },
    )
    fig = tradeoff_figure({"ideal": ideal, "limits": limits}, title="t")
    panels = [ax for ax in fig.axes if ax.get_xlabel()]
    assert [ax.get_title().split(",")[0] for ax in panels] == ["ideal", "limits"]
    assert all(ax.get_xlabel().startswith("median total variation of u") for ax in panels)
    legend = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert legend == ["oracle", "l1", "ann"]  # one legend names every controller
    texts = [t.get_text() for t in panels[0].texts]
    assert not any(t in ("oracle", "l1", "ann") for t in texts)  # no labels on the points to overlap
    assert any(t.startswith("exact: peak error") for t in texts) and "median diverged: ann" in texts
    floor = min(ax_y for ax_y in (line.get_ydata()[0] for line in panels[0].get_lines()))
    ys = sorted(float(c.get_offsets()[0][1]) for c in panels[0].collections)
    assert math.isclose(ys[0], floor) and 1e-9 < ys[0] < 0.1  # the exact zero sits on the floor line
    assert len(panels[1].collections) == 3 and not panels[1].texts
    boxes = ideal.plot(tmp_path)
    assert set(boxes) == {"boxes", "tradeoff"} and (tmp_path / boxes["boxes"]).exists()


def test_box_labels_count_the_diverged_runs(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import lstmac.experiments.benchmark_result as bm

    seen = {}
    real_save = bm.save_figure

    def keep(fig, path, *a, **k):
        seen[str(path)] = [t.get_text() for ax in fig.axes for t in ax.get_xticklabels()] + [fig._suptitle.get_text()]
        return real_save(fig, path, *a, **k)

    monkeypatch.setattr(bm, "save_figure", keep)
    res = _result("limits", {"ann": ([np.inf, 1.0, 2.0], [10, 20, 30]), "l1": ([0.5, 0.6, 0.7], [9, 8, 7])})
    res.plot(tmp_path)
    labels = next(v for k, v in seen.items() if "boxes" in k)
    assert "ann\n(1 diverged)" in labels and "l1" in labels
    assert "1 diverged runs left out of the boxes, counted under the labels" in labels[-1]


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_the_tuner_compiles_once_per_structure_and_never_reuses_a_loop_across_static_settings():
    """A trial reuses the compiled loop only when the components' tree (static fields included) and
    every leaf's shape agree: L1's predictor input is static, its omega is a leaf."""
    from lstmac.experiments.tuning import Objective

    obj = Objective("b747", "l1", "limits", dt=0.01, models=None, duration=3.0)
    j1, _ = obj.evaluate({"l1": {"omega": 20.0}})
    j2, _ = obj.evaluate({"l1": {"omega": 40.0}})
    assert len(obj._fns) == 1 and j1 != j2
    j3, _ = obj.evaluate({"l1": {"omega": 20.0, "predictor_input": "applied"}})
    assert len(obj._fns) == 2 and j3 != j1  # a reused loop would have run the commanded variant: j1


@pytest.mark.slow  # two 110-s runs
def test_the_estimate_picture_ranks_the_switches_and_times_each_estimate(tmp_path):
    from lstmac.experiments.estimates import estimates_after_switches

    res = estimates_after_switches(["indi", "l1"], setting="limits", switches=3)
    dt = float(res.t[1] - res.t[0])
    jumps = [abs(res.f[int(round(ts / dt)) + 1] - res.f[int(round(ts / dt)) - 1]) for ts in res.switches]
    assert len(res.switches) == 3 and jumps == sorted(jumps, reverse=True) and jumps[-1] > 0
    lags = res.lags()
    # indi reacts to the residual within a few samples of each switch
    assert all(v is not None and v < 0.2 for v in lags["indi"])
    assert "| `indi` |" in res.to_markdown()
    res.plot(tmp_path / "e.png")
    assert (tmp_path / "e.png").stat().st_size > 10_000


@pytest.mark.slow  # two 110-s runs
def test_the_peaks_after_each_switch_are_the_run_s_own_and_read_against_the_reference():
    """Each controller's peak after each switch is its run's per-switch metric, the table's ratio the peak
    over the reference's after the same switch; a reference that is not among the controllers is refused."""
    from lstmac import ConfigError
    from lstmac.experiments.estimates import peaks_after_switches

    res = peaks_after_switches(["baseline", "oracle"], setting="ideal", reference="oracle")
    base, ref = res.peaks["baseline"], res.peaks["oracle"]
    assert len(base) == len(ref) == len(res.switches) > 3 and res.output == "e_q (deg/s)"
    assert max(base) > max(ref) > 0  # the canceller leaves less after a switch than the LQR alone
    row = next(line for line in res.to_markdown().splitlines() if line.startswith("| `baseline`"))
    assert f"{base[0]:.3f} [{base[0] / ref[0]:.2f}]" in row
    with pytest.raises(ConfigError, match="not among the controllers"):
        peaks_after_switches(["baseline"], reference="mpc-measured")
