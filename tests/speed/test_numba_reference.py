"""The Numba-compiled reference loops of ``lstmac speed`` equal the NumPy reference (and so the simulator)."""

from __future__ import annotations

import numpy as np
import pytest

numba = pytest.importorskip("numba")

import lstmac as L  # noqa: E402
from lstmac.core.uncertainty import PAPER_TEST  # noqa: E402
from lstmac.speed import _numba_loop as nr  # noqa: E402
from lstmac.speed._numpy_loop import numpy_ann_rollout  # noqa: E402


def _v0(design, seed):
    import jax

    sim = L.Simulator(design, [L.AdaptiveNN(design)])
    return np.asarray(sim.init_states(jax.random.PRNGKey(seed))[0][0][1])


def _small_lstm(hidden=128):
    import jax

    from lstmac.controllers import LSTMNet
    from lstmac.controllers.networks import to_torch_state_dict

    e_min, e_max = np.array([-0.065, -0.186, -0.082]), np.array([0.071, 0.194, 0.083])
    net = LSTMNet(3, hidden, 1, key=jax.random.PRNGKey(0))
    return {**to_torch_state_dict(net), "e_min": e_min, "e_max": e_max}


def test_paper_test_expressions_are_the_preset():
    assert nr.PAPER_TEST_SOURCES == tuple(p[2] for p in PAPER_TEST)
    assert len(PAPER_TEST) == 15
    f = nr.kernels().paper_test_f
    unc = L.get_uncertainty("paper-test")
    rng = np.random.default_rng(1)
    pts = np.concatenate(
        [rng.uniform([-0.5, -1.0], [0.5, 1.0], (200, 2)), [[0.3, -0.7], [-0.4, 0.6], [0.2, 0.0], [0.0, -0.3]]]
    )  # signs of x2^3, |x2|^x1
    for i, (start, end, src) in enumerate(PAPER_TEST):
        got = np.array([f(i, a, q) for a, q in pts])
        fn = unc.segments[i].fn
        assert fn.sources == (src,)
        want = fn.numpy(pts, 0.0)[:, 0]  # the expression itself, vectorised
        assert np.allclose(got, want, rtol=1e-14, atol=1e-300), src
        t = 0.5 * (start + end)
        for a, q in pts[::25]:  # Uncertainty.__call__ at a time in the segment
            assert f(i, a, q) == pytest.approx(float(unc(np.array([a, q]), t)[0]), rel=1e-14, abs=1e-300), src
    # the segment index from the starts, at the step midpoints around every switch
    seg = nr.kernels().segment
    for t in np.arange(0.0, 112.0, 0.01):
        assert seg(t + 0.005, unc.starts) == unc.segment_index(t + 0.005)


def test_numba_ann_loop_equals_numpy_reference(b747_design):
    V0 = _v0(b747_design, 5)
    unc = L.get_uncertainty("paper-test")
    for scale, steps in ((1.0, 300), (3.0, 1300)):  # the second crosses the switches at 2, 8 and 12 s
        got = nr.numba_ann_rollout(b747_design, V0, n_steps=steps, uncertainty=unc.with_scale(scale))
        ref = numpy_ann_rollout(b747_design, unc.with_scale(scale), V0, n_steps=steps)
        assert got["e"].shape == (steps + 1, 3)
        assert np.max(np.abs(got["e"] - ref["e"][0])) < 1e-10
        assert np.max(np.abs(got["e"])) > 1e-3  # the loop moved
    base = nr.numba_ann_rollout(b747_design, V0, n_steps=300, use_ann=False)
    ref = numpy_ann_rollout(b747_design, unc, V0, n_steps=300, use_ann=False)
    assert np.max(np.abs(base["e"] - ref["e"][0])) < 1e-10


def test_numba_ann_loop_equals_simulator(b747_design):
    """Directly against the JAX simulator (the NumPy reference is checked against it in test_simulator)."""
    import jax

    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)])
    unc = L.get_uncertainty("paper-test").with_scale(2.0)
    recs, _ = sim.rollout(unc, duration=3.0, seeds=[5], record=("e",))
    V0 = np.asarray(sim.init_states(jax.random.PRNGKey(5))[0][0][1])
    got = nr.numba_ann_rollout(b747_design, V0, n_steps=300, uncertainty=unc)
    assert np.max(np.abs(got["e"] - recs["e"])) < 1e-10


