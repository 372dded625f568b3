"""The ANN's high-gain sweep: F = G over a range on one schedule, the peak error and the oscillation
of u_ad at each gain (docs/benchmark.md reads it: a higher adaptation rate does not remove the
transient the compensator removes)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lstmac.config.assembly import build
from lstmac.core.metrics import energy_shares, shown
from lstmac.core.uncertainty import get_uncertainty
from lstmac.experiments.common import fmt, markdown_table
from lstmac.experiments.setup import (
    controller_config,
    run_metrics,
)

#: the metrics a row holds (each under the name of the units it is shown in: ``peak_e_y_deg``, ...)
SHOWN = ("peak_e_y", "rms_e_y", "peak_rate_u", "total_variation_u")


# ------------------------------------------------------------------ ANN high-gain sweep
@dataclass
class GainSweep:
    """The ANN with F = G on a grid: errors, actuator activity and stability, per rate."""

    rates: list[float]
    rows: list[dict[str, Any]]
    setting: str
    schedule: str
    oscillation_threshold: float
    key: str = "gain_sweep"
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def oscillation_onset(self) -> float | None:
        """The smallest rate whose high-frequency share of u_ad exceeds the threshold."""
        for row in self.rows:
            if not row["diverged"] and row["hf_share"] > self.oscillation_threshold:
                return row["rate"]
        return None

    @property
    def unstable_from(self) -> float | None:
        """The smallest rate whose run diverged or left the error bound 10x the paper rate's."""
        for row in self.rows:
            if row["unstable"]:
                return row["rate"]
        return None

    def to_dict(self) -> dict[str, Any]:
        return {
            "rates": self.rates,
            "rows": self.rows,
            "setting": self.setting,
            "schedule": self.schedule,
            "oscillation_threshold": self.oscillation_threshold,
            "oscillation_onset": self.oscillation_onset,
            "unstable_from": self.unstable_from,
        }

    def to_markdown(self) -> str:
        rows = [
            [
                f"{r['rate']:g}",
                "diverged" if r["diverged"] else fmt(r[shown("peak_e_y", r)]),
                "" if r["diverged"] else fmt(r[shown("rms_e_y", r)]),
                "" if r["diverged"] else fmt(r[shown("peak_rate_u", r)], 1),
                "" if r["diverged"] else fmt(r[shown("total_variation_u", r)], 1),
                "" if r["diverged"] else fmt(r["hf_share"]),
            ]
            for r in self.rows
        ]
        onset, unst = self.oscillation_onset, self.unstable_from
        lines = [
            f"ANN with F = G on {self.schedule}, {self.setting} setting (0-60 s):",
            "",
            *markdown_table(
                ["F = G", "peak e_y", "RMS e_y", "peak abs du/dt", "total variation u", "high-frequency share of u_ad"],
                rows,
            ),
            "",
            f"Oscillation (high-frequency share of u_ad above {self.oscillation_threshold:g}) starts at F = G = "
            + (f"{onset:g}" if onset is not None else "none of the rates")
            + "; the loop is unstable from "
            + (f"F = G = {unst:g}" if unst is not None else "none of the rates")
            + ".",
        ]
        return "\n".join(lines)


def gain_sweep(
    rates: Sequence[float] = (1, 3, 10, 30, 100, 300, 1000, 3000, 10000, 30000, 100000),
    *,
    plant: str = "b747",
    setting: str = "ideal",
    schedule: str = "paper-test",
    scale: float = 1.0,
    duration: float = 60.0,
    dt: float = 0.01,
    cutoff_hz: float = 1.0,
    threshold: float = 0.05,
) -> GainSweep:
    """Run the ANN with F = G = each rate (see :class:`GainSweep`).

    Oscillation is measured by the share of u_ad's energy above ``cutoff_hz`` (Welch; 1 Hz
    is five times the b747 reference model's bandwidth): it starts where that share passes
    ``threshold`` (5 %; 0.1 % at the paper's F = G = 10).  A run is unstable when it
    diverges or its peak error exceeds 10 times that at F = G = 10.
    """
    rows = []
    for rate in rates:
        cfg = controller_config(
            plant, "ann", setting, tuned={"ann": {"ann": {"F": float(rate), "G": float(rate)}}}, dt=dt
        )
        exp = build(cfg)
        unc = get_uncertainty(schedule, exp.plant.state_names, scale=scale, m=exp.plant.m)
        recs, _ = exp.simulator.rollout(
            unc, duration=duration, seeds=[0], record=("x", "x_m", "u", "u_ad", "rate_sat"), check=False
        )
        met = run_metrics(recs, np.array([-1]), design=exp.design, dt=dt)
        diverged = bool(met["diverged"][0]) or not np.all(np.isfinite(recs["u_ad"]))
        hf = math.nan if diverged else float(energy_shares(recs["u_ad"][:, 0], dt, cutoff_hz)[1])
        rows.append(
            {
                "rate": float(rate),
                "diverged": diverged,
                **{k: float(met[k][0]) for k in (shown(m, met) for m in SHOWN)},
                "hf_share": hf,
            }
        )
    ref = next((r[shown("peak_e_y", r)] for r in rows if r["rate"] == 10.0 and not r["diverged"]), None)
    for r in rows:
        r["unstable"] = bool(r["diverged"] or (ref is not None and r[shown("peak_e_y", r)] > 10 * ref))
    return GainSweep([float(r) for r in rates], rows, setting, f"{schedule} x {scale:g}", threshold)
