"""Inputs that are checked before any work and never silently ignored: the late checks of `tune` and
`benchmark`, unknown names, coercion, sampling times, sizes and loop counts, and the Python API's
named errors (each case of the hostile-input review, with the message it gets)."""

from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lstmac as L
from lstmac.cli import main
from lstmac.controllers.cl_mrac import ConcurrentLearningMRAC
from lstmac.controllers.compensator import GRUCompensator
from lstmac.controllers.deep_mrac import DeepMRAC
from lstmac.controllers.l1 import L1Adaptive
from lstmac.controllers.mrac import MRAC
from lstmac.controllers.networks.gru import GRUNet
from lstmac.controllers.registry import config_for
from lstmac.core.generator import ScheduleGenerator
from lstmac.experiments.benchmark import parse_model_specs, plan_benchmark, run_benchmark
from lstmac.experiments.setup import controller_config, run_metrics

QUICK = ["--controllers", "baseline", "ann", "--n", "2", "--duration", "2", "--quiet"]


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err
    return err


@pytest.fixture(scope="module")
def gru_folder(tmp_path_factory):
    design = L.ClosedLoopDesign.from_plant("b747")
    net = GRUNet.create(3, 4, 1, key=jax.random.PRNGKey(0))
    comp = GRUCompensator(net, [-0.05, -0.2, -0.08], [0.07, 0.19, 0.08], offset_samples=20)
    return L.save_model(
        tmp_path_factory.mktemp("gru") / "model", comp, design=design, dt=0.01, seed=0, normalisation={}
    )


# ------------------------------------------------------------------ late checks: found before any work
@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--tuned", "{tmp}/bad_real.toml", "--setting", "all"], "[b747.real.l1.l1]: invalid [controller.l1]: omega"),
        (["--seed", "-1"], "argument --seed: must be an integer from 0"),
        (["--n", "1000000000"], "loop iterations, more than the 1e+09 allowed"),
        (["--duration", "1e9"], "loop iterations, more than the 1e+09 allowed"),
        (["--model", "LSTM=x"], "'LSTM' is not a controller kind that runs a trained model"),
        (["--model", "lstm=x"], "no controller of this benchmark (baseline, ann) uses a lstm model"),
        (["--controllers", "l1", "l1"], "the controllers name l1 twice"),
        (["--tuned", "{tmp}/b474.toml"], "[b474] names no plant preset"),
        (["--tuned", "{tmp}/stray.toml"], "[b747.limits.l1.mrac]: mrac is not a component of l1"),
        (["--tuned", "{tmp}/flat.toml"], "[b747.limits.l1.l1] must be a table of l1 values, got 3"),
    ],
)
def test_benchmark_refuses_bad_input_before_any_work(tmp_path, capsys, args, fragment):
    (tmp_path / "bad_real.toml").write_text("[b747.real.l1.l1]\nomega = -1.0\n")
    (tmp_path / "b474.toml").write_text("[b474.limits.l1.l1]\nomega = 3.0\n")
    (tmp_path / "stray.toml").write_text("[b747.limits.l1.mrac]\ngamma = 3.0\n")
    (tmp_path / "flat.toml").write_text("[b747.limits.l1]\nl1 = 3\n")
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    t0 = time.perf_counter()
    assert main(["benchmark", *QUICK, *args, "--out", str(tmp_path / "o")]) == 2
    assert fragment in _err(capsys)
    assert time.perf_counter() - t0 < 30  # no simulation ran
    assert not (tmp_path / "o" / "manifest.json").exists()


