"""The rest of the paper: saturation (Section IV-C), frequency roles, stability (Theorem 1).

Used by ``lstmac reproduce`` after the main evaluation; each study returns a
markdown section for report.md and a JSON-ready dict.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import equinox as eqx
import matplotlib.pyplot as plt
import numpy as np
from scipy import signal as sps

from .actuator import SaturatingActuator
from .config import Config, experiment_defaults, load_config
from .controllers.ann import AdaptiveNN
from .controllers.lstm import LSTMCompensator
from .evaluation import Evaluation, evaluate_models, oscillation_count
from .io import atomic_write, write_json
from .model import load_model
from .pipeline import experiment_for_training, run_training
from .plots import plot_errors, plot_lstm_contribution, plot_lyapunov, plot_spectra, plot_tracking
from .simulator import Simulator
from .stability import StabilityConstants, analyse, lyapunov_function
from .uncertainty import get_uncertainty

__all__ = ["run_studies", "frequency_roles", "saturation_study", "stability_study", "welch"]

RAD2DEG = 180.0 / math.pi


def _save(fig: Any, path: Path) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110), mode="wb")
    plt.close(fig)
    return path.name


def welch(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD (scipy), 4096-sample segments, no detrending (the mean counts as low frequency)."""
    return sps.welch(np.asarray(x, float), fs=1.0 / dt, nperseg=min(len(x), 4096), detrend=False)


def _shares(x: np.ndarray, dt: float, cutoff: float) -> dict[str, float]:
    f, p = welch(x, dt)
    total = float(p.sum())
    if total <= 0:
        return {"low": float("nan"), "high": float("nan")}
    low = float(p[f <= cutoff].sum()) / total
    return {"low": low, "high": 1.0 - low}


# ------------------------------------------------------------ frequency roles
def frequency_roles(ev: Evaluation, labels: Sequence[str], median_label: str, fig_dir: Path) -> tuple[str, dict]:
    """Energy of u_ad and u_lstm below / above the cut-off on the large test (0-110 s)."""
    ann_only = ev.ann["large"]
    design = ann_only.design
    dt = ann_only.dt
    cutoff = design.bandwidth_hz()
    fastest = float(np.abs(design.eig_A_m).max() / (2 * np.pi))
    rows = {"ANN only: u_ad": {c: _shares(ann_only["u_ad"][:, 0], dt, c) for c in (cutoff, fastest)}}
    for lb in labels:
        res = ev.lstm[lb]["large"]
        rows[f"{lb}: u_ad"] = {c: _shares(res["u_ad"][:, 0], dt, c) for c in (cutoff, fastest)}
        rows[f"{lb}: u_lstm"] = {c: _shares(res["u_lstm"][:, 0], dt, c) for c in (cutoff, fastest)}
    med = ev.lstm[median_label]["large"]
    spectra = {"u_ad, ANN only": welch(ann_only["u_ad"][:, 0] * RAD2DEG, dt),
               f"u_ad, ANN + LSTM ({median_label})": welch(med["u_ad"][:, 0] * RAD2DEG, dt),
               f"u_lstm ({median_label})": welch(med["u_lstm"][:, 0] * RAD2DEG, dt)}
    fig = _save(plot_spectra(spectra, cutoff_hz=cutoff, title="Welch spectra of the control parts, f_test x 1, 0-110 s"),
                fig_dir / "spectra.png")
    hi_lstm = np.median([rows[f"{lb}: u_lstm"][cutoff]["high"] for lb in labels])
    hi_ad = np.median([rows[f"{lb}: u_ad"][cutoff]["high"] for lb in labels])
    hi_ad_fast = np.median([rows[f"{lb}: u_ad"][fastest]["high"] for lb in labels])
    hi_lstm_fast = np.median([rows[f"{lb}: u_lstm"][fastest]["high"] for lb in labels])
    hi_ann_only = rows["ANN only: u_ad"][cutoff]["high"]
    supports = hi_lstm > 2 * hi_ad and hi_lstm_fast > 2 * hi_ad_fast
    if supports:
        majority = ("most of the LSTM's energy lies above the cut-off" if hi_lstm > 0.5 else
                    f"most of the LSTM's energy is still below the cut-off (its output also has slow parts), but its "
                    f"high-frequency share ({hi_lstm:.2f}) is {hi_lstm / max(hi_ad, 1e-12):.0f} times the ANN's "
                    f"({hi_ad:.3f})")
        verdict = (f"The numbers **support** the paper's claim, in relative terms: {majority}.  With the LSTM in the "
                   f"loop the ANN's own high-frequency share falls from {hi_ann_only:.2f} (ANN only) to {hi_ad:.3f}: "
                   "the LSTM takes over the fast transients after each switch and the ANN keeps the slow part.  The "
                   f"same holds at the {fastest:.3f} Hz cut-off ({hi_lstm_fast:.2f} against {hi_ad_fast:.3f}).")
    else:
        verdict = (f"The numbers **do not support** the paper's claim plainly: the LSTM's high-frequency share "
                   f"({hi_lstm:.2f}) is not clearly above the ANN's ({hi_ad:.3f}).")
    L = ["## Frequency roles of the ANN and the LSTM\n",
         f"Cut-off: the -3 dB bandwidth of the reference model from r to q, **{cutoff:.3f} Hz** "
         f"(`ClosedLoopDesign.bandwidth_hz`); as a check, also at the fastest reference-model mode, {fastest:.3f} Hz. "
         "Welch periodograms (scipy, 4096-sample segments, no detrending) of each signal over 0-110 s of the large "
         "test (no actuator limits).\n",
         f"| signal | low share (< {cutoff:.3f} Hz) | high share | low share (< {fastest:.3f} Hz) | high share |",
         "| --- | --- | --- | --- | --- |"]
    for name, v in rows.items():
        L.append(f"| {name} | {v[cutoff]['low']:.3f} | {v[cutoff]['high']:.3f} | {v[fastest]['low']:.3f} | "
                 f"{v[fastest]['high']:.3f} |")
    L += ["", verdict, "", f"![spectra](figures/{fig})", ""]
    data = {"cutoff_hz": cutoff, "fastest_mode_hz": fastest,
            "shares": {k: {f"{c:.4f}": v for c, v in d.items()} for k, d in rows.items()}, "supports_claim": bool(supports)}
    return "\n".join(L), data


