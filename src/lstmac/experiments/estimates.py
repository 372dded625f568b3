"""The estimate of f after the largest switches: a learned compensator against ``indi`` and L1.

Each controller runs on one schedule (paper-test x 1 in the real setting by default) at its tuned values;
what it holds as the uncertainty at each sample is its *estimate*: the loop's ``f_hat`` (the sum of the
ESTIMATE signals: ``indi``'s residual, L1's sigma, the ANN's output) minus the compensator's output where
the loop has one (``u_lstm`` cancels what the base law has not, so the loop cancels ``f_hat - u_lstm``;
over the LQR alone, ``-u_lstm``).  The switches are ranked by the jump of the true f at them, and the
picture shows f and every estimate from shortly before to shortly after each of the largest.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lstmac._errors import ConfigError
from lstmac.config.assembly import build, default_duration
from lstmac.controllers.registry import model_kinds, parse_kind
from lstmac.core.uncertainty import get_uncertainty
from lstmac.experiments.benchmark_result import shown_unit
from lstmac.experiments.setup import controller_config
from lstmac.experiments.tuned import tuned_tables

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["EstimateResult", "SwitchPeaks", "estimates_after_switches", "peaks_after_switches"]


@dataclass
class EstimateResult:
    """f and each controller's estimate of it around the largest switches of one run."""

    plant: str
    setting: str
    schedule: str
    t: np.ndarray  # (N + 1,) s
    f: np.ndarray  # (N + 1,) the true f (the first input's)
    estimates: dict[str, np.ndarray]  # label -> (N + 1,)
    switches: list[float]  # the switch times shown, the largest jump first
    window: tuple[float, float]  # seconds before and after each switch

    def lags(self, threshold: float = 0.5, smooth: float = 0.1) -> dict[str, list[float | None]]:
        """Per controller and switch, the time after the switch at which its estimate has covered
        ``threshold`` of the jump: the first sample from which the mean of the estimate over the next
        ``smooth`` seconds has moved that far from its mean over the ``smooth`` seconds before the switch
        (a noisy estimate does not cover a jump by one sample of noise); None if not within the window."""
        out: dict[str, list[float | None]] = {}
        dt = float(self.t[1] - self.t[0])
        w = max(1, int(round(smooth / dt)))
        for label, est in self.estimates.items():
            row: list[float | None] = []
            for ts in self.switches:
                k = int(round(ts / dt))
                jump = self.f[min(k + 1, len(self.f) - 1)] - self.f[max(k - 1, 0)]
                end = min(len(self.t), k + int(round(self.window[1] / dt)) + 1)
                level = float(np.mean(est[max(k - w, 0) : k]))
                ahead = np.convolve(est[k : end + w], np.ones(w) / w, mode="valid")[: end - k]
                hit = np.nonzero((ahead - level) * np.sign(jump) >= threshold * abs(jump))[0]
                row.append(float(hit[0] * dt) if hit.size else None)
            out[label] = row
        return out

    def to_markdown(self, threshold: float = 0.5) -> str:
        lags = self.lags(threshold)
        head = "| controller | " + " | ".join(f"switch at {ts:g} s" for ts in self.switches) + " |"
        lines = [
            f"Time after each switch (s) at which the estimate (its 0.1-s mean) has covered {threshold:.0%} of the jump of f "
            f"({self.plant}, {self.schedule}, {self.setting} setting; '-' not within {self.window[1]:g} s):",
            "",
            head,
            "| --- |" + " --- |" * len(self.switches),
        ]
        for label, row in lags.items():
            lines.append(f"| `{label}` | " + " | ".join("-" if v is None else f"{v:.2f}" for v in row) + " |")
        return "\n".join(lines) + "\n"

    def plot(self, path: str | Path | None = None) -> Figure:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(self.switches), figsize=(4.2 * len(self.switches), 3.4), squeeze=False)
        for ax, ts in zip(axes[0], self.switches):
            sel = (self.t >= ts - self.window[0]) & (self.t <= ts + self.window[1])
            ax.plot(self.t[sel] - ts, self.f[sel], "k-", lw=2.0, label="f (true)")
            for label, est in self.estimates.items():
                ax.plot(self.t[sel] - ts, est[sel], lw=1.2, label=label)
            ax.axvline(0.0, color="0.6", lw=0.8, ls=":")
            ax.set_xlabel(f"t - {ts:g} s")
            ax.set_title(f"switch at {ts:g} s")
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("f and its estimates (input units)")
        axes[0][-1].legend(fontsize=8, loc="best")
        fig.suptitle(f"{self.plant}, {self.schedule}, {self.setting}: the estimate of f after the largest switches")
        fig.tight_layout()
        if path is not None:
            from lstmac.core.plots import save_figure

            save_figure(fig, Path(path))
        return fig