def test_a_gru_folder_given_as_an_lstm_is_refused_before_any_run(tmp_path, capsys, gru_folder):
    assert (
        main(
            [
                "benchmark",
                "--controllers",
                "baseline",
                "ann+lstm",
                "--model",
                f"lstm={gru_folder}",
                "--n",
                "1",
                "--duration",
                "1",
                "--quiet",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    err = _err(capsys)
    assert "ann+lstm in the limits setting" in err and "holds a GRU compensator" in err
    assert not (tmp_path / "o" / "manifest.json").exists()
    with pytest.raises(L.ConfigError, match="runs a trained model"):
        parse_model_specs(["LSTM=dir"])
    with pytest.raises(L.ConfigError, match="names lstm twice"):
        parse_model_specs(["lstm=a", "lstm=b"])
    with pytest.raises(L.ConfigError, match="KIND=DIR"):
        parse_model_specs(["lstm"])


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--merge-into", "{tmp}"], "is a folder"),
        (["--merge-into", "{tmp}/other.toml"], "(--merge-into takes a file of tuned tables"),
        (["--merge-into", "{tmp}/broken.toml"], "is not valid TOML"),
        (["--seed", "-1"], "argument --seed"),
        (["--trials", "0"], "argument --trials: must be an integer from 1 to 10000"),
        (["--controllers", "l1", "l1"], "name l1 twice"),
        (["--model", "gru=x"], "none of the kinds to tune (ann, mrac, cl-mrac, l1) uses a gru model"),
        (["--plant", "b474"], "unknown plant preset 'b474'"),
    ],
)
def test_tune_refuses_bad_input_before_any_search(tmp_path, capsys, args, fragment):
    pytest.importorskip("optuna")
    (tmp_path / "other.toml").write_text('[plant]\npreset = "b747"\n')
    (tmp_path / "broken.toml").write_text("[b747\n")
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    t0 = time.perf_counter()
    assert main(["tune", "--setting", "limits", *args, "--quiet", "--out", str(tmp_path / "o")]) == 2
    assert fragment in _err(capsys)
    assert time.perf_counter() - t0 < 30
    assert not (tmp_path / "o" / "manifest.json").exists()


# ------------------------------------------------------------------ the experiment a plant preset brings
def test_simulate_with_the_wing_rock_plant_runs_the_wing_rock_experiment(tmp_path, capsys):
    import tomllib

    assert (
        main(["simulate", "--plant", "wing-rock", "--duration", "1", "--no-figures", "--out", str(tmp_path / "wr")])
        == 0
    )
    assert "wing-rock / ann / wing-rock-test" in capsys.readouterr().out
    cfg = tomllib.loads((tmp_path / "wr" / "config.toml").read_text())
    assert cfg["uncertainty"]["preset"] == "wing-rock-test" and cfg["reference"]["kind"] == "square"
    assert cfg["baseline"]["Q_lqr"] == [10.0, 1.0, 10.0]


# ------------------------------------------------------------------ coercion and strict types
@pytest.mark.parametrize(
    "data, fragment",
    [
        ({"sensors": {"delay": True}}, "sensors.delay: must be a number, not a boolean"),
        ({"actuator": {"lag": True}}, "actuator.lag: must be a number, not a boolean"),
        ({"sensors": {"noise_std": [True, 0.1]}}, "must be a number, not a boolean"),
        ({"controller": {"kind": "l1", "l1": {"omega": "20"}}}, "omega: must be a number, not a string"),
        ({"controller": {"ann": {"n_hidden": True}}}, "n_hidden: must be an integer, not a boolean"),
        ({"train": {"episodes": "10"}}, "train.episodes: must be an integer, not a string"),
        ({"simulation": {"dt": "0.01"}}, "simulation.dt"),
    ],
)
def test_config_refuses_what_the_api_refuses(data, fragment):
    with pytest.raises(L.ConfigError) as info:
        L.load_config(None, data)
    assert fragment in str(info.value)
    assert L.load_config(None, {"actuator": {"saturation": True, "lag": 0.05}}).actuator.lag == 0.05  # valid


# ------------------------------------------------------------------ blame, sampling times, sizes
def test_a_divergence_caused_by_sensor_noise_names_the_noise(b747_design, short_schedule):
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], sensors=L.Sensors([1e300, 1e300]))
    with pytest.raises(
        L.SimulationDiverged,
        match=r"the sensor noise \(noise_std = \[1e\+300, 1e\+300\]\) is the "
        "cause, not the uncertainty",
    ) as info:
        sim.run(short_schedule, duration=3.0)
    assert info.value.segment_label == "sensor noise"


