"""Metrics of docs/method.md section 4, computed from recorded signals (NumPy / SciPy, host side).

Per run and per time window:

* ``rms_e_N`` / ``peak_e_N`` for every error component N (plant state names, then
  ``xi``), in SI units, plus ``_deg`` versions for angular components;
* per uncertainty switch inside the window: the peak |error| of each output after
  the switch (until the next switch) and the settling time, the first time after
  the switch from which |error| stays within the band (default 2 % of the command
  amplitude) until the next switch (``null`` when it never settles);
* RMS of each control part (``u_bl`` and every signal whose role is CONTROL: ``u_ad``,
  ``v``, ``u_lstm``, ...), of the commanded (``u_cmd``) and the applied (``u``) input,
  the total variation of the applied input and its peak rate;
* the fraction of steps in rate and in magnitude saturation;
* ``rms_f_tilde`` = RMS(f - f_hat), with f_hat the sum of the ESTIMATE signals (the
  ANN's estimate), and ``rms_residual`` = RMS(f + the CONTROL parts other than u_bl),
  what the adaptive parts leave uncancelled (for the ANN + LSTM: f + u_ad + v + u_lstm);
* the share of each control part's energy below and above a cut-off frequency
  (Welch periodogram without detrending, so the mean counts as low frequency).

and, for a batch of runs at once (the benchmark's and the tuning's tables), :func:`batch_metrics`: the
same definitions under the same names, vectorised over the runs, with ``peak_e_y`` / ``rms_e_y`` for the
tracked output's error.  One rule names every metric: the bare name is in SI units, ``_deg`` the same in
degrees (angular quantities only); the tables show the degrees (:func:`shown`).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from lstmac._errors import ConfigError
from lstmac.core.signals import Role, control_parts
from lstmac.core.units import RAD2DEG, is_angle

if TYPE_CHECKING:
    from lstmac.core.baseline import ClosedLoopDesign

__all__ = [
    "compute_metrics",
    "batch_metrics",
    "run_metrics",
    "METRIC_SIGNALS",
    "energy_shares",
    "tracking_error",
    "welch",
    "window_label",
    "shown",
]


def tracking_error(sig: Mapping[str, np.ndarray]) -> np.ndarray:
    """The true tracking error ``x - x_m`` where the states were recorded, else ``e``.

    ``e`` is the error the controllers see: with sensors (lstmac.core.sensors) it is measured
    (noise, delay), so every metric is taken on ``x - x_m`` instead (without sensors both are
    the same numbers, bit for bit).
    """
    if "x" in sig and "x_m" in sig:
        return np.asarray(sig["x"]) - np.asarray(sig["x_m"])
    return np.asarray(sig["e"])


def window_label(window: tuple[float, float]) -> str:
    return f"{window[0]:g}-{window[1]:g}"


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def _peak(x: np.ndarray) -> float:
    return float(np.max(np.abs(x))) if x.size else float("nan")


def welch(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch periodogram (scipy): 4096-sample segments, no detrending (the mean counts as low frequency).

    Returns:
        ``(frequencies in Hz, power spectral density)``.
    """
    from scipy import signal as sps  # on first use: scipy.signal takes 0.9 s to import

    x = np.asarray(x, dtype=float)
    return sps.welch(x, fs=1.0 / dt, nperseg=min(x.size, 4096), detrend=False, scaling="density")


def energy_shares(x: np.ndarray, dt: float, cutoff_hz: float) -> tuple[float, float]:
    """Share of the energy of x below and above ``cutoff_hz`` (:func:`welch`).

    Returns ``(low, high)`` summing to 1, or ``(nan, nan)`` for a zero signal.
    """
    x = np.asarray(x, dtype=float)
    if x.size < 8 or not np.any(x):
        return float("nan"), float("nan")
    freqs, psd = welch(x, dt)
    total = float(np.sum(psd))
    if total <= 0:
        return float("nan"), float("nan")
    low = float(np.sum(psd[freqs <= cutoff_hz])) / total
    return low, 1.0 - low


def _settling(t: np.ndarray, err: np.ndarray, band: float) -> float | None:
    """Time from t[0] after which |err| stays within band (None if it never does)."""
    outside = np.nonzero(np.abs(err) > band)[0]
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last + 1 >= t.size:
        return None
    return float(t[last + 1] - t[0])


