"""Figures in the style of the paper's Figs 4-12 (matplotlib; computation lives elsewhere).

Every function takes a mapping ``{label: SimulationResult}`` so that ANN only,
ANN + LSTM and other variants are drawn on the same axes, converts angles to
degrees, and can add a zoomed inset (``zoom=(t0, t1)``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lstmac.core.signals import control_parts
from lstmac.core.units import display_unit
from lstmac.store.io import atomic_write

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: A simulation result as the plots read it (``lstmac.SimulationResult``): ``.t``,
#: ``.signals``, ``.design``, ``.roles``, ``.reference``, ``.uncertainty``.
SimulationResult = Any

__all__ = [
    "save_figure",
    "plot_tracking",
    "plot_errors",
    "plot_controls",
    "plot_lstm_contribution",
    "plot_spectra",
    "plot_learning_curves",
    "plot_lyapunov",
]

PART_LABELS = {
    "u_bl": r"$u_{bl}$",
    "u_ad": r"$u_{ad}$",
    "u_lstm": r"$u_{lstm}$",
    "v": r"$v$",
    "u_oracle": r"$u_{oracle}$",
    "u": r"$u$ (applied)",
}
_deg = display_unit


class _Pyplot:
    """``matplotlib.pyplot``, imported on first use: a run that draws nothing (a CLI call, a
    training subprocess) does not pay its 0.6 s import."""

    def __getattr__(self, name: str) -> Any:
        import matplotlib.pyplot

        return getattr(matplotlib.pyplot, name)


plt: Any = _Pyplot()


def save_figure(fig: Figure, path: str | Path, *, dpi: int = 110) -> str:
    """Write a figure as PNG atomically, close it, and return the file name (the one place figures are saved)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=dpi), mode="wb")
    plt.close(fig)
    return path.name


def _part_label(name: str) -> str:
    return PART_LABELS.get(name, name)


def _window(res: SimulationResult, window: tuple[float, float] | None) -> np.ndarray:
    t = res.t
    if window is None:
        return np.ones_like(t, dtype=bool)
    return (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)


def _grid(rows: int, zoom: tuple[float, float] | None, height: float) -> tuple[Any, Any, list[Any | None]]:
    """A figure with one main axis per row and, with ``zoom``, a zoom panel beside each one
    (never over the curves it zooms from)."""
    if zoom is None:
        fig, axes = plt.subplots(rows, 1, figsize=(8, height * rows), sharex=True, squeeze=False)
        return fig, axes, [None] * rows
    fig, grid = plt.subplots(
        rows, 2, figsize=(11, height * rows), squeeze=False, gridspec_kw={"width_ratios": [2.6, 1.0]}
    )
    for r in range(1, rows):
        grid[r, 0].sharex(grid[0, 0])
    return fig, grid[:, :1], list(grid[:, 1])


def _inset(
    ax: Any,
    zoom: tuple[float, float] | None,
    lines: Sequence[tuple[np.ndarray, np.ndarray, dict]],
    axins: Any | None = None,
) -> None:
    """Draw the zoomed window into ``axins`` (the panel beside ``ax``) and mark it on ``ax``."""
    if zoom is None or axins is None:
        return
    lo, hi = np.inf, -np.inf
    for t, y, style in lines:
        sel = (t >= zoom[0]) & (t <= zoom[1])
        if sel.any():
            axins.plot(t[sel], y[sel], **style)
            lo, hi = min(lo, float(np.min(y[sel]))), max(hi, float(np.max(y[sel])))
    if math.isfinite(lo) and math.isfinite(hi):
        pad = 0.08 * (hi - lo) if hi > lo else 1e-6 + 0.05 * abs(hi)
        axins.set_ylim(lo - pad, hi + pad)
    axins.set_xlim(*zoom)
    axins.tick_params(labelsize=7)
    axins.grid(alpha=0.3)
    axins.set_title(f"zoom {zoom[0]:g}-{zoom[1]:g} s", fontsize=8)
    ax.axvspan(zoom[0], zoom[1], color="0.85", alpha=0.5, lw=0, zorder=0)