# ----------------------------------------------------------------- saturation
def saturation_study(cfg: Config, out: Path, *, models: Mapping[str, LSTMCompensator], labels: Sequence[str],
                     seed_list: Sequence[int], normalisation: Any, quick: bool, resume: bool, progress: bool,
                     fig_dir: Path) -> tuple[str, dict]:
    """Train the rate-informed LSTM with the elevator limits, then compare under saturation."""
    base = experiment_defaults("train_saturation")
    over: dict[str, Any] = {"train": {"rate_info": True}}
    if quick:
        from .reproduce import quick_overrides  # noqa: PLC0415

        over = {"train": {**quick_overrides()["train"], "rate_info": True, "val_scales": [0.08]}}
    scfg = load_config(None, over, base=base)
    scfg = scfg.model_copy(update={"seed": cfg.seed})
    # warm start from each seed's LSTM trained without limits (its rate-flag weights start at 0)
    run = run_training(scfg, out / "train_rate_info", seeds=seed_list, resume=resume, progress=progress,
                       seed_folders=True, normalisation=normalisation, init_from=[models[lb].net for lb in labels])
    exp = experiment_for_training(scfg)
    rate_models = {f"rate-informed {lb}": load_model(d, design=exp.design, dt=scfg.simulation.dt).component
                   for lb, d in zip(labels, run.model_dirs)}
    actuator = SaturatingActuator.from_limits(exp.plant.limits)
    plain = {f"no saturation info {lb}": comp for lb, comp in models.items()}
    # ablation: the same rate-informed networks with their u_r weights set to zero
    n_err = exp.design.n
    flag_norm = {lb: float(np.linalg.norm(np.asarray(rate_models[f"rate-informed {lb}"].net.cell.weight_ih)[:, n_err:]))
                 for lb in labels}
    blind = {f"u_r zeroed {lb}": eqx.tree_at(lambda c: c.net.cell.weight_ih, comp,
                                              comp.net.cell.weight_ih.at[:, n_err:].set(0.0))
             for lb, comp in zip(labels, rate_models.values())}
    ev = evaluate_models(exp.design, exp.components[0], {**plain, **rate_models, **blind}, actuator=actuator,
                         scales={"large": 1.0}, seed=cfg.seed, dt=scfg.simulation.dt)
    keys = ("peak_e_q_deg", "rms_e_q_deg", "peak_e_alpha_deg", "total_variation_u_deg", "frac_rate_sat",
            "frac_mag_sat", "peak_rate_u_deg")
    win = ev.metrics["large"]["windows"]["0-60"]
    groups = {"no saturation info": [f"no saturation info {lb}" for lb in labels],
              "rate-informed": [f"rate-informed {lb}" for lb in labels],
              "rate-informed, u_r zeroed": [f"u_r zeroed {lb}" for lb in labels]}
    table: dict[str, dict[str, Any]] = {"ANN only": {k: win["ann"][k] for k in keys}}
    for g, members in groups.items():
        table[g] = {k: float(np.median([win["lstm"][mb][k] for mb in members])) for k in keys}
        table[g]["per_seed"] = {mb: {k: win["lstm"][mb][k] for k in keys} for mb in members}
    switch_peaks = {"ANN only": [sw["peak_e_q_deg"] for sw in win["ann_switches"]]}
    for g, members in groups.items():
        switch_peaks[g] = np.median([[sw["peak_e_q_deg"] for sw in win["lstm"][mb]["switches"]] for mb in members],
                                    axis=0).tolist()
    times = [sw["t"] for sw in win["ann_switches"]]
    switch_peaks["rate-limit floor"] = rate_limit_floor(ev.ann["large"], actuator, times)
    r_med = table["rate-informed"]
    n_med = table["no saturation info"]
    z_med = table["rate-informed, u_r zeroed"]
    target_ok = r_med["peak_e_q_deg"] <= 0.5 and r_med["peak_e_alpha_deg"] <= 0.2
    tv_better = r_med["total_variation_u_deg"] < n_med["total_variation_u_deg"]
    rate_better = r_med["frac_rate_sat"] < n_med["frac_rate_sat"]
    # figures for the median seed of each group
    med_r = sorted(groups["rate-informed"], key=lambda mb: win["lstm"][mb]["peak_e_q_deg"])[len(labels) // 2]
    med_n = sorted(groups["no saturation info"], key=lambda mb: win["lstm"][mb]["peak_e_q_deg"])[len(labels) // 2]
    runs = {"ANN only": ev.ann["large"], "LSTM, no saturation info": ev.lstm[med_n]["large"],
            "rate-informed LSTM": ev.lstm[med_r]["large"]}
    pair = {k: runs[k] for k in ("LSTM, no saturation info", "rate-informed LSTM")}
    figs = {
        "fig10": _save(plot_lstm_contribution(pair, window=(0.0, 60.0), zoom=(33.5, 36.0),
                                              title="Fig. 10: total control and LSTM contribution, with limits"),
                       fig_dir / "saturation_controls.png"),
        "fig11": _save(plot_tracking(runs, window=(0.0, 60.0), zoom=(33.5, 38.0), title="Fig. 11: tracking with limits"),
                       fig_dir / "saturation_tracking.png"),
        "fig12": _save(plot_errors(runs, window=(0.0, 60.0), zoom=(33.5, 38.0), title="Fig. 12: errors with limits"),
                       fig_dir / "saturation_errors.png"),
    }
    osc = {name: oscillation_count(res) for name, res in runs.items()}
    names = {"peak_e_q_deg": "peak abs(e_q) [deg/s]", "rms_e_q_deg": "RMS e_q [deg/s]",
             "peak_e_alpha_deg": "peak abs(e_alpha) [deg]", "total_variation_u_deg": "total variation of u [deg]",
             "frac_rate_sat": "time in rate saturation", "frac_mag_sat": "time in magnitude saturation",
             "peak_rate_u_deg": "peak abs(du/dt) [deg/s]"}
    L = ["## Saturation study (paper Section IV-C)\n",
         "All three controllers run f_test x 1 with the b747 elevator limits (+17/-23 deg, +-37 deg/s).  "
         "*No saturation info*: the LSTMs of the main study (trained without limits, 3 inputs).  *Rate-informed*: "
         f"the same LSTMs, warm-started with a zero-weight 4th input u_r (the rate-saturation flag) and trained "
         f"{scfg.train.episodes} more episodes with the limits (f_train scales {scfg.train.scales}: the paper's "
         "0.2 / 2 make the aircraft depart under these limits, see docs/saturation.md).  *u_r zeroed*: an ablation, "
         "the rate-informed networks with their u_r input weights set to zero, to show what the flag itself does.  "
         "Medians over the seeds, 0-60 s.\n",
         "| metric | ANN only | LSTM, no saturation info | rate-informed LSTM | rate-informed, u_r zeroed |",
         "| --- | --- | --- | --- | --- |"]
    for k in keys:
        L.append(f"| {names[k]} | {table['ANN only'][k]:.4g} | {n_med[k]:.4g} | {r_med[k]:.4g} | {z_med[k]:.4g} |")
    L += ["", "Norm of the u_r input weights of the kept rate-informed networks: "
          + ", ".join(f"{lb} {v:.3f}" for lb, v in flag_norm.items())
          + f" (best-validation episodes {run.best_episode}; the kept model is chosen after the k_lstm ramp).", ""]
    L += ["", "Peak |e_q| after each switch [deg/s] (medians):", "",
          "| switch t [s] | " + " | ".join(times_str := [f"{t:g}" for t in times]) + " |",
          "| --- | " + " | ".join("---" for _ in times_str) + " |"]
    for g, vals in switch_peaks.items():
        L.append(f"| {g} | " + " | ".join(f"{v:.3f}" for v in vals) + " |")
    floor = switch_peaks["rate-limit floor"]
    worst_floor = int(np.argmax(floor))
    L += ["", "The *rate-limit floor* row estimates the smallest peak an actuator limited to R can reach after a "
              "jump Delta f of the uncertainty, if it starts moving at the switch: |b_q| Delta f^2 / (2 R) (b_q the pitch "
              "row of B_p, Delta f read off the ANN-only run).  It is a first-order estimate (it ignores the plant's own "
              "damping during the ramp, which lowers it by a few per cent); no causal controller can do much better.  "
              f"At the {times[worst_floor]:g} s switch it is {floor[worst_floor]:.3f} deg/s, above the paper's 0.5.", ""]
    L += ["", f"- Rate-informed LSTM at the paper's Fig. 12 level (peak |e_q| <= 0.5 deg/s, peak |e_alpha| <= 0.2 deg, "
              f"median): **{'yes' if target_ok else 'no'}** ({r_med['peak_e_q_deg']:.3f} deg/s, "
              f"{r_med['peak_e_alpha_deg']:.3f} deg).",
          f"- Total variation of the applied u, rate-informed vs no info: {r_med['total_variation_u_deg']:.1f} vs "
          f"{n_med['total_variation_u_deg']:.1f} deg: **{'lower' if tv_better else 'not lower'}**.",
          f"- Time in rate saturation: {r_med['frac_rate_sat']:.4f} vs {n_med['frac_rate_sat']:.4f}: "
          f"**{'lower' if rate_better else 'not lower'}**.",
          f"- What the flag itself does (rate-informed vs u_r zeroed): total variation {r_med['total_variation_u_deg']:.1f} "
          f"vs {z_med['total_variation_u_deg']:.1f} deg, time in rate saturation {r_med['frac_rate_sat']:.4f} vs "
          f"{z_med['frac_rate_sat']:.4f}, peak |e_q| {r_med['peak_e_q_deg']:.3f} vs {z_med['peak_e_q_deg']:.3f} deg/s.  "
          + (f"Of the reduction in total variation from the LSTM without information to the rate-informed one, "
             f"{100 * share:.0f} % is already there with u_r zeroed (training under the limits), the rest is the flag's."
             if (share := _share(n_med, z_med, r_med, "total_variation_u_deg")) is not None else ""),
          f"- Oscillation counts after the switches (sign changes above the 2 % band): "
          + "; ".join(f"{k}: {sum(v)}" for k, v in osc.items()), ""]
    for key, title in (("fig10", "Fig. 10: control signals with and without rate-limit information"),
                       ("fig11", "Fig. 11: tracking"), ("fig12", "Fig. 12: tracking errors")):
        L.append(f"### {title}\n\n![{key}](figures/{figs[key]})\n")
    data = {"table": table, "switch_peaks": switch_peaks, "switch_times": times, "target_fig12": target_ok,
            "total_variation_lower": tv_better, "rate_saturation_lower": rate_better, "oscillations": osc,
            "u_r_weight_norm": flag_norm,
            "training": {"seeds": list(seed_list), "best_val_score": run.best_score, "best_episode": run.best_episode,
                         "seconds": run.seconds, "scales": scfg.train.scales}}
    return "\n".join(L), data


def _share(none: Mapping[str, float], blind: Mapping[str, float], informed: Mapping[str, float], key: str) -> float | None:
    """Fraction of the change none -> informed of ``key`` that ``blind`` already achieves."""
    total = none[key] - informed[key]
    if not math.isfinite(total) or abs(total) < 1e-12:
        return None
    return (none[key] - blind[key]) / total


def rate_limit_floor(ann_only: Any, actuator: SaturatingActuator, times: Sequence[float]) -> list[float]:
    """Lower bound on the peak |e_y| after each switch for a rate-limited actuator (deg/s for b747).

    After a jump Delta f of the matched uncertainty, an actuator that ramps at its rate
    limit R from the switch leaves the residual ``Delta f - R t`` for ``t < |Delta f| / R``;
    its integral through the output row of B gives ``|b_y| Delta f^2 / (2 R)``.
    """
    plant = ann_only.design.plant
    t = ann_only.t
    f = ann_only["f"][:, 0]
    R = float(np.asarray(actuator.rate_max)[0])
    b_y = float(abs((plant.C_p.T @ plant.B_p)[0, 0]))
    out = []
    for ts in times:
        k = int(np.searchsorted(t, ts - 1e-9))
        if k == 0 or k >= t.size:
            out.append(0.0)
            continue
        df = float(f[k] - f[k - 1])
        out.append(b_y * df * df / (2.0 * R) * RAD2DEG)
    return out


# ------------------------------------------------------------------ stability
def lyapunov_figure(cfg: Config, path: Path, *, duration: float = 60.0) -> dict[str, Any]:
    """V(t) along the ANN-only large test (f_test x 1), plotted to ``path``; returns the fit summary."""
    exp = experiment_for_training(cfg)
    a = cfg.controller.ann
    ann = AdaptiveNN(exp.design, n_hidden=a.n_hidden, activation=a.activation, F=a.F, G=a.G, kappa=a.kappa,
                     k_z=a.k_z, W_M=a.W_M, V_M=a.V_M, record_weights=True)
    sim = Simulator(exp.design, [ann], dt=cfg.simulation.dt)
    res = sim.run(get_uncertainty("paper-test", exp.plant.state_names), duration=duration, seed=cfg.seed)
    n_h, n_p, m = a.n_hidden, exp.plant.n_p, exp.plant.m
    lyap = lyapunov_function(res, F=np.asarray(a.F, float), G=np.asarray(a.G, float), n_hidden=n_h,
                             activation=a.activation, W_traj=res["ann_W"].reshape(-1, n_h + 1, m),
                             V_traj=res["ann_V"].reshape(-1, n_p + 1, n_h))
    name = _save(plot_lyapunov(lyap["t"], {"V": lyap["V"], "e^T P e": lyap["e_term"], "W term": lyap["W_term"],
                                           "V term": lyap["V_term"]},
                               title="Lyapunov function, ANN only, f_test x 1 (stand-in ideal weights per segment)"),
                 Path(path))
    return {"figure": name, "fits": lyap["fits"]}


def stability_study(cfg: Config, *, models: Mapping[str, LSTMCompensator], median_label: str,
                    fig_dir: Path) -> tuple[str, dict]:
    """The Theorem-1 report for the paper's settings and for a configuration that satisfies it,
    and the Lyapunov function along the ANN-only large test."""
    exp = experiment_for_training(cfg)
    ann_cfg = cfg.controller.ann
    constants = StabilityConstants.from_config(cfg)
    comp = models[median_label]
    u_bar = comp.net.output_bound() * (2.0 if comp.zero_offset else 1.0)
    paper = analyse(exp.design, kappa=ann_cfg.kappa, k_z=ann_cfg.k_z, activation=ann_cfg.activation,
                    n_hidden=ann_cfg.n_hidden, constants=constants, u_lstm_bound=u_bar)
    ok_cfg = theorem_configuration(exp.design, ann_cfg.activation, ann_cfg.n_hidden, u_bar, constants)
    lyap = lyapunov_figure(cfg, fig_dir / "lyapunov.png")
    L = ["## Stability (Theorem 1, Remark 8, Appendix)\n",
         f"Known constants (b747 defaults, docs/stability.md): eps_N = {constants.eps_N}, W_M = {constants.W_M}, "
         f"V_M = {constants.V_M}, b_x = {constants.b_x}; C_m from the reference model and the 0.1 rad/s command.  "
         f"LSTM bound from the median model ({median_label}): u_bar = 2 (|W_fc|_F sqrt(n_h) + |b_fc|) = {u_bar:.3f} "
         "(the zero offset subtracts a second output of the same network).\n",
         "### The paper's settings (kappa = 0, k_z = 0)\n", "```", paper.text(), "```\n",
         f"### A configuration inside the theorem (kappa = {ok_cfg['kappa']}, k_z = {ok_cfg['k_z']:.3g}, "
         f"b_x = {ok_cfg['constants'].b_x:.4g})\n", "```", ok_cfg["report"].text(), "```\n",
         "The guarantee is very conservative: it needs the approximation to hold on a set of radius "
         f"{ok_cfg['constants'].b_x:.4g}, and bounds |e| by {ok_cfg['report'].e_bound:.3g}, while the errors seen in "
         "the simulations are of order 1e-2.\n",
         "### Lyapunov function along the large test\n",
         "The ideal weights are unknown; the stand-in for each uncertainty segment is the weights of an n_h = "
         f"{ann_cfg.n_hidden} network fitted offline to f on the states that segment visits "
         "(`lstmac.stability.fit_ideal_weights`).  V(t) therefore jumps at the switches; between them it decreases "
         "as the ANN adapts.\n",
         f"![lyapunov](figures/{lyap['figure']})", ""]
    data = {"paper_settings": paper.to_dict(), "theorem_configuration": {**ok_cfg["report"].to_dict(),
            "kappa": ok_cfg["kappa"], "k_z": ok_cfg["k_z"]},
            "lyapunov_fits": lyap["fits"], "u_lstm_bound": u_bar}
    return "\n".join(L), data


def theorem_configuration(design: Any, activation: str, n_hidden: int, u_bar: float | None,
                          constants: StabilityConstants) -> dict[str, Any]:
    """A configuration that meets Theorem 1: kappa = 1, k_z = 1.1 C_2, and the smallest b_x
    (rounded up) for which the lambda_min(Q) condition holds with Q = I."""
    probe = analyse(design, kappa=1.0, k_z=0.0, activation=activation, n_hidden=n_hidden, constants=constants,
                    u_lstm_bound=u_bar)
    k_z = 1.1 * probe.C2
    num = probe.e_bound * 2.0 * probe.lambda_min_Q  # kappa q_1^2 + 4 q_0
    b_x = probe.C_m + num / (2.0 * probe.lambda_min_Q)
    b_x = float(10 ** math.ceil(math.log10(b_x * 1.05)) if b_x > 0 else 1.0)
    b_x = max(b_x, constants.b_x)
    cons = StabilityConstants(eps_N=constants.eps_N, W_M=constants.W_M, V_M=constants.V_M, b_x=b_x, C_m=constants.C_m)
    rep = analyse(design, kappa=1.0, k_z=k_z, activation=activation, n_hidden=n_hidden, constants=cons,
                  u_lstm_bound=u_bar)
    return {"kappa": 1.0, "k_z": k_z, "constants": cons, "report": rep}


# --------------------------------------------------------------------- entry
def run_studies(cfg: Config, out: Path, *, ev: Evaluation, models: Mapping[str, LSTMCompensator],
                labels: Sequence[str], seed_list: Sequence[int], normalisation: Any, quick: bool, resume: bool,
                progress: bool, saturation: bool, median_label: str) -> tuple[list[str], dict[str, Any]]:
    fig_dir = out / "figures"
    sections: list[str] = []
    data: dict[str, Any] = {}
    sec, data["frequency"] = frequency_roles(ev, labels, median_label, fig_dir)
    sections.append(sec)
    if saturation:
        sec, data["saturation"] = saturation_study(cfg, out, models=models, labels=labels, seed_list=seed_list,
                                                   normalisation=normalisation, quick=quick, resume=resume,
                                                   progress=progress, fig_dir=fig_dir)
        sections.append(sec)
    sec, data["stability"] = stability_study(cfg, models=models, median_label=median_label, fig_dir=fig_dir)
    sections.append(sec)
    write_json(out / "stability.json", data["stability"])
    return sections, data