def compute_metrics(
    sig: Mapping[str, np.ndarray],
    *,
    dt: float,
    error_names: Sequence[str],
    error_units: Sequence[str],
    output_names: Sequence[str],
    input_names: Sequence[str],
    input_units: Sequence[str],
    C_out: np.ndarray,
    amplitude: np.ndarray,
    switch_times: Sequence[float],
    switch_labels: Sequence[str],
    window: tuple[float, float] | None = None,
    band: float = 0.02,
    cutoff_hz: float = 0.2,
    roles: Mapping[str, Role] | None = None,
) -> dict[str, Any]:
    """Metrics of one run over one window (see the module docstring).

    Arguments:
        sig: recorded signals (``t``, ``e``, ``u_*``, ``f``, ``f_hat``, flags).
        C_out: maps the error vector to output errors, (n, s).
        amplitude: command amplitude per output, for the settling band.
        switch_times, switch_labels: the uncertainty's switches and their segments.
        window: ``(t0, t1)``; default the whole run.
        band: settling band as a fraction of the command amplitude.
        cutoff_hz: cut-off for the energy shares.
        roles: the role of each component signal (default: ``u_*`` names are control parts).
    """
    if roles is None:
        roles = {k: Role.CONTROL for k in sig if k.startswith("u_") and k not in ("u_bl", "u_cmd")}
    parts = control_parts(roles)
    t = np.asarray(sig["t"])
    t0, t1 = (float(t[0]), float(t[-1])) if window is None else (float(window[0]), float(window[1]))
    eps = 1e-9
    mask = (t >= t0 - eps) & (t <= t1 + eps)
    out: dict[str, Any] = {"window": [t0, t1], "samples": int(mask.sum())}
    e_full = tracking_error(sig)
    e = e_full[mask]
    for i, (name, unit) in enumerate(zip(error_names, error_units)):
        out[f"rms_e_{name}"] = _rms(e[:, i])
        out[f"peak_e_{name}"] = _peak(e[:, i])
        if is_angle(unit):
            out[f"rms_e_{name}_deg"] = out[f"rms_e_{name}"] * RAD2DEG
            out[f"peak_e_{name}_deg"] = out[f"peak_e_{name}"] * RAD2DEG
    # Output errors (C^T e) for the per-switch metrics.
    y_err = e_full @ C_out
    out_units = []
    for j in range(C_out.shape[1]):
        idx = int(np.argmax(np.abs(C_out[:, j])))
        out_units.append(error_units[idx])
    switches = []
    times = [float(ts) for ts in switch_times]
    for k, ts in enumerate(times):
        if ts < t0 - eps or ts >= t1 - eps:
            continue
        t_end = min(times[k + 1] if k + 1 < len(times) else t1, t1)
        sel = (t >= ts - eps) & (t < t_end - eps) if t_end < t1 else (t >= ts - eps) & (t <= t1 + eps)
        entry: dict[str, Any] = {"t": ts, "until": t_end, "segment": switch_labels[k]}
        for j, oname in enumerate(output_names):
            peak = _peak(y_err[sel, j])
            entry[f"peak_e_{oname}"] = peak
            if is_angle(out_units[j]):
                entry[f"peak_e_{oname}_deg"] = peak * RAD2DEG
            entry[f"settling_time_e_{oname}"] = _settling(t[sel], y_err[sel, j], band * float(amplitude[j]))
        switches.append(entry)
    out["switches"] = switches
    out["settling_band"] = {oname: band * float(amplitude[j]) for j, oname in enumerate(output_names)}
    if switches:
        for oname in output_names:
            peaks = [sw[f"peak_e_{oname}"] for sw in switches]
            out[f"max_switch_peak_e_{oname}"] = float(np.max(peaks))
            settle = [sw[f"settling_time_e_{oname}"] for sw in switches]
            out[f"unsettled_switches_e_{oname}"] = int(sum(s is None for s in settle))
            done = [s for s in settle if s is not None]
            out[f"mean_settling_time_e_{oname}"] = float(np.mean(done)) if done else None
    # Control parts.
    u = np.asarray(sig["u"])[mask]
    angle_in = [is_angle(un) for un in input_units]
    for part in (*parts, "u_cmd", "u"):
        val = np.asarray(sig[part])[mask]
        for j, iname in enumerate(input_names):
            suffix = "" if len(input_names) == 1 else f"_{iname}"
            out[f"rms_{part}{suffix}"] = _rms(val[:, j])
            if angle_in[j]:
                out[f"rms_{part}{suffix}_deg"] = out[f"rms_{part}{suffix}"] * RAD2DEG
    du = np.diff(u, axis=0)
    for j, iname in enumerate(input_names):
        suffix = "" if len(input_names) == 1 else f"_{iname}"
        out[f"total_variation_u{suffix}"] = float(np.sum(np.abs(du[:, j]))) if du.size else 0.0
        out[f"peak_rate_u{suffix}"] = float(np.max(np.abs(du[:, j])) / dt) if du.size else 0.0
        cmd = np.asarray(sig["u_cmd"])[mask][:, j]
        out[f"peak_rate_u_cmd{suffix}"] = float(np.max(np.abs(np.diff(cmd))) / dt) if cmd.size > 1 else 0.0
        if angle_in[j]:
            out[f"total_variation_u{suffix}_deg"] = out[f"total_variation_u{suffix}"] * RAD2DEG
            out[f"peak_rate_u{suffix}_deg"] = out[f"peak_rate_u{suffix}"] * RAD2DEG
            out[f"peak_rate_u_cmd{suffix}_deg"] = out[f"peak_rate_u_cmd{suffix}"] * RAD2DEG
    out["frac_rate_sat"] = float(np.mean(np.any(np.asarray(sig["rate_sat"])[mask] != 0, axis=1)))
    out["frac_mag_sat"] = float(np.mean(np.any(np.asarray(sig["mag_sat"])[mask] != 0, axis=1)))
    f = np.asarray(sig["f"])[mask]
    f_hat = np.asarray(sig["f_hat"])[mask]
    resid = f.copy()
    for part in parts[1:]:
        resid = resid + np.asarray(sig[part])[mask]
    out["rms_f_tilde"] = _rms(f - f_hat)
    out["rms_residual"] = _rms(resid)
    shares: dict[str, Any] = {"cutoff_hz": cutoff_hz}
    for part in (*parts, "u"):
        val = np.asarray(sig[part])[mask]
        low, high = energy_shares(val[:, 0] if val.shape[1] == 1 else np.linalg.norm(val, axis=1), dt, cutoff_hz)
        shares[part] = {"low": low, "high": high}
    out["energy_share"] = shares
    return out