def test_a_component_built_for_another_step_is_refused(b747_design):
    for comp in (
        L1Adaptive(b747_design, dt=0.05),
        ConcurrentLearningMRAC(b747_design, dt=0.05),
        DeepMRAC(b747_design, dt=0.05),
    ):
        with pytest.raises(
            L.ConfigError,
            match=rf"{type(comp).__name__} was built for dt = 0.05 s, and this "
            "simulator steps dt = 0.01 s",
        ):
            L.Simulator(b747_design, [comp], dt=0.01)
    L.Simulator(b747_design, [L1Adaptive(b747_design, dt=0.05)], dt=0.05)  # its own step is fine
    for bad in (0, -0.01, math.inf, True, "0.01"):
        with pytest.raises(L.ConfigError, match="positive, finite step"):
            ConcurrentLearningMRAC(b747_design, dt=bad)


def test_sizes_and_loop_counts_are_estimated_and_refused(b747_design, monkeypatch):
    unc = L.get_uncertainty("paper-test")
    # a transport delay longer than the run, or whose buffer would not fit
    long = L.Simulator(b747_design, [], sensors=L.Sensors(None, delay=1e7, n_p=2))
    with pytest.raises(L.ConfigError, match="the transport delay of 1e\\+07 s is longer than the run"):
        long.rollout_fn(unc, duration=60.0)
    monkeypatch.setenv("LSTMAC_MAX_BYTES", "50000")
    meas = L.Simulator(b747_design, [], sensors=L.Sensors(None, delay=50.0, delay_on="measurement", n_p=2))
    with pytest.raises(L.ConfigError, match=r"the state of 1 run\(s\).*transport delay's buffer of 5000 steps"):
        meas.rollout_fn(unc, duration=60.0, record=())
    monkeypatch.delenv("LSTMAC_MAX_BYTES")
    # deep MRAC's inner loop
    heavy = L.Simulator(b747_design, [DeepMRAC(b747_design, sgd_steps=10_000, update_every=1)])
    with pytest.raises(L.ConfigError, match="inner iterations of the components.*LSTMAC_MAX_STEPS"):
        heavy.rollout_fn(unc, duration=60.0)
    for values, fragment in (
        ({"batch_size": 10**9}, "batch_size: Input should be less than or equal to 100000"),
        ({"sgd_steps": 10**9}, "sgd_steps: Input should be less than or equal to 10000"),
        ({"update_every": 1e30}, "update_every"),
        ({"record_every": 10**30}, "record_every"),
    ):
        with pytest.raises(L.ConfigError, match=fragment):
            L.load_config(None, {"controller": {"kind": "deep-mrac", "deep-mrac": values}})
        with pytest.raises(L.ConfigError, match=fragment):
            DeepMRAC(b747_design, **values)
    for values, fragment in (
        ({"stack_size": 10**9}, "stack_size: Input should be less than or equal to 1000"),
        ({"record_every": 10**30}, "record_every: Input should be less than or equal"),
    ):
        with pytest.raises(L.ConfigError, match=fragment):
            ConcurrentLearningMRAC(b747_design, **values)
    with pytest.raises(L.ConfigError, match="V_M: must be at most 1e\\+100"):
        L.load_config(None, {"controller": {"ann": {"V_M": 1e200}}})
    with pytest.raises(L.ConfigError, match="number of schedules"):
        ScheduleGenerator(b747_design, L.Step(0.1, 1.0)).schedules(10**12)


