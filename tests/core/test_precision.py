"""The float32 network option (issue 11): the network's weights, state and internals in float32,
the plant, reference model, adaptive laws and ``u_lstm`` in float64, within 1 % of float64."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lstmac as L
from lstmac.config import resolve_config
from lstmac.controllers import BuildContext, Compensator, CompensatorConfig
from lstmac.controllers.lstm import LSTMCompensator, LSTMNet
from lstmac.controllers.networks import NETWORKS
from lstmac.store.model import load_model, save_model

E_MIN, E_MAX = np.array([-0.065, -0.186, -0.082]), np.array([0.071, 0.194, 0.083])  # as lstmac speed
METRICS = ("peak_e_q", "rms_e_q", "peak_e_alpha", "rms_e_alpha")
DURATION = 30.0


@pytest.fixture(scope="module")
def net128() -> LSTMNet:
    """The benchmark's 128-unit Glorot LSTM with its output layer doubled, so that it matters: in the
    loop its u_lstm is about 10 % of the ANN's u_ad (RMS) and it changes the ANN's peak e_q by 40 %
    and its RMS e_q by 95 % on paper-test 0-60 s (the plain Glorot network: 8 % and 22 %, u_lstm 4 % of u_ad)."""
    net = LSTMNet(3, 128, 1, key=jax.random.PRNGKey(0))
    return eqx.tree_at(lambda n: n.head.weight, net, 2.0 * net.head.weight)


@pytest.fixture(scope="module")
def paper_test_runs(b747_design, net128):
    """ANN only, ANN + LSTM in float64 and in float32 (internals recorded) on paper-test, 0-30 s (five
    switches of f; the horizon that the float32 network's rounding has to accumulate over)."""
    unc = L.get_uncertainty("paper-test")
    out = {"ann": L.Simulator(b747_design, [L.AdaptiveNN(b747_design)]).run(unc, duration=DURATION)}
    for precision in ("float64", "float32"):
        comp = LSTMCompensator(net128, E_MIN, E_MAX, record_internal=True, precision=precision)
        out[precision] = L.Simulator(b747_design, [L.AdaptiveNN(b747_design), comp]).run(unc, duration=DURATION)
    return out


def test_float32_loop_metrics_within_one_percent_of_float64(paper_test_runs):
    ann, m64, m32 = (paper_test_runs[k].metrics() for k in ("ann", "float64", "float32"))
    # the network matters: it changes the tracking error of the ANN alone by more than 1 %
    assert abs(m64["peak_e_q"] / ann["peak_e_q"] - 1) > 0.01
    assert abs(m64["rms_e_q"] / ann["rms_e_q"] - 1) > 0.01
    assert m64["rms_u_lstm"] > 0.05 * ann["rms_u_ad"]
    for key in (*METRICS, "rms_u_lstm", "rms_u"):
        assert m32[key] == pytest.approx(m64[key], rel=0.01), key
    # and so in every metrics window (the whole run and the per-switch peaks)
    assert len(m64["switches"]) >= 5 and len(m32["switches"]) == len(m64["switches"])
    for sw32, sw64 in zip(m32["switches"], m64["switches"]):
        assert sw32["peak_e_q"] == pytest.approx(sw64["peak_e_q"], rel=0.01)
    # not the float64 run again: the float32 network rounds differently
    assert not np.array_equal(
        paper_test_runs["float32"].signals["u_lstm"], paper_test_runs["float64"].signals["u_lstm"]
    )


def test_float32_network_inside_float64_loop_outside(paper_test_runs, net128):
    comp = LSTMCompensator(net128, E_MIN, E_MAX, record_internal=True, precision="float32")
    prepared = comp.prepare(10)
    assert prepared.net.cell.weight_hh.dtype == jnp.float32 and prepared.net.head.weight.dtype == jnp.float32
    assert prepared.proj0.dtype == jnp.float32 and prepared.w_delta.dtype == jnp.float32
    assert prepared.offset.dtype == jnp.float32
    assert comp.net.cell.weight_hh.dtype == jnp.float64  # the master weights are left alone
    _, init = comp.init(jax.random.PRNGKey(0))
    state, held, internals = init.net, init.held, init.internals
    assert all(s.dtype == jnp.float32 for s in state) and held.dtype == jnp.float64
    assert all(v.dtype == jnp.float32 for v in internals.values())
    sig = paper_test_runs["float32"].signals
    for name in ("lstm_c", "lstm_gates"):  # recorded in float64 rows, but float32 numbers
        assert np.array_equal(sig[name].astype(np.float32).astype(np.float64), sig[name])
        assert not np.array_equal(
            paper_test_runs["float64"].signals[name].astype(np.float32).astype(np.float64),
            paper_test_runs["float64"].signals[name],
        )
    # the loop's own signals are float64 numbers (u_lstm = k_lstm * a float32 output minus the offset, in float64)
    for name in ("x", "x_m", "e", "u_ad", "u_cmd"):
        assert not np.array_equal(sig[name].astype(np.float32).astype(np.float64), sig[name]), name
    assert (
        comp.summary()["precision"] == "float32"
        and LSTMCompensator(net128, E_MIN, E_MAX).summary()["precision"] == "float64"
    )


def _f64_ops(jaxpr, found):
    """Primitives that produce a float64 value anywhere in ``jaxpr`` (and its sub-jaxprs)."""
    for eqn in jaxpr.eqns:
        if any(getattr(v.aval, "dtype", None) == jnp.float64 for v in eqn.outvars):
            found.append(str(eqn.primitive))
        for param in eqn.params.values():
            for sub in param if isinstance(param, (tuple, list)) else [param]:
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    _f64_ops(inner, found)
    return found


@pytest.mark.parametrize("kind", ["lstm", "gru"])
def test_float32_networks_compute_in_float32(kind):
    net32 = jax.tree.map(
        lambda a: a.astype(jnp.float32) if eqx.is_inexact_array(a) else a,
        NETWORKS[kind].create(3, 8, 1, key=jax.random.PRNGKey(0)),
    )
    xs = jax.random.normal(jax.random.PRNGKey(1), (20, 3), dtype=jnp.float32)
    assert jax.tree.map(lambda a: a.dtype, net32.init_state()) in (jnp.float32, (jnp.float32, jnp.float32))
    assert net32.sequence(xs).dtype == jnp.float32

    def loss(net):
        return jnp.sum(net.sequence(xs) ** 2)

    assert _f64_ops(jax.make_jaxpr(jax.grad(loss))(net32).jaxpr, []) == []
    assert {leaf.dtype for leaf in jax.tree.leaves(jax.grad(loss)(net32))} == {jnp.dtype(jnp.float32)}
    if kind == "lstm":  # the recorded-internals path (training) too
        proj = xs @ net32.cell.weight_ih.T + net32.cell.bias
        gates, cs, state = [], [], net32.init_state()
        for p in proj:
            _, state, inner = net32.step_projected(p, state)
            gates.append(inner["lstm_gates"])
            cs.append(inner["lstm_c"])
        rec = {"lstm_gates": jnp.stack(gates), "lstm_c": jnp.stack(cs)}
        assert _f64_ops(jax.make_jaxpr(jax.grad(lambda n: jnp.sum(n.sequence(xs, rec) ** 2)))(net32).jaxpr, []) == []


def test_float32_compensator_step_is_float32_but_its_output_float64():
    comp = LSTMCompensator(
        LSTMNet(4, 8, 1, key=jax.random.PRNGKey(0)),
        E_MIN,
        E_MAX,
        rate_input=True,
        precision="float32",
        period=2,
        record_internal=True,
    )
    prepared = comp.prepare(10)
    _, disc = comp.init(jax.random.PRNGKey(0))
    z = jnp.zeros(3)
    ctx = L.controllers.Context(
        jnp.float64(0.0),
        z,
        z,
        z + 0.01,
        jnp.zeros(2),
        jnp.zeros(1),
        jnp.int32(0),
        jnp.zeros(1),
        jnp.zeros(1),
        jnp.ones(1),
        jnp.zeros(1),
        jnp.zeros(1),
    )
    jaxpr = jax.make_jaxpr(lambda d, c: prepared.sample(None, d, c))(disc, ctx).jaxpr
    cond = [eqn for eqn in jaxpr.eqns if str(eqn.primitive) == "cond"]
    assert len(cond) == 1
    # inside the sampling branch: only the cast of the raw error and flag, and of the output back
    update = max(cond[0].params["branches"], key=lambda b: len(b.jaxpr.eqns)).jaxpr
    ops = set(_f64_ops(update, []))
    assert "convert_element_type" in ops and ops <= {"concatenate", "convert_element_type"}
    state, held, inner = prepared.sample(None, disc, ctx)[:3]
    assert held.dtype == jnp.float64 and all(s.dtype == jnp.float32 for s in state)


def test_float32_u_lstm_exactly_zero_while_e_exactly_zero(b747_design):
    net = LSTMNet(3, 16, 1, key=jax.random.PRNGKey(2))
    comp = LSTMCompensator(net, E_MIN, E_MAX, precision="float32")
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design), comp])
    recs, _ = sim.rollout(L.Uncertainty.none(), duration=3.0, record=("u_lstm", "e"))
    exact = np.cumsum(np.any(recs["e"] != 0.0, axis=1)) == 0  # until the command step at 1 s
    assert exact.sum() >= 100 and np.all(recs["u_lstm"][exact] == 0.0)
    assert np.max(np.abs(recs["u_lstm"])) < 1e-6


