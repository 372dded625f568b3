"""The saturation study (paper Section IV-C, Figs 10-12), read against the perfect-knowledge canceller.

:func:`saturation_study` fine-tunes the rate-informed LSTM of each seed under the
elevator limits (warm start from the LSTM trained without limits: the training chain's limits
stage, :func:`lstmac.experiments.chain.recipe_stage`) and runs f_test x 1
with those limits for: the ANN only, the LSTMs trained without saturation information,
the rate-informed LSTMs, the same networks with their u_r input weights zeroed (an
ablation), and the oracle ``u = -K x - f(x, t)`` with the true f, through the same
actuator and with the same seed (docs/method.md section 3: read every controller against it).

The oracle is a reference, not a proven bound: it cancels f as fast as the rate limit
allows, it does not minimise the peak, so a ratio a little below 1 is possible.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lstmac.config import Config
from lstmac.controllers import Compensator
from lstmac.core.actuator import SaturatingActuator
from lstmac.core.plots import plot_errors, plot_lstm_contribution, plot_tracking, save_figure
from lstmac.core.units import RAD2DEG
from lstmac.experiments.chain import recipe_stage
from lstmac.experiments.common import (
    attribution_sentence,
    change_phrase,
    figure_block,
    fmt,
    fmt_g,
    markdown_table,
    median,
    ratio,
    ratio_phrase,
)
from lstmac.paper.evaluation import evaluate_models, oscillation_count
from lstmac.store.model import load_model
from lstmac.training.normalisation import Normalisation
from lstmac.training.runs import experiment_for_training

__all__ = ["SaturationStudy", "saturation_study", "GROUPS", "ORACLE", "METRICS"]

ORACLE = "oracle"
#: the rows of the study, in table order (keys of ``table`` and ``switch_peaks``)
GROUPS = ("ANN only", "no saturation info", "rate-informed", "rate-informed, u_r zeroed", ORACLE)
COLUMNS = {
    "ANN only": "ANN only",
    "no saturation info": "LSTM, no saturation info",
    "rate-informed": "rate-informed LSTM",
    "rate-informed, u_r zeroed": "rate-informed, u_r zeroed",
    ORACLE: "oracle (perfect knowledge)",
}
LSTM_GROUPS = GROUPS[1:4]
METRICS = {
    "peak_e_q_deg": "peak abs(e_q) [deg/s]",
    "rms_e_q_deg": "RMS e_q [deg/s]",
    "peak_e_alpha_deg": "peak abs(e_alpha) [deg]",
    "total_variation_u_deg": "total variation of u [deg]",
    "frac_rate_sat": "time in rate saturation",
    "frac_mag_sat": "time in magnitude saturation",
    "peak_rate_u_deg": "peak abs(du/dt) [deg/s]",
}
#: the paper's Fig. 12 level (docs/method.md section 3)
TARGET = {"peak_e_q_deg": 0.5, "peak_e_alpha_deg": 0.2}


@dataclass
class SaturationStudy:
    """The saturation study's numbers (medians over the seeds, f_test x 1 with limits, 0-60 s).

    Attributes:
        table: group (:data:`GROUPS`) -> metric (:data:`METRICS`) -> value; the LSTM groups
            also hold ``per_seed`` (member -> metric -> value).
        switch_times: the switches inside 0-60 s.
        switch_peaks: group -> peak |e_q| after each switch [deg/s] (medians for the LSTM groups).
        ratio_floor: the 2 % settling band of e_q [deg/s]; a ratio to the oracle is given only
            where the oracle's peak is above it (below, both are at the level of the band).
        u_r_weight_norm: label -> norm of the u_r input weights of the kept rate-informed network.
        oscillations: figure run -> sign changes above the band after each switch.
        training: the fine-tuning: seeds, episodes, scales, best episode / score, seconds.
        limits: the elevator limits [deg, deg/s]: ``u_min``, ``u_max``, ``rate_max``.
        runs: the median-seed runs behind Figs 10-12 (not in ``to_dict``).
        zoom: the zoom panel of Figs 10-12 (the 34 s switch; the main panels show 0-60 s).
    """

    key: ClassVar[str] = "saturation"

    table: dict[str, dict[str, Any]]
    switch_times: list[float]
    switch_peaks: dict[str, list[float]]
    ratio_floor: float
    u_r_weight_norm: dict[str, float]
    oscillations: dict[str, list[int]]
    training: dict[str, Any]
    limits: dict[str, float]
    runs: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    zoom: tuple[float, float] = (33.5, 36.0)

    # ------------------------------------------------------------ derived numbers
    def peak_ratio(self, group: str, metric: str = "peak_e_q_deg") -> float | None:
        """A group's (median) metric over the oracle's."""
        return ratio(self.table[group][metric], self.table[ORACLE][metric])

    def per_seed_ratios(self, group: str, metric: str = "peak_e_q_deg") -> dict[str, float | None]:
        ref = self.table[ORACLE][metric]
        return {mb: ratio(v[metric], ref) for mb, v in self.table[group].get("per_seed", {}).items()}

    @property
    def switch_ratios(self) -> dict[str, list[float | None]]:
        """Group -> peak after each switch over the oracle's (None where the oracle's peak is within the band)."""
        ref = self.switch_peaks[ORACLE]
        return {
            g: [ratio(v, o, floor=self.ratio_floor) for v, o in zip(vals, ref)]
            for g, vals in self.switch_peaks.items()
            if g != ORACLE
        }

    @property
    def target_fig12(self) -> bool:
        r = self.table["rate-informed"]
        return bool(r["peak_e_q_deg"] <= TARGET["peak_e_q_deg"] and r["peak_e_alpha_deg"] <= TARGET["peak_e_alpha_deg"])

    @property
    def oracle_target_fig12(self) -> bool:
        o = self.table[ORACLE]
        return bool(
            round(o["peak_e_q_deg"], 3) <= TARGET["peak_e_q_deg"]
            and round(o["peak_e_alpha_deg"], 3) <= TARGET["peak_e_alpha_deg"]
        )

    @property
    def total_variation_lower(self) -> bool:
        return bool(
            self.table["rate-informed"]["total_variation_u_deg"]
            < self.table["no saturation info"]["total_variation_u_deg"]
        )

    @property
    def rate_saturation_lower(self) -> bool:
        return bool(self.table["rate-informed"]["frac_rate_sat"] < self.table["no saturation info"]["frac_rate_sat"])

    def to_dict(self) -> dict[str, Any]:
        ratios = {g: {"median": self.peak_ratio(g), "per_seed": self.per_seed_ratios(g)} for g in GROUPS[:4]}
        return {
            "table": self.table,
            "switch_peaks": self.switch_peaks,
            "switch_times": self.switch_times,
            "peak_e_q_ratio_to_oracle": ratios,
            "switch_ratios_to_oracle": self.switch_ratios,
            "switch_ratio_floor_deg": self.ratio_floor,
            "target_fig12": self.target_fig12,
            "oracle_reaches_fig12": self.oracle_target_fig12,
            "total_variation_lower": self.total_variation_lower,
            "rate_saturation_lower": self.rate_saturation_lower,
            "oscillations": self.oscillations,
            "u_r_weight_norm": self.u_r_weight_norm,
            "training": self.training,
            "limits": self.limits,
            "zoom": list(self.zoom),
        }

    # ------------------------------------------------------------ figures
    def plot(self, fig_dir: Path) -> dict[str, str]:
        """Figs 10-12 for the median seed of each group (0-60 s, zoom panel on the 34 s switch)."""
        need = ("LSTM, no saturation info", "rate-informed LSTM")
        if not all(k in self.runs for k in need):
            return {}
        fig_dir = Path(fig_dir)
        pair = {k: self.runs[k] for k in need}
        win = (0.0, 60.0)
        return {
            "fig10": save_figure(
                plot_lstm_contribution(
                    pair, window=win, zoom=self.zoom, title="Fig. 10: total control and LSTM contribution, with limits"
                ),
                fig_dir / "saturation_controls.png",
            ),
            "fig11": save_figure(
                plot_tracking(self.runs, window=win, zoom=self.zoom, title="Fig. 11: tracking with limits"),
                fig_dir / "saturation_tracking.png",
            ),
            "fig12": save_figure(
                plot_errors(self.runs, window=win, zoom=self.zoom, title="Fig. 12: errors with limits"),
                fig_dir / "saturation_errors.png",
            ),
        }

    # ------------------------------------------------------------ prose
    def oracle_sentence(self) -> str:
        o = self.table[ORACLE]
        peaks = self.switch_peaks[ORACLE]
        worst = int(np.argmax(peaks)) if peaks else None
        where = f" after the {self.switch_times[worst]:g} s switch" if worst is not None else ""
        level = TARGET["peak_e_q_deg"]
        if round(o["peak_e_q_deg"], 3) > level:
            verdict = (
                f"above the paper's Fig. 12 level of {level:g} deg/s: even perfect cancellation of f through "
                "these limits does not reach that level"
            )
        else:
            verdict = (
                f"within the paper's Fig. 12 level of {level:g} deg/s: perfect cancellation through these "
                "limits reaches it"
            )
        return (
            f"The oracle (the true f, the same elevator limits and seed) peaks at {fmt(o['peak_e_q_deg'])} deg/s"
            f"{where} (RMS e_q {fmt(o['rms_e_q_deg'])} deg/s, peak abs(e_alpha) {fmt(o['peak_e_alpha_deg'])} deg), "
            f"{verdict}."
        )

    def ratio_sentence(self) -> str:
        parts = []
        for g in GROUPS[:4]:
            r = self.peak_ratio(g)
            parts.append(f"{COLUMNS[g]} {fmt(r, 2)} ({ratio_phrase(r, 'it')})")
        return "Peak abs(e_q) over the oracle's (medians): " + "; ".join(parts) + "."

    def informed_sentence(self) -> str:
        g = "rate-informed"
        seeds = [v for v in self.per_seed_ratios(g).values() if v is not None]
        sw = [(t, v) for t, v in zip(self.switch_times, self.switch_ratios[g]) if v is not None]
        versus = ratio_phrase(self.peak_ratio(g), "the oracle's")
        text = f"Rate-informed LSTM against the oracle: peak abs(e_q) {versus}"
        if seeds:
            text += f" (seeds {fmt(min(seeds), 2)}-{fmt(max(seeds), 2)} times the oracle's)"
        if sw:
            lo, hi = min(sw, key=lambda p: p[1]), max(sw, key=lambda p: p[1])
            text += (
                f"; after the switches where the oracle's peak exceeds the {fmt(self.ratio_floor)} deg/s band, "
                f"from {fmt(lo[1], 2)} times its peak ({lo[0]:g} s) to {fmt(hi[1], 2)} times ({hi[0]:g} s)"
            )
        return text + "."

    def flag_sentence(self) -> str:
        r, z, n = (self.table[g] for g in ("rate-informed", "rate-informed, u_r zeroed", "no saturation info"))
        effect = (
            f"What the flag itself does (rate-informed against the same networks with u_r zeroed): it "
            f"{change_phrase(z['total_variation_u_deg'], r['total_variation_u_deg'], 'the total variation of u', unit='deg', d=1)}, "
            f"{change_phrase(z['frac_rate_sat'], r['frac_rate_sat'], 'the time in rate saturation', d=4)} and "
            f"{change_phrase(z['peak_e_q_deg'], r['peak_e_q_deg'], 'the peak abs(e_q)', unit='deg/s')}."
        )
        share = attribution_sentence(
            n["total_variation_u_deg"], z["total_variation_u_deg"], r["total_variation_u_deg"], "total variation of u"
        )
        return f"{effect}  {share}"

    def to_markdown(self, figures: Mapping[str, str] | None = None) -> str:
        tr, lim = self.training, self.limits
        r, n = self.table["rate-informed"], self.table["no saturation info"]
        L = [
            "## Saturation study (paper Section IV-C)\n",
            f"All controllers run f_test x 1 with the elevator limits ({lim['u_max']:+.0f}/{lim['u_min']:.0f} deg, "
            f"+-{lim['rate_max']:.0f} deg/s).  *No saturation info*: the LSTMs of the main study (trained without "
            "limits, 3 inputs).  *Rate-informed*: the same LSTMs, warm-started with a zero-weight 4th input u_r (the "
            f"rate-saturation flag) and trained {tr['episodes']} more episodes with the limits (f_train scales "
            f"{tr['scales']}: the paper's 0.2 / 2 make the aircraft depart under these limits, see "
            "docs/saturation.md).  *u_r zeroed*: an ablation, the rate-informed networks with their u_r input "
            "weights set to zero, to show what the flag itself does.  *Oracle*: the perfect-knowledge canceller "
            "u = -K x - f(x, t) with the true f, through the same limits and with the same seed; it is the "
            "reference every row is read against (it still has to slew the elevator at the rate limit after each "
            "jump of f; it cancels f rather than minimising the peak, so it is not a proven floor).  Medians over "
            "the seeds, 0-60 s.\n",
        ]
        rows = [[name, *(fmt_g(self.table[g][k]) for g in GROUPS)] for k, name in METRICS.items()]
        rows.append(["peak abs(e_q) / oracle's", *(fmt(self.peak_ratio(g), 2) for g in GROUPS[:4]), "1"])
        L += markdown_table(["metric", *(COLUMNS[g] for g in GROUPS)], rows)
        L += [
            "",
            "Norm of the u_r input weights of the kept rate-informed networks: "
            + ", ".join(f"{lb} {v:.3f}" for lb, v in self.u_r_weight_norm.items())
            + f" (best-validation episodes {tr['best_episode']}; the kept model is chosen after the k_lstm ramp).",
            "",
            "Peak abs(e_q) after each switch [deg/s] (medians):",
            "",
        ]
        times = [f"{t:g}" for t in self.switch_times]
        L += markdown_table(
            ["switch t [s]", *times],
            [[COLUMNS[g], *(fmt(v) for v in self.switch_peaks[g])] for g in GROUPS if g in self.switch_peaks],
        )
        L += [
            "",
            f"The same over the oracle's peak (n/a where the oracle's peak is within the 2 % settling band, "
            f"{fmt(self.ratio_floor)} deg/s: there both errors are at the level of the band):",
            "",
        ]
        L += markdown_table(
            ["switch t [s]", *times],
            [[COLUMNS[g], *(fmt(v, 2) for v in vals)] for g, vals in self.switch_ratios.items()],
        )
        tv_r, tv_n = r["total_variation_u_deg"], n["total_variation_u_deg"]
        L += [
            "",
            f"- {self.oracle_sentence()}",
            f"- Rate-informed LSTM at the paper's Fig. 12 level (peak abs(e_q) <= {TARGET['peak_e_q_deg']:g} deg/s, "
            f"peak abs(e_alpha) <= {TARGET['peak_e_alpha_deg']:g} deg, median): "
            f"**{'yes' if self.target_fig12 else 'no'}** ({fmt(r['peak_e_q_deg'])} deg/s, "
            f"{fmt(r['peak_e_alpha_deg'])} deg).",
            f"- {self.ratio_sentence()}",
            f"- {self.informed_sentence()}",
            f"- Total variation of the applied u, rate-informed vs no info: {fmt(tv_r, 1)} vs {fmt(tv_n, 1)} deg: "
            f"**{'lower' if self.total_variation_lower else 'not lower'}**.",
            f"- Time in rate saturation, rate-informed vs no info: {fmt(r['frac_rate_sat'], 4)} vs "
            f"{fmt(n['frac_rate_sat'], 4)}: **{'lower' if self.rate_saturation_lower else 'not lower'}**.",
            f"- {self.flag_sentence()}",
            "- Oscillation counts after the switches (sign changes above the 2 % band): "
            + "; ".join(f"{k}: {sum(v)}" for k, v in self.oscillations.items()),
            "",
        ]
        for key, title in (
            ("fig10", "Fig. 10: control signals with and without rate-limit information"),
            ("fig11", "Fig. 11: tracking"),
            ("fig12", "Fig. 12: tracking errors"),
        ):
            L += figure_block(figures, key, title)
        return "\n".join(L)


# ------------------------------------------------------------------ compute
def saturation_study(
    cfg: Config,
    out: Path,
    *,
    models: Mapping[str, Compensator],
    labels: Sequence[str],
    seed_list: Sequence[int],
    normalisation: Normalisation | None,
    resume: bool = False,
    progress: bool = True,
    train_overrides: Mapping[str, Any] | None = None,
) -> SaturationStudy:
    """Fine-tune the rate-informed LSTMs under the limits, then compare on f_test x 1 with the limits.

    Arguments:
        cfg: the main study's config (its seed, plant, baseline and ANN are used).
        out: the output folder (the fine-tuning writes ``out/train_rate_info``).
        models: label -> the main study's compensator, one per seed in ``seed_list``.
        normalisation: the main study's normalisation constants (shared by both LSTMs).
        train_overrides: ``[train]`` settings over ``experiments/train_saturation.toml``
            (``lstmac reproduce --quick`` passes its small budget).
    """
    # the training chain's limits stage over the main study's models: the main study's loop (plant,
    # baseline, ANN), seed, network size and precision, with the limits of the saturation preset
    out = Path(out)
    scfg, run, _ = recipe_stage(
        cfg,
        "train_saturation",
        out / "train_rate_info",
        seeds=seed_list,
        normalisation=normalisation,
        init_from=[models[lb].net for lb in labels],
        train=train_overrides,
        keep_controller=True,
        resume=resume,
        progress=progress,
    )
    exp = experiment_for_training(scfg)
    actuator = exp.actuator
    if not isinstance(actuator, SaturatingActuator):
        actuator = SaturatingActuator.from_limits(exp.plant.limits)
    n_err = exp.design.n
    rate_models = {
        lb: load_model(d, design=exp.design, dt=scfg.simulation.dt).component for lb, d in zip(labels, run.model_dirs)
    }
    flag_norm = {lb: float(np.linalg.norm(np.asarray(c.net.input_weight)[:, n_err:])) for lb, c in rate_models.items()}
    # ablation: the same rate-informed networks with their u_r input weights set to zero
    blind = {
        lb: c.with_network(c.net.with_input_weights(c.net.input_weight.at[:, n_err:].set(0.0)))
        for lb, c in rate_models.items()
    }
    members = {
        "no saturation info": {f"no saturation info {lb}": models[lb] for lb in labels},
        "rate-informed": {f"rate-informed {lb}": rate_models[lb] for lb in labels},
        "rate-informed, u_r zeroed": {f"u_r zeroed {lb}": blind[lb] for lb in labels},
    }
    ev = evaluate_models(
        exp.design,
        exp.components[0],
        {k: v for d in members.values() for k, v in d.items()},
        actuator=actuator,
        scales={"large": 1.0},
        seed=cfg.seed,
        dt=scfg.simulation.dt,
        oracle=True,
    )
    win = ev.metrics["large"]["windows"]["0-60"]
    table: dict[str, dict[str, Any]] = {"ANN only": {k: win["ann"][k] for k in METRICS}}
    switch_peaks = {"ANN only": [sw["peak_e_q_deg"] for sw in win["ann_switches"]]}
    for g, mbs in members.items():
        table[g] = {k: median([win["lstm"][mb][k] for mb in mbs]) for k in METRICS}
        table[g]["per_seed"] = {mb: {k: win["lstm"][mb][k] for k in METRICS} for mb in mbs}
        switch_peaks[g] = np.median(
            [[sw["peak_e_q_deg"] for sw in win["lstm"][mb]["switches"]] for mb in mbs], axis=0
        ).tolist()
    table[ORACLE] = {k: win["oracle"][k] for k in METRICS}
    switch_peaks[ORACLE] = [sw["peak_e_q_deg"] for sw in win["oracle"]["switches"]]
    band = win["oracle"]["settling_band"]
    floor = float(band[exp.plant.output_names[0]]) * RAD2DEG

    def median_member(g: str) -> str:
        mbs = sorted(members[g], key=lambda mb: win["lstm"][mb]["peak_e_q_deg"])
        return mbs[len(mbs) // 2]

    runs = {
        "ANN only": ev.ann["large"],
        "LSTM, no saturation info": ev.lstm[median_member("no saturation info")]["large"],
        "rate-informed LSTM": ev.lstm[median_member("rate-informed")]["large"],
        COLUMNS[ORACLE]: ev.oracle["large"],
    }
    limits = {name: float(np.asarray(getattr(actuator, name))[0]) * RAD2DEG for name in ("u_min", "u_max", "rate_max")}
    training = {
        "seeds": list(seed_list),
        "episodes": scfg.train.episodes,
        "scales": list(scfg.train.scales),
        "best_val_score": run.best_score,
        "best_episode": run.best_episode,
        "seconds": run.seconds,
    }
    return SaturationStudy(
        table=table,
        switch_times=[float(sw["t"]) for sw in win["ann_switches"]],
        switch_peaks=switch_peaks,
        ratio_floor=floor,
        u_r_weight_norm=flag_norm,
        oscillations={name: oscillation_count(res) for name, res in runs.items()},
        training=training,
        limits=limits,
        runs=runs,
    )