# ------------------------------------------------------------------ the Python API names its errors
def test_the_python_api_raises_named_lstmac_errors(b747_design):
    d = b747_design
    cases = [
        (lambda: L.Sensors("high"), "noise_std must be a number"),
        (lambda: L1Adaptive(d, omega="fast"), r"invalid L1Adaptive \(l1\) arguments: omega"),
        (lambda: L1Adaptive("b747"), "L1Adaptive needs a ClosedLoopDesign"),
        (lambda: L1Adaptive(omega=20.0), "L1Adaptive needs a ClosedLoopDesign"),
        (lambda: MRAC(d, gamma="10"), r"invalid MRAC \(mrac\) arguments: gamma"),
        (lambda: MRAC(d, features="alpha*q"), "features must be a list of expressions"),
        (lambda: ConcurrentLearningMRAC(d, record_every="ten"), "record_every"),
        (lambda: config_for("l1", list), "must be a table"),
        (lambda: config_for("l1", {"omega": True}), "not a boolean"),
        (lambda: controller_config("b747", "l1", "limits", tuned={"l1": 5}), "tuned values of l1 must be a table"),
        (lambda: controller_config("b747", "l1", "limits", tuned={"l1": {"mrac": {}}}), "not part of l1"),
        (lambda: controller_config("b747", "l1", "sideways"), "unknown setting 'sideways'"),
        (lambda: run_benchmark(controllers=["baseline"], seed=-1, n=1, duration=1.0), "seed must be between"),
        (lambda: run_metrics({"u": np.zeros((1, 3, 1))}, np.array([-1]), design=d, dt=0.01), "missing: x, x_m"),
        (lambda: L.Simulator(d, None), "components must be a list"),
        (lambda: L.AdaptiveNN(d, kappa="1"), "kappa: must be a number"),
        (lambda: L.load_config(None, {"controller": {"ann": {"W_M": 1e200}}}), "W_M"),
    ]
    for fn, fragment in cases:
        with pytest.raises(L.LstmacError, match=fragment):
            fn()


def test_a_users_segment_function_is_named_when_it_fails(b747_design):
    sim = L.Simulator(b747_design, [])

    def raises(x, t):
        raise ValueError("boom")

    def python_if(x, t):
        return jnp.ones(1) if x[0] > 0 else jnp.zeros(1)

    cases = [
        (raises, "cannot be traced by JAX.*ValueError: boom"),
        (lambda x, t: jnp.ones(3), r"returns shape \(3,\).*must return 1 number"),
        (python_if, "cannot be traced by JAX.*TracerBoolConversionError"),
        (lambda x, t: "f", "(cannot be traced by JAX|returns a str)"),
    ]
    for fn, fragment in cases:
        unc = L.Uncertainty(
            [L.Segment(0.0, 1.0, lambda x, t: jnp.zeros(1), "0"), L.Segment(1.0, 9.0, fn, "mine")], name="user"
        )
        with pytest.raises(L.ConfigError, match=r"uncertainty 'user' segment 1 \[1, 9\) s: mine: .*" + fragment):
            sim.rollout_fn(unc, duration=2.0)


def test_saving_a_result_onto_a_file_is_refused(tmp_path, b747_design, short_schedule):
    res = L.Simulator(b747_design, []).run(short_schedule, duration=1.0)
    (tmp_path / "f").write_text("")
    with pytest.raises(L.ConfigError, match="it is a file, not a folder"):
        res.save(tmp_path / "f", figures=False)
    with pytest.raises(L.ConfigError, match="unknown plot kind"):
        res.plot("sideways")


def test_every_kind_is_one_plan_and_a_plan_checks_the_whole_benchmark():
    plan = plan_benchmark(settings=["limits", "real"], controllers=["baseline", "l1"], n=2, duration=1.0)
    assert plan.units() == ["limits/baseline", "limits/l1", "real/baseline", "real/l1"]
    assert set(plan.tuned["limits"]) == {"l1"}  # only the benchmarked kinds' tuned values
    with pytest.raises(L.ConfigError, match="--scale applies to a preset"):
        plan_benchmark(scale=2.0)
    with pytest.raises(L.ConfigError, match="name one twice"):
        plan_benchmark(settings=["limits", "limits"])