def test_gradient_through_offline_outputs_float32_vs_float64(paper_test_runs, net128):
    """As training does it: the loop's recorded errors and internals, the loss on the held outputs."""
    grads = {}
    for precision in ("float64", "float32"):
        sig = paper_test_runs[precision].signals
        comp = LSTMCompensator(net128, E_MIN, E_MAX, precision=precision)
        e = jnp.asarray(sig["e"])
        rec = {name: jnp.asarray(sig[name]) for name in ("lstm_gates", "lstm_c")}
        out = comp.offline_outputs(net128, e, None, rec)
        assert out.dtype == jnp.float64
        assert np.max(np.abs(np.asarray(out) - sig["u_lstm"])) < 1e-5 * max(1.0, np.max(np.abs(sig["u_lstm"])))

        def loss(params, comp=comp, e=e, rec=rec):
            return jnp.mean((comp.offline_outputs(params, e, None, rec) + e[:, 1:2]) ** 2)

        grads[precision] = jax.grad(loss)(net128)
        # and from scratch (no record): the same gradient
        g_fresh = jax.grad(lambda p, comp=comp, e=e: jnp.mean((comp.offline_outputs(p, e) + e[:, 1:2]) ** 2))(net128)
        flat, fresh = (np.concatenate([np.ravel(x) for x in jax.tree.leaves(g)]) for g in (grads[precision], g_fresh))
        assert np.linalg.norm(flat - fresh) <= 1e-3 * np.linalg.norm(fresh)
    g32, g64 = (jax.tree.leaves(grads[p]) for p in ("float32", "float64"))
    assert all(g.dtype == jnp.float64 and np.all(np.isfinite(g)) for g in g32)
    a, b = np.concatenate([np.ravel(g) for g in g32]), np.concatenate([np.ravel(g) for g in g64])
    assert np.linalg.norm(b) > 0 and np.linalg.norm(a - b) <= 1e-3 * np.linalg.norm(b)
    # zero_response too: float64 out, within float32 rounding of the float64 one
    z32 = LSTMCompensator(net128, E_MIN, E_MAX, precision="float32").zero_response(net128)
    z64 = LSTMCompensator(net128, E_MIN, E_MAX).zero_response(net128)
    assert z32.dtype == jnp.float64 and np.allclose(z32, z64, rtol=1e-4, atol=1e-6)