#: the signals :func:`batch_metrics` reads.
METRIC_SIGNALS = ("x", "x_m", "u", "rate_sat")


def batch_metrics(
    sig: Mapping[str, np.ndarray],
    diverged: np.ndarray,
    *,
    dt: float,
    C_out: np.ndarray,
    state_names: Sequence[str],
    state_units: Sequence[str],
    input_unit: str,
) -> dict[str, np.ndarray]:
    """Per-run metrics of a batch of records (arrays with a leading run axis).

    The definitions and names are :func:`compute_metrics`', vectorised over the runs: ``peak_e_y`` /
    ``rms_e_y`` (the tracked output's error, ``C^T e``), ``peak_e_<state>`` / ``rms_e_<state>``,
    ``peak_rate_u``, ``total_variation_u`` in SI, each with its ``_deg`` companion where it is an angle,
    ``frac_rate_sat`` and ``diverged`` (1.0 for a run that diverged, whose other metrics are inf).
    """
    missing = [name for name in METRIC_SIGNALS if name not in sig]
    if "e" in sig and "x" in missing and "x_m" in missing:  # the error itself stands in for x - x_m
        missing = [name for name in missing if name not in ("x", "x_m")]
    if missing:
        raise ConfigError(
            f"the run metrics need the recorded signals {', '.join(METRIC_SIGNALS)}; missing: "
            f"{', '.join(missing)} (record them: record=({', '.join(repr(n) for n in METRIC_SIGNALS)}))"
        )
    e = tracking_error(sig)  # x - x_m: with sensors, e is the measured error
    u = np.asarray(sig["u"])[..., 0]
    with np.errstate(invalid="ignore", over="ignore"):
        y = e @ C_out[:, 0]
    bad = np.asarray(diverged) >= 0
    bad = bad | ~np.all(np.isfinite(e), axis=(1, 2)) | ~np.all(np.isfinite(u), axis=1)
    out_unit = state_units[int(np.argmax(np.abs(C_out[: len(state_units), 0])))]
    res: dict[str, np.ndarray] = {}

    def put(name: str, value: np.ndarray, unit: str) -> None:  # SI, and in degrees where angular
        res[name] = value
        if is_angle(unit):
            res[f"{name}_deg"] = value * RAD2DEG

    with np.errstate(invalid="ignore", over="ignore"):
        put("peak_e_y", np.max(np.abs(y), axis=1), out_unit)
        put("rms_e_y", np.sqrt(np.mean(y * y, axis=1)), out_unit)
        for i, (name, unit) in enumerate(zip(state_names, state_units)):
            put(f"peak_e_{name}", np.max(np.abs(e[..., i]), axis=1), unit)
            put(f"rms_e_{name}", np.sqrt(np.mean(e[..., i] ** 2, axis=1)), unit)
        du = np.diff(u, axis=1)
        put("peak_rate_u", np.max(np.abs(du), axis=1) / dt, input_unit)
        put("total_variation_u", np.sum(np.abs(du), axis=1), input_unit)
        res["frac_rate_sat"] = np.mean(np.asarray(sig["rate_sat"])[..., 0] != 0, axis=1)
    for key in res:
        res[key] = np.where(bad | ~np.isfinite(res[key]), np.inf, res[key])
    res["diverged"] = bad.astype(float)
    return res


def shown(name: str, keys: Collection[str]) -> str:
    """The name under which a metric is shown: its degrees (``name_deg``) where ``keys`` hold them, else
    ``name`` (SI)."""
    return f"{name}_deg" if f"{name}_deg" in keys else name


def run_metrics(
    sig: Mapping[str, np.ndarray], diverged: np.ndarray | float, *, design: ClosedLoopDesign, dt: float
) -> dict[str, np.ndarray]:
    """:func:`batch_metrics` of a design's plant (its output map, names and units); a single run's
    records (no run axis) are given one."""
    pl = design.plant
    if "u" in sig and np.ndim(sig["u"]) == 2:
        sig = {k: np.asarray(v)[None] for k, v in sig.items()}
    C_out = np.zeros((design.A.shape[0], pl.s))
    C_out[: pl.n_p] = pl.C_p
    return batch_metrics(
        sig,
        np.asarray(diverged).reshape(-1),
        dt=dt,
        C_out=C_out,
        state_names=pl.state_names,
        state_units=pl.state_units,
        input_unit=pl.input_units[0],
    )
