"""The compensator's inputs beyond the paper's error: the one-step residual (measured or modelled
actuator position), the state, the commanded and applied input, the flag; in-loop vs offline outputs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lstmac as L
from lstmac.config.settings import setting_models
from lstmac.controllers.compensator import Compensator, input_widths
from lstmac.controllers.lstm import LSTMNet
from lstmac.store.model import load_model, save_model

DT = 0.01


def _probe(design, inputs, *, position="measured", k=0.0, period=1, key=3):
    widths = input_widths(tuple(inputs), design.n, design.plant.m)
    n_norm = sum(w for name, w in widths.items() if name != "flag")
    net = LSTMNet(sum(widths.values()), 8, design.plant.m, key=jax.random.PRNGKey(key))
    lo = -np.linspace(0.1, 0.3, n_norm)
    return Compensator(
        net, lo, -lo, k_lstm=k, inputs=inputs, design=design, dt=DT, position=position, period=period, record_input=True
    )


def _run(design, comps, schedule, setting=None, sampling="step", duration=6.0, record=()):
    act = sens = None
    if setting is not None:
        act, sens = setting_models(design.plant, setting, dt=DT)
    sim = L.Simulator(design, comps, actuator=act, sensors=sens, dt=DT, sampling=sampling)
    names = (
        "f",
        "x",
        "u",
        "u_cmd",
        "rate_sat",
        *(["lstm_input"] if comps and comps[-1].kind == "lstm" else []),
        *record,
    )
    recs, _ = sim.rollout(schedule, duration=duration, record=names)
    return recs


def test_the_residual_is_the_uncertainty_over_the_last_step(b747_design, short_schedule):
    comp = _probe(b747_design, ["residual"])
    recs = _run(b747_design, [L.AdaptiveNN(b747_design), comp], short_schedule)
    rho, f = recs["lstm_input"][:, 0], recs["f"][:, 0]
    assert np.all(rho[0] == 0.0)  # no step before the first sample
    # under the held input (sampling "step") rho_k is the mean of f over step k - 1: away from the switches
    # (2 s, 4 s) it is within a small part of f's size of the midpoint of f at both ends
    k = np.arange(1, len(f))
    mid = 0.5 * (f[k - 1] + f[k])
    away = (np.abs(k * DT - 2.0) > 0.03) & (np.abs(k * DT - 4.0) > 0.03)
    assert np.max(np.abs(rho[k][away] - mid[away])) < 1e-3 * np.max(np.abs(f))
    # and it sees a switch at full size one sample later
    j = int(round(2.0 / DT)) + 1
    assert abs(rho[j] - f[j]) < 0.05 * abs(f[j]) and abs(f[j]) > 0.05


def test_the_modelled_position_is_the_measured_one_where_the_model_is_exact(b747_design, short_schedule):
    # under the limits setting (rate and magnitude limits, no lag, no delay) the actuator model fed with the
    # loop's own command is exact: both residuals agree to round-off
    runs = {
        pos: _run(
            b747_design,
            [L.AdaptiveNN(b747_design), _probe(b747_design, ["residual"], position=pos)],
            short_schedule,
            "limits",
        )
        for pos in ("measured", "modelled")
    }
    assert np.any(runs["measured"]["rate_sat"] != 0)  # the limits bind
    a, b = runs["measured"]["lstm_input"], runs["modelled"]["lstm_input"]
    assert np.max(np.abs(a - b)) < 1e-9 * np.max(np.abs(a))
    # in the real setting (lag, command delay, noise) they differ, and both stay finite
    real = {
        pos: _run(
            b747_design,
            [L.AdaptiveNN(b747_design), _probe(b747_design, ["residual"], position=pos)],
            short_schedule,
            "real",
        )
        for pos in ("measured", "modelled")
    }
    ra, rb = real["measured"]["lstm_input"], real["modelled"]["lstm_input"]
    assert np.all(np.isfinite(ra)) and np.all(np.isfinite(rb)) and np.max(np.abs(ra - rb)) > 0


def test_the_state_input_and_flag_are_what_the_loop_recorded(b747_design, short_schedule):
    comp = _probe(b747_design, ["state", "input", "flag"])
    recs = _run(b747_design, [L.AdaptiveNN(b747_design), comp], short_schedule, "limits")
    d, n = recs["lstm_input"], b747_design.n
    np.testing.assert_array_equal(d[:, :n], recs["x"])  # no sensors: the measured state is the state
    np.testing.assert_array_equal(d[1:, n], recs["u_cmd"][:-1, 0])  # the command of the last step
    np.testing.assert_array_equal(d[1:, n + 1], recs["u"][:-1, 0])  # the input applied over it
    np.testing.assert_array_equal(d[1:, n + 2], recs["rate_sat"][:-1, 0])  # the rate flag of the last step


@pytest.mark.parametrize("period", [1, 3])
def test_in_loop_outputs_equal_offline_outputs_of_the_recorded_input(b747_design, short_schedule, period):
    comp = _probe(b747_design, ["residual", "error", "flag"], k=0.7, period=period)
    recs = _run(b747_design, [L.AdaptiveNN(b747_design), comp], short_schedule, "limits", record=("u_lstm",))
    off = np.asarray(comp.offline_outputs(comp.net, jnp.asarray(recs["lstm_input"][::period])))
    held = np.repeat(off, period, axis=0)[: recs["u_lstm"].shape[0]]
    assert np.max(np.abs(recs["u_lstm"])) > 0
    assert np.max(np.abs(0.7 * held - recs["u_lstm"])) < 1e-12


def test_the_compensator_alone_over_the_baseline_runs_and_its_zero_gain_changes_nothing(b747_design, short_schedule):
    base = _run(b747_design, [], short_schedule, "limits")
    alone = _run(b747_design, [_probe(b747_design, ["residual", "error"], k=0.0)], short_schedule, "limits")
    np.testing.assert_array_equal(base["x"], alone["x"])


def test_a_model_folder_keeps_its_inputs_and_refuses_a_load_without_the_design(tmp_path, b747_design):
    comp = _probe(b747_design, ["residual", "error"], position="modelled", k=1.0)
    save_model(tmp_path / "m", comp, design=b747_design, dt=DT, seed=0, normalisation={})
    back = load_model(tmp_path / "m", design=b747_design, dt=DT).component
    assert back.input_names == ("residual", "error") and back.position == "modelled" and back.dt == DT
    with pytest.raises(L.CheckpointError, match="design and step"):
        load_model(tmp_path / "m")


def test_bad_inputs_are_refused_naming_them(b747_design):
    net = LSTMNet(4, 8, 1, key=jax.random.PRNGKey(0))
    with pytest.raises(L.ConfigError, match="unknown compensator input"):
        Compensator(net, -np.ones(4), np.ones(4), inputs=("error", "jump"))
    with pytest.raises(L.ConfigError, match="need the design and the step"):
        Compensator(net, -np.ones(3), np.ones(3), inputs=("residual", "error"))
    with pytest.raises(L.ConfigError, match="twice"):
        Compensator(net, -np.ones(4), np.ones(4), inputs=("error", "error"))
    with pytest.raises(L.ConfigError, match="normalised components"):
        Compensator(net, -np.ones(2), np.ones(2), inputs=("residual", "error"), design=b747_design, dt=DT)