def test_model_folder_keeps_precision_and_old_folders_load_as_float64(tmp_path, b747_design):
    comp = LSTMCompensator(LSTMNet(3, 8, 1, key=jax.random.PRNGKey(0)), -np.ones(3), np.ones(3), precision="float32")
    path = save_model(
        tmp_path / "model",
        comp,
        design=b747_design,
        dt=0.01,
        seed=4,
        normalisation={"e_min": [-1, -1, -1], "e_max": [1, 1, 1]},
    )
    meta = json.loads((path / "model.json").read_text())
    assert meta["precision"] == "float32"
    loaded = load_model(path, design=b747_design, dt=0.01).component
    assert loaded.precision == "float32" and loaded.net.cell.weight_hh.dtype == jnp.float64
    assert np.array_equal(np.asarray(loaded.net.cell.weight_hh), np.asarray(comp.net.cell.weight_hh))
    # [controller.lstm] precision overrides the folder's own; None keeps it
    build = BuildContext(b747_design, 0.01, load_model=lambda p: load_model(p).component)
    assert Compensator.from_config(CompensatorConfig(model=str(path)), build).precision == "float32"
    assert (
        Compensator.from_config(CompensatorConfig(model=str(path), precision="float64"), build).precision == "float64"
    )
    # a folder written before the option: float64
    del meta["precision"]
    (path / "model.json").write_text(json.dumps(meta))
    assert load_model(path).component.precision == "float64"
    (path / "model.json").write_text(json.dumps({**meta, "precision": "float16"}))
    with pytest.raises(L.CheckpointError, match="precision"):
        load_model(path)


