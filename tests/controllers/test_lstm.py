"""The LSTM compensator: equations, in-loop vs offline consistency, zero offset, export, normalisation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lstmac as L
from lstmac.controllers.lstm import LSTMCompensator, LSTMNet, numpy_lstm_reference, to_torch_state_dict
from lstmac.training.normalisation import Normalisation, normalisation_constants


def test_equations_match_numpy_reference_of_eqs_22_28():
    net = LSTMNet(4, 16, 2, key=jax.random.PRNGKey(0))
    xs = jax.random.normal(jax.random.PRNGKey(1), (40, 4))
    ours = np.asarray(net.sequence(xs))
    ref = numpy_lstm_reference(to_torch_state_dict(net), np.asarray(xs))
    assert np.allclose(ours, ref, rtol=1e-12, atol=1e-14)
    # one step at a time gives the same
    h = c = jnp.zeros(16)
    steps = []
    for x in xs:
        u, (h, c) = net.step(x, (h, c))
        steps.append(u)
    assert np.allclose(np.stack(steps), ref, rtol=1e-12, atol=1e-14)


def test_torch_state_dict_layout():
    net = LSTMNet(3, 8, 1, key=jax.random.PRNGKey(0))
    sd = to_torch_state_dict(net)
    assert {k: v.shape for k, v in sd.items()} == {
        "lstm.weight_ih_l0": (32, 3),
        "lstm.weight_hh_l0": (32, 8),
        "lstm.bias_ih_l0": (32,),
        "lstm.bias_hh_l0": (32,),
        "fc.weight": (1, 8),
        "fc.bias": (1,),
    }
    # the values, not only the types: torch's two biases add up to equinox's one
    cell = net.cell
    assert np.array_equal(sd["lstm.weight_ih_l0"], np.asarray(cell.weight_ih))
    assert np.array_equal(sd["lstm.weight_hh_l0"], np.asarray(cell.weight_hh))
    assert np.array_equal(sd["lstm.bias_ih_l0"] + sd["lstm.bias_hh_l0"], np.asarray(cell.bias))
    assert np.array_equal(sd["fc.weight"], np.asarray(net.head.weight))
    assert np.array_equal(sd["fc.bias"], np.asarray(net.head.bias))
    torch = pytest.importorskip("torch")
    lstm = torch.nn.LSTM(3, 8, batch_first=True).double()
    fc = torch.nn.Linear(8, 1).double()
    lstm.load_state_dict({k[5:]: torch.tensor(v) for k, v in sd.items() if k.startswith("lstm.")})
    fc.load_state_dict({k[3:]: torch.tensor(v) for k, v in sd.items() if k.startswith("fc.")})
    xs = np.random.default_rng(0).normal(size=(1, 20, 3))
    out = fc(lstm(torch.from_numpy(xs))[0]).detach().numpy()[0]
    assert np.allclose(out, np.asarray(net.sequence(jnp.asarray(xs[0]))), atol=1e-12)


def test_glorot_initialisation_and_forget_bias():
    net = LSTMNet(3, 128, 1, key=jax.random.PRNGKey(0))
    lim_ih = np.sqrt(6.0 / (3 + 512))
    W = np.asarray(net.cell.weight_ih)
    assert np.abs(W).max() <= lim_ih and np.abs(W).max() > 0.9 * lim_ih
    b = np.asarray(net.cell.bias)
    assert np.all(b[128:256] == 1.0) and np.all(b[:128] == 0) and np.all(b[256:] == 0)
    assert net.output_bound() == pytest.approx(np.linalg.norm(np.asarray(net.head.weight)) * np.sqrt(128))


@pytest.fixture(scope="module")
def loop_setup(b747_design):
    net = LSTMNet(3, 16, 1, key=jax.random.PRNGKey(2))
    e_min, e_max = np.array([-0.05, -0.2, -0.08]), np.array([0.07, 0.19, 0.08])
    return net, e_min, e_max


@pytest.mark.parametrize("period", [1, 3])
def test_in_loop_outputs_equal_offline_outputs(b747_design, short_schedule, loop_setup, period):
    net, e_min, e_max = loop_setup
    comp = LSTMCompensator(net, e_min, e_max, k_lstm=0.7, period=period)
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design), comp])
    recs, _ = sim.rollout(short_schedule, duration=6.0, record=("e", "u_lstm", "rate_sat"))
    e_s = recs["e"][::period]
    prev = np.concatenate([np.zeros((1, 1)), recs["rate_sat"][:-1]])[::period]
    off = np.asarray(comp.offline_outputs(net, jnp.asarray(e_s), jnp.asarray(prev)))
    held = np.repeat(off, period, axis=0)[: recs["u_lstm"].shape[0]]
    assert np.max(np.abs(0.7 * held - recs["u_lstm"])) < 1e-12
    assert np.max(np.abs(recs["u_lstm"])) > 0


def test_zero_offset_removes_the_start_up_kick(b747_design, loop_setup):
    net, e_min, e_max = loop_setup
    none = L.Uncertainty.none()
    with_offset = L.Simulator(b747_design, [L.AdaptiveNN(b747_design), LSTMCompensator(net, e_min, e_max)])
    recs, _ = with_offset.rollout(none, duration=3.0, record=("u_lstm", "e"))
    # e is exactly 0 until the command step at 1 s, then ~1e-17 (rounding of the two models)
    exact = np.cumsum(np.any(recs["e"] != 0.0, axis=1)) == 0
    assert exact.sum() >= 100 and np.all(recs["u_lstm"][exact] == 0.0)
    assert np.max(np.abs(recs["e"])) < 1e-12 and np.max(np.abs(recs["u_lstm"])) < 1e-12
    plain = L.Simulator(b747_design, [L.AdaptiveNN(b747_design), LSTMCompensator(net, e_min, e_max, zero_offset=False)])
    recs, _ = plain.rollout(none, duration=3.0, record=("u_lstm", "e"))
    assert abs(recs["u_lstm"][0, 0]) > 1e-4 and np.max(np.abs(recs["e"])) > 1e-5  # the kick


def test_rate_flag_input(b747_design, short_schedule):
    net = LSTMNet(4, 8, 1, key=jax.random.PRNGKey(0))
    comp = LSTMCompensator(net, -np.ones(3), np.ones(3), rate_input=True)
    x = comp.inputs(jnp.zeros(3), jnp.asarray([1.0]))
    assert np.allclose(np.asarray(x), [0.5, 0.5, 0.5, 0.1])
    with pytest.raises(L.ConfigError, match="has 4 inputs but needs 3"):
        LSTMCompensator(net, -np.ones(3), np.ones(3), rate_input=False)


def test_zero_normalisation_range_is_an_error(b747_design):
    with pytest.raises(L.ConfigError, match="zero or invalid for error component"):
        LSTMCompensator(LSTMNet(3, 4, 1, key=jax.random.PRNGKey(0)), np.zeros(3), np.array([1.0, 0.0, 1.0]))
    # no uncertainty and no command: the error stays exactly zero
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], reference=L.Step(0.0, 1.0))
    with pytest.raises(L.ConfigError, match="normalisation range"):
        normalisation_constants(sim, L.Uncertainty.none(), runs=4, duration=2.0)


def test_normalisation_constants_cover_the_batch(b747_design, short_schedule):
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)])
    nrm = normalisation_constants(sim, short_schedule, runs=6, duration=8.0, seed=3)
    rng = np.random.default_rng(3)
    k_f = rng.uniform(0, 1, 6)
    seeds = rng.integers(0, 2**31 - 1, 6)
    recs, _ = sim.rollout([short_schedule.with_scale(k) for k in k_f], duration=8.0, seeds=list(seeds), record=("e",))
    assert np.allclose(nrm.e_min, recs["e"].min(axis=(0, 1))) and np.allclose(nrm.e_max, recs["e"].max(axis=(0, 1)))
    again = Normalisation.from_dict(nrm.to_dict())
    assert np.array_equal(again.e_min, nrm.e_min) and np.array_equal(again.e_max, nrm.e_max)
