"""The differentiable training method (issue 19): the actuator's gradient surrogates, the tracking
cost of the closed loop, its gradient through the whole loop, and the trainer's seeds and resume
(tiny runs: the real comparison is in benchmarks/ and docs/training.md)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lstmac as L
from lstmac._errors import ConfigError
from lstmac.core.actuator import SURROGATES, SaturatingActuator, clip
from lstmac.core.gradients import Detach, Truncate
from lstmac.training import TrainHyperparams
from lstmac.training.trainer import Trainer

TINY = dict(
    method="differentiable",
    episodes=4,
    ramp_episodes=1,
    duration=6.0,
    hidden_size=8,
    val_every=2,
    val_scales=(0.5,),
    val_random=1,
    checkpoint_every=2,
    offset_samples=50,
    scales=[1.0],
)
NORMALISATION = (np.array([-0.05, -0.2, -0.08]), np.array([0.07, 0.19, 0.08]))


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def test_a_surrogate_changes_the_backward_pass_of_a_clip_never_its_value():
    xs = jnp.array([-3.0, -0.5, 0.2, 0.99, 4.0])
    for sg in SURROGATES:
        assert np.array_equal(np.asarray(clip(xs, -1.0, 1.0, sg)), np.asarray(jnp.clip(xs, -1.0, 1.0)))
    grad = {sg: np.asarray(jax.vmap(jax.grad(lambda x, sg=sg: clip(x, -1.0, 1.0, sg)))(xs)) for sg in SURROGATES}
    assert np.array_equal(grad["exact"], [0, 1, 1, 1, 0])
    assert np.array_equal(grad["straight-through"], np.ones(5))  # as if the clip were not there
    assert 0 < grad["smooth"][0] < 1e-3 and 0.9 < grad["smooth"][2] <= 1 and 0 < grad["smooth"][3] < 0.9
    # an infinite bound (no magnitude limit) leaves no NaN in the smooth derivative
    assert np.all(np.isfinite(np.asarray(jax.grad(lambda x: clip(x, -jnp.inf, 1.0, "smooth"))(0.3))))
    act = SaturatingActuator(-0.3, 0.3, 0.6)
    st = act.with_surrogate("straight-through")
    u, prev = jnp.array([0.5]), jnp.zeros(1)
    assert np.array_equal(np.asarray(st.sample(u, prev, 0.01)[0]), np.asarray(act.sample(u, prev, 0.01)[0]))
    assert float(jax.grad(lambda v: act.sample(v, prev, 0.01)[0].sum())(u)[0]) == 0.0  # the rate clip binds
    assert float(jax.grad(lambda v: st.sample(v, prev, 0.01)[0].sum())(u)[0]) == 1.0
    assert act.surrogate == "exact" and st.surrogate == "straight-through"
    with pytest.raises(ConfigError, match="surrogate"):
        act.with_surrogate("soft")


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_truncated_backpropagation_stops_the_gradient_between_windows_and_keeps_the_values(b747_design):
    """rollout_fn(gradients=(Truncate(N),)): the same trajectory, and a sample after step N has no gradient with
    respect to the initial state (it has one without truncation); [train] truncate is in seconds."""
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], dt=0.01)
    unc = L.Uncertainty.from_expressions([(0, 1, "0.5*x1*x2")], ("alpha", "q"))
    x0 = jnp.asarray([0.01, 0.02])

    def late(fn, runs):
        return lambda x: jnp.sum(fn(runs._replace(x_p0=x))["x"][60:, :2])

    fn, runs = sim.rollout_fn(unc, duration=1.0, seeds=[0], record=("x",))
    cut, runs_c = sim.rollout_fn(unc, duration=1.0, seeds=[0], record=("x",), gradients=(Truncate(50),))
    assert np.array_equal(np.asarray(fn(runs._replace(x_p0=x0))["x"]), np.asarray(cut(runs_c._replace(x_p0=x0))["x"]))
    assert float(jnp.max(jnp.abs(jax.grad(late(fn, runs))(x0)))) > 0
    assert float(jnp.max(jnp.abs(jax.grad(late(cut, runs_c))(x0)))) == 0.0
    with pytest.raises(ConfigError, match="Truncate"):
        Truncate(-1)
    with pytest.raises(ConfigError, match="GradientPolicy"):
        sim.rollout_fn(unc, duration=1.0, seeds=[0], gradients=(50,))
    # detach: the ANN's own state (its weights' adaptation) carries no gradient; the values are the same
    det, runs_d = sim.rollout_fn(unc, duration=1.0, seeds=[0], record=("x",), gradients=(Detach([0]),))
    assert np.array_equal(np.asarray(fn(runs._replace(x_p0=x0))["x"]), np.asarray(det(runs_d._replace(x_p0=x0))["x"]))
    g_full, g_det = jax.grad(late(fn, runs))(x0), jax.grad(late(det, runs_d))(x0)
    assert float(jnp.max(jnp.abs(g_det))) > 0 and not np.allclose(np.asarray(g_full), np.asarray(g_det), rtol=1e-9)
    with pytest.raises(ConfigError, match="Detach names components"):
        sim.rollout_fn(unc, duration=1.0, seeds=[0], gradients=(Detach([3]),))
    assert TrainHyperparams.defaults(method="differentiable", truncate=1.5).truncate == 150
    with pytest.raises(ConfigError, match="truncate"):
        TrainHyperparams.defaults(method="differentiable", truncate=0.015)


@pytest.fixture(scope="module")
def diff_trainer(b747_design):
    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 6, "-0.1*exp(x1*x2)")], ("alpha", "q"), name="tiny")
    act = SaturatingActuator.from_limits(b747_design.plant.limits)
    return Trainer(
        b747_design, L.AdaptiveNN(b747_design), NORMALISATION, unc, TrainHyperparams.defaults(**TINY), [0], actuator=act
    )


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_the_tracking_cost_is_differentiated_through_the_loop_and_lowers_it(diff_trainer):
    tr = diff_trainer
    assert tr.train_sim.actuator.surrogate == "straight-through" and tr.sim.actuator.surrogate == "exact"
    params = tr.init_params(0)
    key = jax.random.PRNGKey(0)

    def cost(p):
        return tr.tracking_cost(tr.episode_trajectory(p, key, jnp.asarray(1.0), jnp.asarray(1.0)))

    c0, g = jax.value_and_grad(cost)(params)
    norm = float(jnp.sqrt(sum(jnp.sum(x**2) for x in jax.tree.leaves(g))))
    assert np.isfinite(float(c0)) and np.isfinite(norm) and norm > 0
    # a small step against the gradient lowers the cost (the gradient is the loop's, not a surrogate's sign)
    step = 1e-3 / norm
    lower = cost(jax.tree.map(lambda p, d: p - step * d, params, g))
    assert float(lower) < float(c0)
    # with k_lstm = 0 the compensator adds nothing, and nothing flows back to it
    g0 = jax.grad(lambda p: tr.tracking_cost(tr.episode_trajectory(p, key, jnp.asarray(1.0), jnp.asarray(0.0))))(params)
    assert all(float(jnp.max(jnp.abs(x))) == 0.0 for x in jax.tree.leaves(g0))


def test_differentiable_training_logs_its_gradient_and_resumes_bit_identically(diff_trainer):
    full = diff_trainer.train(progress=False)
    assert [r["episode"] for r in full.log] == [1, 2, 3, 4]
    assert all(np.isfinite(r["loss"]) and np.isfinite(r["gradient_norm"]) for r in full.log)
    assert full.log[0]["gradient_norm"] == 0.0 and full.log[-1]["gradient_norm"] > 0  # k_lstm ramps from 0
    part = diff_trainer.train(progress=False, stop_after=2)
    resumed = diff_trainer.train(part, progress=False)
    for x, y in zip(
        _leaves([full.params, full.opt_state, full.best_params]),
        _leaves([resumed.params, resumed.opt_state, resumed.best_params]),
        strict=True,
    ):
        assert np.array_equal(x, y)
    assert np.array_equal(full.best_score, resumed.best_score)


def test_a_run_of_another_method_does_not_depend_on_the_differentiable_settings():
    """The checkpoints of a supervised run written before these settings existed still resume."""
    from lstmac.config import experiment_defaults, load_config
    from lstmac.config.training import DIFFERENTIABLE_FIELDS
    from lstmac.training.normalisation import Normalisation
    from lstmac.training.runs import _fingerprint

    nrm = Normalisation(np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]), 1, 0, "paper-train")
    sup = load_config(base=experiment_defaults("train"))  # every differentiable field at its default
    # a differentiable field set for another method would change nothing: refused
    with pytest.raises(ConfigError, match="tracking_peak: read by method = 'differentiable' alone"):
        load_config(base=experiment_defaults("train"), overrides={"train": {"tracking_peak": 3.0}})
    diff = load_config(base=experiment_defaults("train"), overrides={"train": {"method": "differentiable"}})
    assert not set(DIFFERENTIABLE_FIELDS) & set(_fingerprint(sup, [0], nrm)["config"]["train"])
    # the fields added later are left out at their default, so the differentiable runs written before them resume
    from lstmac.config.training import LATER_DEFAULTS

    later = set(DIFFERENTIABLE_FIELDS) & set(LATER_DEFAULTS)
    assert later == {"truncate", "base_gradient"}
    assert set(DIFFERENTIABLE_FIELDS) - later <= set(_fingerprint(diff, [0], nrm)["config"]["train"])
    assert not later & set(_fingerprint(diff, [0], nrm)["config"]["train"])
    changed = load_config(
        base=experiment_defaults("train"),
        overrides={"train": {"method": "differentiable", "truncate": 1.0, "base_gradient": False}},
    )
    assert later <= set(_fingerprint(changed, [0], nrm)["config"]["train"])


#: base law -> (its component class, a value of its own given in the config)
BASE_LAWS = {
    "cl-mrac": ("ConcurrentLearningMRAC", ("gamma", 50.0)),
    "l1": ("L1Adaptive", ("omega", 35.0)),
    "mrac": ("MRAC", ("gamma", 40.0)),
}


@pytest.mark.slow
@pytest.mark.parametrize("method", ["differentiable", "recipe"])
@pytest.mark.parametrize(
    "base, network",
    [("cl-mrac", "lstm"), ("l1", "lstm"), ("mrac", "lstm"), ("cl-mrac", "gru"), ("l1", "gru"), ("mrac", "gru")],
)
def test_a_compensator_trains_over_another_base_law_and_runs_on_it(tmp_path, method, base, network, capsys):
    """Both methods over CL-MRAC, L1 and MRAC, with either network (the supervised target is
    -f_tilde of the law's own estimate): the model folder names its base, and the compensated loop
    runs with it and with the values it was trained over."""
    from lstmac.cli import main
    from lstmac.config import experiment_defaults, load_config
    from lstmac.paper.reproduce import quick_overrides
    from lstmac.store.model import load_model
    from lstmac.training.runs import experiment_for_training, run_training

    cls, (key, value) = BASE_LAWS[base]
    over = {
        "train": {
            **quick_overrides()["train"],
            "episodes": 2,
            "ramp_episodes": 1,
            "duration": 4.0,
            "hidden_size": 4,
            "base": base,
            "network": network,
            "method": method,
            "val_scales": [0.2],
        },
        "controller": {base: {key: value}},
    }
    cfg = load_config(base=experiment_defaults("train"), overrides=over)
    assert type(experiment_for_training(cfg).components[0]).__name__ == cls
    run = run_training(cfg, tmp_path / "m", progress=False)
    model = load_model(run.model_dirs[0])
    assert model.meta["training"]["base"] == base and model.meta["training"]["method"] == method
    assert model.meta["network"]["kind"] == network
    assert np.all(np.isfinite([r["loss"] for r in run.logs[0]]))
    out = tmp_path / "sim"
    capsys.readouterr()
    assert (
        main(
            [
                "simulate",
                "--controller",
                f"{base}+{network}",
                "--model",
                str(run.model_dirs[0]),
                "--duration",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert f"running {base} with the values" in capsys.readouterr().out  # the law it was trained over
    import tomllib

    assert tomllib.loads((out / "config.toml").read_text())["controller"][base][key] == value
    with pytest.raises(ConfigError, match="base law"):
        load_config(base=experiment_defaults("train"), overrides={"train": {"base": "lstm"}})


def test_train_over_another_law_takes_its_tuned_values_unless_the_config_gives_them(tmp_path, monkeypatch, capsys):
    import lstmac.cli as cli
    import lstmac.commands as commands
    from lstmac.experiments.tuned import tuned_tables

    seen = {}

    class Stop(BaseException):
        pass

    def fake(cfg, out, **kw):
        seen["cfg"] = cfg
        raise Stop

    monkeypatch.setattr(commands, "run_training", fake)
    with pytest.raises(Stop):
        cli.main(
            [
                "train",
                "--controller",
                "cl-mrac+gru",
                "--setting",
                "limits",
                "--method",
                "differentiable",
                "--out",
                str(tmp_path / "a"),
            ]
        )
    cfg = seen["cfg"]
    tuned = tuned_tables("b747", "limits")["cl-mrac"]["cl-mrac"]
    got = cfg.controller.component_config("cl-mrac")
    assert cfg.train.base == "cl-mrac" and cfg.train.network == "gru" and cfg.train.method == "differentiable"
    assert got.gamma == tuned["gamma"] and "tuned values" in capsys.readouterr().out
    own = tmp_path / "own.toml"
    own.write_text("[controller.cl-mrac]\ngamma = 7.0\n")
    with pytest.raises(Stop):
        cli.main(
            [
                "train",
                "--controller",
                "cl-mrac+lstm",
                "--setting",
                "limits",
                "--config",
                str(own),
                "--out",
                str(tmp_path / "b"),
            ]
        )
    assert seen["cfg"].controller.component_config("cl-mrac").gamma == 7.0
    assert cli.main(["train", "--controller", "lstm+cl-mrac", "--out", str(tmp_path / "c")]) == 2


def test_the_benchmark_runs_a_compensator_over_the_base_values_it_was_trained_with(tmp_path):
    """controller_config (the benchmark's rows) reads a model's base and values from its config.toml;
    a tuned table for the composite kind wins, and a model trained over the ANN changes nothing."""
    from lstmac.experiments.setup import controller_config
    from lstmac.store.io import write_toml
    from lstmac.store.model import trained_base

    folder = tmp_path / "run" / "model"
    folder.mkdir(parents=True)
    (folder / "model.json").write_text("{}")
    write_toml(folder / "config.toml", {"train": {"base": "cl-mrac"}, "controller": {"cl-mrac": {"gamma": 123.0}}})
    assert trained_base(tmp_path / "run") == ("cl-mrac", {"gamma": 123.0})
    cfg = controller_config("b747", "cl-mrac+lstm", "limits", models={"lstm": str(tmp_path / "run")})
    assert cfg.controller.component_config("cl-mrac").gamma == 123.0
    own = controller_config(
        "b747",
        "cl-mrac+lstm",
        "limits",
        models={"lstm": str(tmp_path / "run")},
        tuned={"cl-mrac+lstm": {"cl-mrac": {"gamma": 9.0}}},
    )
    assert own.controller.component_config("cl-mrac").gamma == 9.0
    write_toml(folder / "config.toml", {"train": {"base": "ann"}, "controller": {"ann": {"F": 77.0}}})
    assert trained_base(folder) is None
    plain = controller_config("b747", "ann+lstm", "limits", models={"lstm": str(folder)})
    assert plain.controller.component_config("ann").F != 77.0


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_episodes_rotate_over_generator_train_schedules_with_one_compiled_loop(b747_design):
    """[train] generator: episodes also run on the generator's train split (never its test split),
    each schedule through the one loop compiled for all of them; the default keeps f_train only."""
    from lstmac.core.generator import ScheduleGenerator

    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 6, "-0.1*exp(x1*x2)")], ("alpha", "q"), name="tiny")
    act = SaturatingActuator.from_limits(b747_design.plant.limits)
    hp = TrainHyperparams.defaults(**{**TINY, "generator": 2, "episodes": 3})
    tr = Trainer(b747_design, L.AdaptiveNN(b747_design), NORMALISATION, unc, hp, [0], actuator=act)
    gen = ScheduleGenerator(b747_design, tr.sim.reference, duration=6.0)
    names = [u.name for u in tr.train_uncertainties]
    assert names[0] == "tiny" and len(names) == 3
    assert all(n in {gen.schedule(i, seed=0, split="train").name for i in range(8)} for n in names[1:])
    assert tr.rotation == [(0, 1.0), (1, 1.0), (2, 1.0)]
    state = tr.train(progress=False)
    assert [r["schedule"] for r in state.log] == [0, 1, 2] and all(np.isfinite(r["loss"]) for r in state.log)
    # each episode's trajectory is that schedule's, as a rollout of it alone gives
    params = tr.init_params(0)
    key = jax.random.PRNGKey(3)
    one = tr.episode_trajectory(params, key, jnp.asarray(1.0), jnp.asarray(1.0), 2)
    alone = Trainer(
        b747_design,
        L.AdaptiveNN(b747_design),
        NORMALISATION,
        tr.train_uncertainties[2],
        TrainHyperparams.defaults(**{**TINY, "scales": [1.0]}),
        [0],
        actuator=act,
    )
    ref = alone.episode_trajectory(params, key, jnp.asarray(1.0), jnp.asarray(1.0))
    assert np.allclose(np.asarray(one["e"]), np.asarray(ref["e"]), rtol=0, atol=1e-12)
    assert Trainer(
        b747_design, L.AdaptiveNN(b747_design), NORMALISATION, unc, TrainHyperparams.defaults(**TINY), [0], actuator=act
    ).train_uncertainties == [unc]


def test_validation_also_runs_generator_train_schedules_after_the_training_ones(b747_design):
    """[train] val_generator: the validation set gains generator train-split schedules at their own
    scale, the next ones after the training episodes' on which the base law holds (never the same)."""
    from lstmac.core.generator import ScheduleGenerator

    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 6, "-0.1*exp(x1*x2)")], ("alpha", "q"), name="tiny")
    act = SaturatingActuator.from_limits(b747_design.plant.limits)
    hp = TrainHyperparams.defaults(**{**TINY, "generator": 2, "val_generator": 2})
    tr = Trainer(b747_design, L.AdaptiveNN(b747_design), NORMALISATION, unc, hp, [0], actuator=act)
    gen = ScheduleGenerator(b747_design, tr.sim.reference, duration=6.0)
    train_names = [u.name for u in tr.train_uncertainties[1:]]
    val_names = [u.name for u in tr.val_uncs]
    plain = Trainer(
        b747_design,
        L.AdaptiveNN(b747_design),
        NORMALISATION,
        unc,
        TrainHyperparams.defaults(**{**TINY, "generator": 2}),
        [0],
        actuator=act,
    )
    assert val_names[:-2] == [u.name for u in plain.val_uncs] and len(val_names) == len(plain.val_uncs) + 2
    split = {gen.schedule(i, seed=0, split="train").name: i for i in range(16)}
    assert all(n in split for n in val_names[-2:]) and not set(val_names[-2:]) & set(train_names)
    assert min(split[n] for n in val_names[-2:]) > max(split[n] for n in train_names)
    assert [u.name for u in plain.train_uncertainties] == [u.name for u in tr.train_uncertainties]  # unchanged
    assert np.isfinite(tr.validation_score(tr.init_params(0)))