def test_numba_lstm_loop_equals_numpy_reference(b747_design):
    V0 = _v0(b747_design, 0)
    sd = _small_lstm()
    unc = L.get_uncertainty("paper-test")
    steps = 1200  # past the 1000 offset samples and the 2 s, 8 s switches
    got = nr.numba_ann_rollout(b747_design, V0, n_steps=steps, lstm=sd)
    ref = numpy_ann_rollout(b747_design, unc, V0, n_steps=steps, lstm=sd)
    assert np.max(np.abs(got["e"] - ref["e"][0])) < 1e-10
    ann = nr.numba_ann_rollout(b747_design, V0, n_steps=steps)
    assert np.max(np.abs(got["e"] - ann["e"])) > 1e-4  # the LSTM acted
    assert not np.any(got["e"][:101])  # e = 0 before the command: the offset is exact


def test_matvec_kernel_and_stream_timing():
    rng = np.random.default_rng(0)
    W = rng.standard_normal((512, 131))  # 131: the remainder columns too
    v = rng.standard_normal(131)
    z = np.zeros(512)
    nr.kernels().matvec_repeat(np.ascontiguousarray(W.T), v, z, 2)
    assert np.allclose(z, 2 * (W @ v), rtol=1e-12, atol=1e-12)
    t = nr.matvec_stream_us(W[:, :128], reps=20, repeats=2)
    assert t["numba_us"] > 0 and t["numpy_us"] > 0


def test_compiled_reference_refuses_other_schedules(b747_design):
    V0 = _v0(b747_design, 0)
    with pytest.raises(ValueError, match="paper-test"):
        nr.numba_ann_rollout(b747_design, V0, n_steps=10, uncertainty=L.get_uncertainty("paper-train"))


def test_speed_records_without_numba(monkeypatch):
    """Without numba the bench leaves the compiled records out and says so; nothing fails."""
    from lstmac import speed as bench

    monkeypatch.setattr(bench, "numba_available", lambda: False)
    monkeypatch.setattr(nr, "numba_available", lambda: False)  # the weight-stream timing asks it there
    rec = bench._weight_stream_record(np.random.default_rng(0).standard_normal((512, 128)))
    assert rec["method"] == "numpy" and rec["numba_us"] is None and "numba is not installed" in rec["note"]
    assert rec["value"] == rec["numpy_us"] > 0 and rec["bytes"] == 512 * 128 * 8
    assert bench._compiled_fields(2.0, None)["compiled_ratio"] is None
    assert bench._numba_record("rollout_ann_numba_us_per_step", None, 100.0) == []
    ok = bench._numba_record("rollout_ann_numba_us_per_step", 0.5, 100.0)[0]
    assert ok["numpy_ratio"] == 200.0 and bench._compiled_fields(2.0, 0.5)["compiled_ratio"] == 4.0


def test_speed_selection_full_and_on_request(monkeypatch):
    """Plain ``lstmac speed`` skips the full reproductions, ``--full`` runs them, and the
    600-episode reference reproduction runs only when named."""
    from lstmac import speed as bench

    ran: list[str] = []
    fake = {name: (lambda name=name: ran.append(name) or [{"name": name}]) for name in bench.BENCHMARKS}
    monkeypatch.setattr(bench, "BENCHMARKS", fake)
    quick = {r["name"] for r in bench.run_speed_benchmarks()}
    full = {r["name"] for r in bench.run_speed_benchmarks(full=True)}
    named = {r["name"] for r in bench.run_speed_benchmarks(["reproduce_reference"])}
    assert quick == set(fake) - bench.FULL_ONLY - bench.ON_REQUEST
    assert full == set(fake) - bench.ON_REQUEST and "reproduce" in full
    assert named == {"reproduce_reference"}