def estimates_after_switches(
    controllers: Sequence[str],
    *,
    plant: str = "b747",
    setting: str = "real",
    schedule: str = "paper-test",
    scale: float = 1.0,
    models: Mapping[str, str] | None = None,
    switches: int = 3,
    window: tuple[float, float] = (0.2, 1.0),
    seed: int = 0,
) -> EstimateResult:
    """Run each controller once on a schedule and keep f and its estimate (see the module docstring).

    Arguments:
        controllers: the controller kinds (``lstm``, ``indi``, ``l1``, ...); the peers at the package's
            tuned values of the plant and setting.
        plant, setting, schedule, scale: the run.
        models: ``{compensator kind: model folder}`` for the learned kinds.
        switches: how many of the largest switches to show.
        window: seconds before and after each switch.
        seed: the run's seed (the sensor noise, the ANN's start).

    Returns:
        An :class:`EstimateResult` (``.plot()``, ``.to_markdown()``, ``.lags()``).
    """
    if not controllers:
        raise ConfigError("give at least one controller")
    if int(switches) < 1:
        raise ConfigError(f"switches must be at least 1, got {switches}")
    tuned = tuned_tables(plant, setting)
    estimates: dict[str, np.ndarray] = {}
    t = f = None
    unc = None
    for kind in controllers:
        comps = parse_kind(kind)
        cfg = controller_config(plant, kind, setting, tuned=tuned, models=models, seed=seed)
        exp = build(cfg)
        if unc is None:
            unc = get_uncertainty(schedule, exp.plant.state_names, scale=scale, m=exp.plant.m)
        res = exp.simulator.run(unc, duration=default_duration(unc), seed=seed)
        sig = res.signals
        est = np.asarray(sig["f_hat"])[:, 0].copy()
        for comp in comps:
            if comp in model_kinds():
                est = est - np.asarray(sig[f"u_{comp}"])[:, 0]
        estimates[kind] = est
        if t is None:
            t, f = np.asarray(sig["t"]), np.asarray(sig["f"])[:, 0]
    assert t is not None and f is not None and unc is not None
    dt = float(t[1] - t[0])
    starts = [float(s) for s in unc.switch_times if 0 < float(s) < float(t[-1])]
    jumps = []
    for ts in starts:
        k = int(round(ts / dt))
        jumps.append((abs(f[min(k + 1, len(f) - 1)] - f[max(k - 1, 0)]), ts))
    chosen = [ts for _, ts in sorted(jumps, reverse=True)[: int(switches)]]
    return EstimateResult(plant, setting, unc.name, t, f, estimates, chosen, (float(window[0]), float(window[1])))