@pytest.mark.slow  # two short trainings (about 40 s on 2 cores)
@pytest.mark.parametrize("method", ["recipe", "differentiable"])
def test_a_compensator_of_the_residual_trains_alone_over_the_baseline_and_runs(tmp_path, method):
    """``[controller.lstm] inputs`` with the residual and ``[train] base = "baseline"``: the normalisation
    covers every input, the model folder keeps them, and the compensator runs as the loop's only
    adaptive element, its recorded input the one it was trained on."""
    import lstmac as L
    from lstmac.config import experiment_defaults, load_config
    from lstmac.paper.reproduce import quick_overrides
    from lstmac.store.model import load_model
    from lstmac.training.runs import run_training

    over = {
        "train": {
            **quick_overrides()["train"],
            "episodes": 2,
            "ramp_episodes": 1,
            "duration": 4.0,
            "hidden_size": 4,
            "base": "baseline",
            "method": method,
            "val_scales": [0.2],
            "scales": [0.2],
        },
        "controller": {"lstm": {"inputs": ["residual", "error"], "position": "modelled"}},
    }
    cfg = load_config(base=experiment_defaults("train"), overrides=over)
    run = run_training(cfg, tmp_path / "m", progress=False)
    nrm = run.normalisation
    assert nrm.inputs == ("residual", "error") and len(nrm.x_min) == 1 + 3
    assert np.array_equal(nrm.x_min[1:], nrm.e_min) and nrm.x_max[0] > nrm.x_min[0]
    assert np.all(np.isfinite([r["loss"] for r in run.logs[0]]))
    design = L.ClosedLoopDesign.from_plant("b747")
    model = load_model(run.model_dirs[0], design=design, dt=0.01)
    comp = model.component
    assert comp.input_names == ("residual", "error") and comp.position == "modelled"
    assert model.meta["training"]["base"] == "baseline"
    recs, _ = L.Simulator(design, [comp]).rollout(L.get_uncertainty("paper-test"), duration=3.0, record=("u_lstm",))
    assert np.all(np.isfinite(recs["u_lstm"])) and np.max(np.abs(recs["u_lstm"])) > 0
