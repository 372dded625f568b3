import numpy as np
import pytest
import scipy.linalg as sla

import lstmac as L
from lstmac.speed._numpy_loop import numpy_ann_rollout


def exact_linear(design, x0, amplitude, t_step, dt, n_steps, A_cl=None):
    """Exact samples of x' = A_cl x + B_m r with a step r, by the matrix exponential."""
    A_cl = design.A_m if A_cl is None else A_cl
    n = A_cl.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A_cl
    M[:n, n] = design.B_m[:, 0]
    E = sla.expm(M * dt)
    Phi, Gam = E[:n, :n], E[:n, n]
    xs = np.empty((n_steps + 1, n))
    x = np.asarray(x0, float)
    for k in range(n_steps + 1):
        xs[k] = x
        r = amplitude if (k + 0.5) * dt >= t_step else 0.0
        x = Phi @ x + Gam * r
    return xs


def test_baseline_without_uncertainty_equals_exact_solution(b747_design):
    sim = L.Simulator(b747_design, [])
    recs, _ = sim.rollout(L.Uncertainty.none(), duration=20.0, record=("x", "x_m", "u", "t"))
    exact = exact_linear(b747_design, np.zeros(3), 0.1, 1.0, 0.01, 2000)
    assert np.max(np.abs(recs["x"] - exact)) < 1e-8
    assert np.max(np.abs(recs["x_m"] - exact)) < 1e-8
    assert np.allclose(recs["u"][:, 0], -(exact @ b747_design.K.T)[:, 0], atol=1e-8)


def test_baseline_matches_python_control_forced_response(b747_design):
    control = pytest.importorskip("control")
    d = b747_design
    sim = L.Simulator(d, [], reference=L.CustomReference("0.1*sin(0.7*t)"))
    recs, _ = sim.rollout(L.Uncertainty.none(), duration=10.0, record=("x", "t"))
    sys = control.ss(d.A_m, d.B_m, np.eye(3), np.zeros((3, 1)))
    t = recs["t"]
    resp = control.forced_response(sys, T=t, U=0.1 * np.sin(0.7 * t))
    # forced_response interpolates the input linearly between samples: agreement to its O(dt^2) error
    assert np.max(np.abs(resp.outputs.T - recs["x"])) < 1e-6


def test_rk4_converges_at_fourth_order(b747_design, short_schedule):
    # A smooth single-segment problem: ANN + step command + f = 0.5*x2 + 2*x1*x2 all the time.
    unc = L.Uncertainty.from_expressions([(0, 8, "0.5*x2 + 2*x1*x2 - 0.3*sin(x1)")], ("alpha", "q"))
    finals = {}
    for dt in (0.04, 0.02, 0.01, 0.0025):
        sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], dt=dt)
        recs, _ = sim.rollout(unc, duration=8.0, record=("e", "t"))
        finals[dt] = recs["e"][-1]
    ref = finals[0.0025]
    errs = [np.linalg.norm(finals[dt] - ref) for dt in (0.04, 0.02, 0.01)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7), orders
    # Euler is first order on the same problem
    eul = {}
    for dt in (0.01, 0.005):
        sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], dt=dt, solver=L.Euler())
        recs, _ = sim.rollout(unc, duration=8.0, record=("e",))
        eul[dt] = recs["e"][-1]
    e1, e2 = np.linalg.norm(eul[0.01] - ref), np.linalg.norm(eul[0.005] - ref)
    assert 0.8 < np.log2(e1 / e2) < 1.4


def test_simulator_equals_numpy_reference(b747_design, short_schedule):
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)])
    key_seed = 5
    recs, _ = sim.rollout(short_schedule.with_scale(2.0), duration=8.0, seeds=[key_seed], record=("e",))
    import jax

    V0 = np.asarray(sim.init_states(jax.random.PRNGKey(key_seed))[0][0][1])
    ref = numpy_ann_rollout(b747_design, short_schedule.with_scale(2.0), V0, n_steps=800)
    assert np.max(np.abs(ref["e"][0] - recs["e"])) < 1e-12
    assert np.max(np.abs(recs["e"])) > 1e-3  # the uncertainty did act


def test_batched_runs_equal_single_runs(b747_design, short_schedule):
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)])
    other = L.Uncertainty.from_expressions([(0, 1, "0"), (1, 5, "0.2*cos(x1)"), (5, 8, "x2")], ("alpha", "q"))
    runs = [short_schedule.with_scale(0.5), short_schedule.with_scale(2.0), other.with_scale(1.5)]
    seeds = [1, 2, 3]
    batch, ext = sim.rollout(runs, duration=8.0, seeds=seeds, record=("e", "u", "segment"), extrema=("e",))
    assert batch["e"].shape == (3, 801, 3)
    for i, (unc, seed) in enumerate(zip(runs, seeds)):
        single, ext1 = sim.rollout(unc, duration=8.0, seeds=[seed], record=("e", "u", "segment"), extrema=("e",))
        assert np.max(np.abs(batch["e"][i] - single["e"])) < 1e-13
        assert np.array_equal(batch["segment"][i], single["segment"])
        assert np.allclose(ext["e_min"][i], single["e"].min(axis=0)) and np.allclose(
            ext1["e_max"], single["e"].max(axis=0)
        )
    # same schedule, different scales and seeds: the fast (unbatched switch) path
    same, _ = sim.rollout(runs[:2], duration=8.0, seeds=seeds[:2], record=("e",))
    assert np.max(np.abs(same["e"] - batch["e"][:2])) < 1e-13