def test_bad_precision_is_a_config_error():
    net = LSTMNet(3, 4, 1, key=jax.random.PRNGKey(0))
    with pytest.raises(L.ConfigError, match=r"precision must be one of \['float64', 'float32'\], got 'float16'"):
        LSTMCompensator(net, -np.ones(3), np.ones(3), precision="float16")
    comp = LSTMCompensator(net, -np.ones(3), np.ones(3))
    with pytest.raises(L.ConfigError, match="precision must be one of"):
        comp.with_precision("half")
    assert comp.with_precision("float64") is comp and comp.with_precision("float32").precision == "float32"
    assert comp.precision == "float64"
    with pytest.raises(RuntimeError, match="not prepared"):
        comp.with_precision("float32").prepare(10).with_precision("float64")
    cfg = resolve_config({"controller": {"kind": "ann+lstm", "lstm": {"precision": "float32"}}})
    assert cfg.controller.component_config("lstm").precision == "float32"
    with pytest.raises(L.ConfigError, match="precision"):
        resolve_config({"controller": {"kind": "ann+lstm", "lstm": {"precision": "float16"}}})


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_float32_training_result_within_one_percent_of_float64(b747_design):
    """A short training in float32 (network forward, loss and BPTT) ends within 1 % of float64: the
    losses of every episode, the validation scores and the kept model's score; the weights stay float64."""
    from lstmac.training import TrainHyperparams
    from lstmac.training.trainer import Trainer

    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 10, "-0.5*exp(x1*x2)")], ("alpha", "q"), name="short")
    states = {}
    for precision in ("float64", "float32"):
        settings = TrainHyperparams.defaults(
            episodes=6,
            ramp_episodes=2,
            duration=10.0,
            hidden_size=32,
            val_every=2,
            val_scales=(0.5,),
            val_random=1,
            checkpoint_every=6,
            offset_samples=100,
            precision=precision,
        )
        trainer = Trainer(b747_design, L.AdaptiveNN(b747_design), (E_MIN, E_MAX), unc, settings, [0])
        states[precision] = trainer.train(progress=False)
        assert trainer.component(states[precision].best_params[0]).precision == precision
    s64, s32 = states["float64"], states["float32"]
    assert all(leaf.dtype == jnp.float64 for leaf in jax.tree.leaves(s32.best_params[0]))
    losses = [(r64["loss"], r32["loss"]) for r64, r32 in zip(s64.log, s32.log, strict=True)]
    assert losses[-1][0] < losses[0][0]  # it trains
    for l64, l32 in losses:
        assert l32 == pytest.approx(l64, rel=0.01)
    for r64, r32 in zip(s64.log, s32.log):
        if not np.isnan(r64["val_score"]):
            assert r32["val_score"] == pytest.approx(r64["val_score"], rel=0.01)
    assert s32.best_score[0] == pytest.approx(s64.best_score[0], rel=0.01)
    assert s32.best_episode[0] == s64.best_episode[0]