@dataclass
class SwitchPeaks:
    """The peak output error after each switch of one schedule, per controller (a learned row: the median
    over its models), read against a reference row (``mpc-measured``, the measured limit)."""

    plant: str
    setting: str
    schedule: str
    output: str  # the output's name and unit, e.g. "e_q (deg/s)"
    switches: list[float]  # the switch times, in order
    peaks: dict[str, list[float]]  # label -> peak |e_y| after each switch, in the output's display unit
    reference: str | None

    def to_markdown(self) -> str:
        """One row per controller: each switch's peak [x the reference's], and the largest."""
        ref = self.peaks.get(self.reference) if self.reference else None
        head = "| controller | " + " | ".join(f"{ts:g} s" for ts in self.switches) + " | largest |"
        lines = [
            f"Peak {self.output} after each switch ({self.plant}, {self.schedule}, {self.setting} setting"
            + (f"; [x `{self.reference}`'s after the same switch]" if ref else "")
            + "):",
            "",
            head,
            "| --- |" + " --- |" * (len(self.switches) + 1),
        ]
        for label, row in self.peaks.items():
            cells = []
            for i, v in enumerate(row):
                cells.append(
                    f"{v:.3f}" + (f" [{v / ref[i]:.2f}]" if ref and label != self.reference and ref[i] > 0 else "")
                )
            top = max(row) if row else float("nan")
            big = f"{top:.3f}" + (f" [{top / max(ref):.2f}]" if ref and label != self.reference else "")
            lines.append(f"| `{label}` | " + " | ".join(cells) + f" | {big} |")
        return "\n".join(lines) + "\n"


def peaks_after_switches(
    controllers: Sequence[str],
    *,
    plant: str = "b747",
    setting: str = "real",
    schedule: str = "paper-test",
    scale: float = 1.0,
    models: Mapping[str, Sequence[str]] | None = None,
    reference: str | None = "mpc-measured",
    horizon: float = 0.25,
    seed: int = 0,
) -> SwitchPeaks:
    """Run each controller once on a schedule (a learned one once per model) and keep its peak output error
    after each switch (:func:`lstmac.core.metrics`' per-switch peaks).

    Arguments:
        controllers: the controller kinds; the peers at the package's tuned values of the plant and setting,
            the receding-horizon bounds at ``horizon``.
        plant, setting, schedule, scale: the run.
        models: ``{compensator kind: [model folders]}`` for the learned kinds (the row: the median over them).
        reference: the row the others are read against (one of ``controllers``), or None.
        horizon: the ``mpc`` bounds' horizon (s), as a campaign's ``mpc_horizon``.
        seed: the run's seed (the sensor noise, the ANN's start).

    Returns:
        A :class:`SwitchPeaks` (``.to_markdown()``).
    """
    from lstmac.experiments.campaign import bound_values

    if not controllers:
        raise ConfigError("give at least one controller")
    if reference is not None and reference not in controllers:
        raise ConfigError(f"the reference {reference!r} is not among the controllers {list(controllers)}")
    tuned = {**tuned_tables(plant, setting), **bound_values(plant, horizon)}
    peaks: dict[str, list[float]] = {}
    times: list[float] = []
    output = ""
    for kind in controllers:
        learned = [c for c in parse_kind(kind) if c in model_kinds()]
        folders = list((models or {}).get(learned[0], [])) if learned else [None]
        if learned and not folders:
            raise ConfigError(f"{kind} needs a model: give models={{'{learned[0]}': [folders]}}")
        rows = []
        for folder in folders:
            member = None if folder is None else {learned[0]: str(folder)}
            exp = build(controller_config(plant, kind, setting, tuned=tuned, models=member, seed=seed))
            unc = get_uncertainty(schedule, exp.plant.state_names, scale=scale, m=exp.plant.m)
            res = exp.simulator.run(unc, duration=default_duration(unc), seed=seed)
            switches = res.metrics()["switches"]
            key = next(k for k in switches[0] if k.startswith("peak_e_") and k.endswith("_deg")) if switches else ""
            key = key or next(k for k in switches[0] if k.startswith("peak_e_"))
            pl = exp.plant
            unit = shown_unit(pl.state_units[int(np.argmax(np.abs(pl.C_p[:, 0])))])
            output = f"{key[len('peak_') :].removesuffix('_deg')} ({unit})"
            times = [float(sw["t"]) for sw in switches]
            rows.append([float(sw[key]) for sw in switches])
        peaks[kind] = [float(v) for v in np.median(np.asarray(rows), axis=0)]
    return SwitchPeaks(plant, setting, f"{schedule} x {scale:g}", output, times, peaks, reference)
