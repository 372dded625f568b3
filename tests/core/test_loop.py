"""The closed loop's contract: the robustifying term v reaches the plant, the rate flag means the
rate clip binds, the oracle cancels f exactly, and the public loop is jittable, batched and
differentiable."""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lstmac as L


def test_robustifying_term_reaches_the_plant(b747_design, short_schedule):
    """Bug 1: u_cmd = u_bl + u_ad + v (eq 13), so k_z > 0 changes the trajectory."""
    off = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)]).run(short_schedule, duration=8.0)
    on = L.Simulator(b747_design, [L.AdaptiveNN(b747_design, k_z=5.0)]).run(short_schedule, duration=8.0)
    assert np.max(np.abs(on["v"])) > 1e-3
    assert np.allclose(on["u_cmd"], on["u_bl"] + on["u_ad"] + on["v"], rtol=0, atol=1e-15)
    assert np.max(np.abs(on["e"] - off["e"])) > 1e-4
    assert on.roles == {"u_ad": L.Role.CONTROL, "v": L.Role.CONTROL, "f_hat_ann": L.Role.ESTIMATE}
    assert np.array_equal(on["f_hat"], on["f_hat_ann"])  # the loop's f_hat is the sum of the estimates


def test_rate_flag_is_not_raised_while_held_at_a_magnitude_limit():
    """Bug 2: at u_max with the command beyond it, the input is magnitude- not rate-saturated."""
    act = L.SaturatingActuator(u_min=-1.0, u_max=1.0, rate_max=10.0)
    dt = 0.01
    applied, rate, mag = act.sample(jnp.array([5.0]), jnp.array([1.0]), dt)  # pinned at +1
    assert float(applied[0]) == 1.0 and float(rate[0]) == 0.0 and float(mag[0]) == 1.0
    applied, rate, mag = act.sample(jnp.array([5.0]), jnp.array([0.5]), dt)  # moving up at R
    assert float(applied[0]) == pytest.approx(0.6) and float(rate[0]) == 1.0 and float(mag[0]) == 0.0
    applied, rate, mag = act.sample(jnp.array([5.0]), jnp.array([0.95]), dt)  # reaches the limit part-way
    assert float(applied[0]) == 1.0 and float(rate[0]) == 0.0 and float(mag[0]) == 1.0
    applied, rate, mag = act.sample(jnp.array([-5.0]), jnp.array([-0.5]), dt)
    assert float(rate[0]) == -1.0


def test_rate_flag_means_the_rate_clip_binds_in_a_saturated_loop(b747_design):
    """On f_train x 0.2 with the elevator limits, every flagged step moved by the full R dt."""
    limits = L.get_plant("b747").limits
    act = L.SaturatingActuator.from_limits(limits)
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], actuator=act)
    unc = L.get_uncertainty("paper-train", scale=0.2)
    recs, _ = sim.rollout(unc, duration=30.0, record=("u", "rate_sat", "mag_sat"), check=False)
    u, rate, mag = recs["u"][:, 0], recs["rate_sat"][:, 0], recs["mag_sat"][:, 0]
    R = float(limits.rate_max[0]) * sim.dt
    moved = np.abs(np.diff(u))
    flagged = rate[1:] != 0
    assert mag.any() and flagged.any()  # both kinds of saturation happen here
    assert np.allclose(moved[flagged], R, rtol=1e-9)
    assert np.all(np.sign(np.diff(u))[flagged] == rate[1:][flagged])
    assert not np.any(flagged & (mag[1:] != 0))  # never both at once


def test_oracle_cancels_f_exactly_without_limits_and_is_finite_with_them(b747_design, short_schedule):
    ideal = L.Simulator(b747_design, [L.Oracle()]).run(short_schedule, duration=8.0)
    assert np.array_equal(ideal["u_oracle"], -ideal["f"]) and np.array_equal(ideal["f_hat"], ideal["f"])
    assert np.max(np.abs(ideal["e"])) < 1e-12
    act = L.SaturatingActuator(u_min=-0.30, u_max=0.30, rate_max=0.05)
    limited = L.Simulator(b747_design, [L.Oracle()], actuator=act).run(short_schedule, duration=8.0)
    assert np.isfinite(limited["e"]).all() and np.max(np.abs(limited["e"])) > 1e-4


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_rollout_fn_is_jittable_batched_and_differentiable(b747_design, short_schedule):
    net = L.LSTMNet(3, 8, 1, key=jax.random.PRNGKey(0))
    comp = L.Compensator(net, [-0.05, -0.2, -0.08], [0.07, 0.19, 0.08], offset_samples=20)
    ann = L.AdaptiveNN(b747_design)
    sim = L.Simulator(b747_design, [ann, comp])
    fn, runs = sim.rollout_fn(short_schedule, duration=4.0, record=("e", "u_lstm"))
    traj = jax.jit(lambda r: fn(r))(runs)  # a closure, or eqx.filter_jit(fn)
    assert isinstance(traj, L.Trajectory) and traj["e"].shape == (401, 3) and int(traj.diverged_step) == -1
    recs, _ = sim.rollout(short_schedule, duration=4.0, record=("e",))
    assert np.allclose(np.asarray(traj["e"]), recs["e"], rtol=0, atol=1e-15)  # the loop of Simulator.rollout

    def loss(scale, weights):
        t = fn(runs._replace(scale=scale), (ann, comp.with_network(weights)))
        return jnp.sum(t["e"] ** 2)

    g_scale, g_net = jax.grad(loss, argnums=(0, 1))(jnp.asarray(1.0), net)
    h = 1e-5
    fd = (loss(jnp.asarray(1.0 + h), net) - loss(jnp.asarray(1.0 - h), net)) / (2 * h)
    assert float(g_scale) == pytest.approx(float(fd), rel=1e-5)
    leaves = [np.asarray(x) for x in jax.tree.leaves(g_net)]
    assert all(np.isfinite(x).all() for x in leaves) and max(np.abs(x).max() for x in leaves) > 0
    # a batch of scales (vmap) equals the single runs
    bfn, bruns = sim.rollout_fn([short_schedule.with_scale(k) for k in (0.5, 1.0)], duration=4.0, record=("e",))
    assert bfn.mode == "vmap"
    bt = L.execute(bfn, bruns)
    assert np.allclose(np.asarray(bt["e"][1]), recs["e"], rtol=0, atol=1e-13)
    with pytest.raises(L.ConfigError, match="same kinds"):
        fn(runs, (ann,))


class _Peeker(L.Component):
    """Records whether the loop handed it the truth (``ctx.f_true``)."""

    kind: ClassVar[str] = "test-peeker"

    def signal_roles(self):
        return {"saw_truth": L.Role.INTERNAL}

    def evaluate(self, cont, disc, ctx):
        return {"saw_truth": jnp.ones(1) * (ctx.f_true is not None)}, None


class _SeeingPeeker(_Peeker):
    kind: ClassVar[str] = "test-seeing-peeker"
    sees_truth: ClassVar[bool] = True


def test_the_truth_reaches_the_bounds_alone(b747_design):
    """``ctx.f_true`` is None for a controller; a component that declares ``sees_truth`` (the bounds) gets it."""
    unc = L.Uncertainty.from_expressions([(0, 1, "0.5*x1*x2")], ("alpha", "q"))
    for comp, seen in ((_Peeker(), 0.0), (_SeeingPeeker(), 1.0)):
        res = L.Simulator(b747_design, [comp], dt=0.01).run(unc, duration=0.05)
        assert np.all(np.asarray(res["saw_truth"]) == seen)
    assert L.Oracle.sees_truth and not L.AdaptiveNN.sees_truth