def test_nan_uncertainty_gives_clear_error(b747_design):
    unc = L.Uncertainty.from_expressions([(0, 3, "0"), (3, 6, "log(x1 - 10)")], ("alpha", "q"), name="bad")
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)])
    with pytest.raises(L.SimulationDiverged) as info:
        sim.rollout(unc, duration=6.0)
    err = info.value
    assert err.time == pytest.approx(3.0) and err.segment == 1
    assert "t = 3.0000 s" in str(err) and "segment 1 [3, 6)" in str(err) and "log(x1 - 10)" in str(err)


def test_batched_divergence_names_the_run(b747_design):
    unc = L.Uncertainty.from_expressions([(0, 1, "0"), (1, 4, "exp(300*x2)")], ("alpha", "q"))
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)])
    with pytest.raises(L.SimulationDiverged, match="run 1 of the batch") as info:
        sim.rollout([unc.with_scale(0.0), unc.with_scale(1.0)], duration=4.0)
    assert info.value.run == 1 and info.value.segment == 1 and 1.0 <= info.value.time < 4.0


def test_paper_test_runs_as_written_to_110s(b747_design):
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)])
    res = sim.run(L.get_uncertainty("paper-test"), duration=110.0, seed=0)
    assert np.all(np.isfinite(res["x"])) and res.t[-1] == pytest.approx(110.0)
    m = res.metrics()
    w60 = m["windows"]["0-60"]
    # the paper's Fig. 8 level (ANN only, scale 1): peaks about 1.2 deg/s and 0.4 deg
    assert 0.8 < w60["peak_e_q_deg"] < 1.6 and 0.25 < w60["peak_e_alpha_deg"] < 0.6
    assert [sw["t"] for sw in w60["switches"]][:5] == [2.0, 8.0, 12.0, 20.0, 28.0]


def test_saturating_actuator_limits_and_flags(b747_design, short_schedule):
    lim = L.b747().limits
    sat = L.SaturatingActuator.from_limits(lim)
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], actuator=sat)
    recs, _ = sim.rollout(short_schedule.with_scale(0.6), duration=8.0, record=("u", "u_cmd", "rate_sat", "mag_sat"))
    u, cmd = recs["u"][:, 0], recs["u_cmd"][:, 0]
    assert u.max() <= lim.u_max[0] + 1e-12 and u.min() >= lim.u_min[0] - 1e-12
    assert np.max(np.abs(np.diff(u))) <= lim.rate_max[0] * 0.01 + 1e-12
    rate = recs["rate_sat"][:, 0]
    assert np.any(rate != 0) and set(np.unique(rate)) <= {-1.0, 0.0, 1.0}
    assert np.any(recs["mag_sat"][:, 0] != 0)
    # where the rate limit is not hit and the magnitude is inside the limits, applied = commanded
    free = (rate == 0) & (recs["mag_sat"][:, 0] == 0)
    assert np.allclose(u[free], cmd[free])
    # the sign of the flag is the sign of the commanded jump
    prev = np.concatenate([[0.0], u[:-1]])
    hit = rate != 0
    assert np.all(np.sign(cmd[hit] - prev[hit]) == rate[hit])


def test_infinite_limits_equal_ideal_actuator(b747_design, short_schedule):
    ideal = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)])
    inf = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], actuator=L.SaturatingActuator(None, None, None))
    a, _ = ideal.rollout(short_schedule, duration=8.0, record=("e", "u"))
    b, _ = inf.rollout(short_schedule, duration=8.0, record=("e", "u"))
    assert np.array_equal(a["e"], b["e"]) and np.array_equal(a["u"], b["u"])


def test_remark1_folded_linear_term_equals_true_plant(b747_design):
    plant = L.b747()
    K_u = np.array([[0.3, 0.2]])
    A_u = plant.A_p + plant.B_p @ K_u
    unc = L.Uncertainty.none().plus_linear(L.matching_gain(plant, A_u))
    recs, _ = L.Simulator(b747_design, []).rollout(unc, duration=10.0, record=("x",))
    # the true closed loop with the baseline: augmented A with A_u, minus B K
    A_true = b747_design.A.copy()
    A_true[:2, :2] = A_u
    exact = exact_linear(b747_design, np.zeros(3), 0.1, 1.0, 0.01, 1000, A_cl=A_true - b747_design.B @ b747_design.K)
    assert np.max(np.abs(recs["x"] - exact)) < 1e-8
    # and the ANN reduces the tracking error the unknown A_u causes
    base = L.Simulator(b747_design, []).run(unc, duration=30.0).metrics()
    ann = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)]).run(unc, duration=30.0).metrics()
    assert ann["rms_e_q"] < 0.5 * base["rms_e_q"]


def test_baseline_alone_is_worse_than_ann(b747_design, short_schedule):
    unc = short_schedule.with_scale(1.0)
    base = L.Simulator(b747_design, []).run(unc, duration=8.0).metrics()
    ann = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)]).run(unc, duration=8.0).metrics()
    assert ann["rms_e_q"] < base["rms_e_q"] and ann["rms_e_alpha"] < base["rms_e_alpha"]


def test_duration_must_be_whole_steps(b747_design):
    with pytest.raises(L.ConfigError, match="whole number of steps"):
        L.Simulator(b747_design, []).rollout(L.Uncertainty.none(), duration=1.005)
