"""Frequency roles of the ANN and the LSTM (the paper's low- versus high-frequency claim).

The energy of each adaptive control part below and above a cut-off, on the large test
without actuator limits (0-110 s): the paper says the ANN handles the slow part of f and
the LSTM the fast transients after the switches.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lstmac.core.metrics import energy_shares, welch
from lstmac.core.plots import plot_spectra, save_figure
from lstmac.core.signals import control_parts
from lstmac.core.units import display_unit
from lstmac.experiments.common import figure_block, fmt, markdown_table, median
from lstmac.paper.evaluation import Evaluation

__all__ = ["FrequencyRoles", "frequency_roles"]

#: a relative change of a share below this reads as "about the same"
CHANGE = 0.05


def _parts(res: Any) -> list[str]:
    """The adaptive control parts of a run (every CONTROL signal that is not identically zero)."""
    return [p for p in control_parts(res.roles)[1:] if np.any(np.asarray(res[p]))]


@dataclass
class FrequencyRoles:
    """Energy shares of the control parts below / above two cut-offs.

    Attributes:
        cutoff_hz: the reference model's -3 dB bandwidth from r to q.
        fastest_hz: its fastest mode (a second, higher cut-off).
        shares: row name (``"ANN only: u_ad"``, ``"seed 0: u_lstm"``...) -> ``{"cutoff" | "fastest":
            {"low", "high"}}``.
        labels: the models; ``ann_part`` / ``lstm_part`` the ANN's and the compensator's signals.
        spectra: the Welch spectra of the median model, in deg^2/Hz (figure only).
    """

    key: ClassVar[str] = "frequency"

    cutoff_hz: float
    fastest_hz: float
    shares: dict[str, dict[str, dict[str, float]]]
    labels: list[str]
    median_label: str
    ann_part: str = "u_ad"
    lstm_part: str = "u_lstm"
    spectra: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------ verdicts
    def high(self, who: str, part: str, cut: str = "cutoff") -> float:
        """The median over the models of the high-frequency share of ``part`` (``who`` = "lstm" for the
        runs with the LSTM, "ann" for the ANN only)."""
        if who == "ann":
            return self.shares[f"ANN only: {part}"][cut]["high"]
        return median([self.shares[f"{lb}: {part}"][cut]["high"] for lb in self.labels])

    @property
    def supports_claim(self) -> bool:
        """The LSTM's high-frequency share is more than twice the ANN's (beside it) at both cut-offs."""
        return all(
            self.high("lstm", self.lstm_part, c) > 2 * self.high("lstm", self.ann_part, c)
            for c in ("cutoff", "fastest")
        )

    def to_dict(self) -> dict[str, Any]:
        keys = {"cutoff": f"{self.cutoff_hz:.4f}", "fastest": f"{self.fastest_hz:.4f}"}
        return {
            "cutoff_hz": self.cutoff_hz,
            "fastest_mode_hz": self.fastest_hz,
            "shares": {name: {keys[c]: v for c, v in d.items()} for name, d in self.shares.items()},
            "supports_claim": self.supports_claim,
        }

    def plot(self, fig_dir: Path) -> dict[str, str]:
        if not self.spectra:
            return {}
        fig = plot_spectra(
            self.spectra, cutoff_hz=self.cutoff_hz, title="Welch spectra of the control parts, f_test x 1, 0-110 s"
        )
        return {"spectra": save_figure(fig, Path(fig_dir) / "spectra.png")}

    def verdict(self) -> str:
        lstm, ad = self.lstm_part, self.ann_part
        hi_lstm, hi_ad = self.high("lstm", lstm), self.high("lstm", ad)
        hi_lstm_f, hi_ad_f = self.high("lstm", lstm, "fastest"), self.high("lstm", ad, "fastest")
        hi_alone = self.high("ann", ad)
        if not self.supports_claim:
            return (
                f"The numbers **do not support** the paper's claim plainly: the LSTM's high-frequency share "
                f"({fmt(hi_lstm, 3)} at {self.cutoff_hz:.3f} Hz, {fmt(hi_lstm_f, 3)} at {self.fastest_hz:.3f} Hz) "
                f"is not more than twice the ANN's beside it ({fmt(hi_ad, 3)}, {fmt(hi_ad_f, 3)})."
            )
        if hi_lstm > 0.5:
            majority = "most of the LSTM's energy lies above the cut-off"
        else:
            majority = (
                f"most of the LSTM's energy is still below the cut-off (its output also has slow parts), but "
                f"its high-frequency share ({fmt(hi_lstm, 2)}) is {hi_lstm / max(hi_ad, 1e-12):.0f} times "
                f"the ANN's ({fmt(hi_ad, 3)})"
            )
        text = f"The numbers **support** the paper's claim, in relative terms: {majority}.  "
        if hi_ad < (1.0 - CHANGE) * hi_alone:
            text += (
                f"With the LSTM in the loop the ANN's own high-frequency share falls from {fmt(hi_alone)} "
                f"(ANN only) to {fmt(hi_ad)}"
            )
            text += (
                ": the LSTM takes over the fast transients after each switch and the ANN keeps the slow part.  "
                if hi_ad < 0.5 * hi_alone
                else ".  "
            )
        elif hi_ad > (1.0 + CHANGE) * hi_alone:
            text += (
                f"The ANN's own high-frequency share rises with the LSTM in the loop, from {fmt(hi_alone)} "
                f"(ANN only) to {fmt(hi_ad)}.  "
            )
        else:
            text += (
                f"The ANN's own high-frequency share stays about the same with the LSTM in the loop "
                f"({fmt(hi_alone)} with the ANN only, {fmt(hi_ad)} beside the LSTM).  "
            )
        return text + (
            f"The LSTM's share is more than twice the ANN's at the {self.fastest_hz:.3f} Hz cut-off too "
            f"({fmt(hi_lstm_f)} against {fmt(hi_ad_f)})."
        )

    def to_markdown(self, figures: Mapping[str, str] | None = None) -> str:
        c, f = self.cutoff_hz, self.fastest_hz
        L = [
            "## Frequency roles of the ANN and the LSTM\n",
            f"Cut-off: the -3 dB bandwidth of the reference model from r to q, **{c:.3f} Hz** "
            f"(`ClosedLoopDesign.bandwidth_hz`); as a check, also at the fastest reference-model mode, {f:.3f} Hz. "
            "Welch periodograms (scipy, 4096-sample segments, no detrending) of each signal over 0-110 s of the "
            "large test (no actuator limits).\n",
        ]
        L += markdown_table(
            ["signal", f"low share (< {c:.3f} Hz)", "high share", f"low share (< {f:.3f} Hz)", "high share"],
            [
                [
                    name,
                    fmt(v["cutoff"]["low"]),
                    fmt(v["cutoff"]["high"]),
                    fmt(v["fastest"]["low"]),
                    fmt(v["fastest"]["high"]),
                ]
                for name, v in self.shares.items()
            ],
        )
        L += ["", self.verdict(), ""]
        L += figure_block(figures, "spectra")
        return "\n".join(L)


def frequency_roles(
    ev: Evaluation, labels: Sequence[str], median_label: str, *, scale: str = "large"
) -> FrequencyRoles:
    """Energy shares of every adaptive control part on ``ev``'s large test (0-110 s)."""
    ann_only = ev.ann[scale]
    design = ann_only.design
    dt = ann_only.dt
    cutoff = design.bandwidth_hz()
    fastest = float(np.abs(design.eig_A_m).max() / (2 * np.pi))
    cuts = {"cutoff": cutoff, "fastest": fastest}

    def shares(x: np.ndarray) -> dict[str, dict[str, float]]:
        out = {}
        for name, hz in cuts.items():
            low, high = energy_shares(x[:, 0], dt, hz)
            out[name] = {"low": low, "high": high}
        return out

    rows = {f"ANN only: {p}": shares(ann_only[p]) for p in _parts(ann_only)}
    for lb in labels:
        res = ev.lstm[lb][scale]
        rows.update({f"{lb}: {p}": shares(res[p]) for p in _parts(res)})
    med = ev.lstm[median_label][scale]
    comp_parts = [p for p in _parts(med) if p not in _parts(ann_only)]
    lstm_part = comp_parts[0] if comp_parts else "u_lstm"
    factor, _ = display_unit(design.plant.input_units[0])
    spectra = {
        "u_ad, ANN only": welch(ann_only["u_ad"][:, 0] * factor, dt),
        f"u_ad, ANN + LSTM ({median_label})": welch(med["u_ad"][:, 0] * factor, dt),
        f"{lstm_part} ({median_label})": welch(med[lstm_part][:, 0] * factor, dt),
    }
    return FrequencyRoles(
        cutoff_hz=cutoff,
        fastest_hz=fastest,
        shares=rows,
        labels=list(labels),
        median_label=median_label,
        lstm_part=lstm_part,
        spectra=spectra,
    )