def _draw(
    ax: Any,
    runs: Mapping[str, SimulationResult],
    signal: str,
    index: int,
    factor: float,
    window: tuple[float, float] | None,
    styles: Sequence[dict],
) -> list[tuple[np.ndarray, np.ndarray, dict]]:
    """One line per run of ``signal[:, index] * factor``; returns the lines for the zoomed inset."""
    lines = []
    for (label, res), st in zip(runs.items(), styles):
        sel = _window(res, window)
        y = res.signals[signal][sel, index] * factor
        ax.plot(res.t[sel], y, label=label, **st)
        lines.append((res.t[sel], y, st))
    return lines


def _finish(fig: Any, axes: Any, title: str, legend_ax: Any | None = None, zooms: Sequence[Any] = ()) -> Any:
    _legend_above(legend_ax if legend_ax is not None else axes[0, 0])
    axes[-1, 0].set_xlabel("time [s]")
    if zooms and zooms[-1] is not None:
        zooms[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _legend_above(ax: Any) -> None:
    """The legend in one row just above the axes, where it covers no curve."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(
            handles,
            labels,
            fontsize=7,
            loc="lower left",
            bbox_to_anchor=(0.0, 1.0),
            ncol=min(len(labels), 4),
            frameon=False,
            borderaxespad=0.2,
        )


def _styles(n: int) -> list[dict]:
    colors = ["tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown"]
    return [{"color": colors[i % len(colors)], "lw": 1.0} for i in range(n)]


def plot_tracking(
    runs: Mapping[str, SimulationResult],
    *,
    window: tuple[float, float] | None = None,
    zoom: tuple[float, float] | None = None,
    title: str | None = None,
) -> Figure:
    """States against the reference model (paper Figs 4, 7, 11), in degrees."""
    first = next(iter(runs.values()))
    plant = first.design.plant
    fig, axes, zooms = _grid(plant.n_p, zoom, 2.6)
    styles = _styles(len(runs))
    for i, name in enumerate(plant.state_names):
        ax = axes[i, 0]
        factor, unit = _deg(plant.state_units[i])
        lines = _draw(ax, runs, "x", i, factor, window, styles)
        sel = _window(first, window)
        ym = first.signals["x_m"][sel, i] * factor
        ref_style = {"color": "k", "lw": 1.0, "ls": "--"}
        ax.plot(first.t[sel], ym, label=f"{name}_m (reference model)", **ref_style)
        lines.append((first.t[sel], ym, ref_style))
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
        _inset(ax, zoom, lines, zooms[i])
    return _finish(fig, axes, title or "Tracking", zooms=zooms)


def plot_errors(
    runs: Mapping[str, SimulationResult],
    *,
    window: tuple[float, float] | None = None,
    zoom: tuple[float, float] | None = None,
    title: str | None = None,
    include_integral: bool = False,
) -> Figure:
    """Tracking errors (paper Figs 5, 8, 12), in degrees."""
    first = next(iter(runs.values()))
    plant = first.design.plant
    count = plant.n_p + (plant.s if include_integral else 0)
    names, units = plant.error_names[:count], plant.error_units[:count]
    fig, axes, zooms = _grid(count, zoom, 2.4)
    styles = _styles(len(runs))
    for i, (name, unit0) in enumerate(zip(names, units)):
        ax = axes[i, 0]
        factor, unit = _deg(unit0)
        lines = _draw(ax, runs, "e", i, factor, window, styles)
        ax.set_ylabel(f"e_{name} [{unit}]")
        ax.grid(alpha=0.3)
        _inset(ax, zoom, lines, zooms[i])
    return _finish(fig, axes, title or "Tracking errors", zooms=zooms)


def plot_controls(
    runs: Mapping[str, SimulationResult],
    *,
    window: tuple[float, float] | None = None,
    zoom: tuple[float, float] | None = None,
    title: str | None = None,
    input_index: int = 0,
) -> Figure:
    """Control inputs (paper Figs 6, 9): total applied input, then the parts of each run.

    The parts are ``u_bl`` and every signal whose role is CONTROL (``res.roles``); parts that
    stay exactly zero (``v`` with k_z = 0) are left out.
    """
    first = next(iter(runs.values()))
    plant = first.design.plant
    factor, unit = _deg(plant.input_units[input_index])
    fig, axes, zooms = _grid(1 + len(runs), zoom, 2.4)
    styles = _styles(len(runs))
    ax = axes[0, 0]
    lines = _draw(ax, runs, "u", input_index, factor, window, styles)
    ax.set_ylabel(f"u [{unit}]")
    ax.set_title("total control input (applied)", fontsize=9, loc="right")
    _legend_above(ax)
    ax.grid(alpha=0.3)
    _inset(ax, zoom, lines, zooms[0])
    colors = ["tab:gray", "tab:orange", "tab:green", "tab:blue", "tab:purple", "tab:brown", "tab:pink"]
    for row, (label, res) in enumerate(runs.items(), start=1):
        ax = axes[row, 0]
        sel = _window(res, window)
        lines = []
        for k, part in enumerate(control_parts(res.roles)):
            y = res.signals[part][sel, input_index] * factor
            if part != "u_bl" and not np.any(y):
                continue
            st = {"color": colors[k % len(colors)], "lw": 1.0}
            ax.plot(res.t[sel], y, label=_part_label(part), **st)
            lines.append((res.t[sel], y, st))
        ax.set_ylabel(f"parts [{unit}]")
        ax.set_title(label, fontsize=9, loc="right")
        _legend_above(ax)
        ax.grid(alpha=0.3)
        _inset(ax, zoom, lines, zooms[row])
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title or "Control inputs")
    fig.tight_layout()
    return fig


def plot_lstm_contribution(
    runs: Mapping[str, SimulationResult],
    *,
    window: tuple[float, float] | None = None,
    zoom: tuple[float, float] | None = None,
    title: str | None = None,
    part: str = "u_lstm",
) -> Figure:
    """Total applied input and the compensator's contribution (paper Fig 10)."""
    first = next(iter(runs.values()))
    factor, unit = _deg(first.design.plant.input_units[0])
    fig, axes, zooms = _grid(2, zoom, 2.5)
    styles = _styles(len(runs))
    for row, (key, ylabel) in enumerate((("u", f"u [{unit}]"), (part, f"{part} [{unit}]"))):
        ax = axes[row, 0]
        lines = _draw(ax, runs, key, 0, factor, window, styles)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        _inset(ax, zoom, lines, zooms[row])
    return _finish(fig, axes, title or "Total control and LSTM contribution", zooms=zooms)


def plot_spectra(
    spectra: Mapping[str, tuple[np.ndarray, np.ndarray]], *, cutoff_hz: float, title: str | None = None
) -> Figure:
    """Welch power spectra of control parts with the low/high cut-off marked."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, (freqs, psd) in spectra.items():
        keep = freqs > 0
        ax.loglog(freqs[keep], psd[keep], label=label, lw=1.0)
    ax.axvline(cutoff_hz, color="k", ls="--", lw=0.8, label=f"cut-off {cutoff_hz:.3g} Hz")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("PSD [deg^2/Hz]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title or "Spectra of the control parts")
    fig.tight_layout()
    return fig


def plot_learning_curves(curves: Mapping[str, Mapping[str, np.ndarray]], *, title: str | None = None) -> Figure:
    """Training loss and validation score per episode, one line per seed."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for label, log in curves.items():
        ep = np.asarray(log["episode"])
        axes[0].semilogy(ep, np.asarray(log["loss"]), lw=0.8, label=label)
        val = np.asarray(log["val_score"], dtype=float)
        keep = np.isfinite(val)
        axes[1].semilogy(ep[keep], val[keep], lw=1.0, marker=".", ms=3, label=label)
        if "val_ann_only" in log:
            ref = np.asarray(log["val_ann_only"], dtype=float)
            if np.isfinite(ref).any():
                axes[1].axhline(float(np.nanmax(ref)), color="k", ls="--", lw=0.8)
    axes[0].set_ylabel("training loss")
    axes[1].set_ylabel("validation score")
    axes[1].set_xlabel("episode")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(title or "Learning curves (dashed: ANN only)")
    fig.tight_layout()
    return fig


def plot_lyapunov(t: np.ndarray, parts: Mapping[str, np.ndarray], *, title: str | None = None) -> Figure:
    """The Lyapunov function V(t) and its terms."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for label, val in parts.items():
        ax.semilogy(t, np.maximum(val, 1e-16), label=label, lw=1.0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("V")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title or "Lyapunov function along the trajectory")
    fig.tight_layout()
    return fig
