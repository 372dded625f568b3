"""Simulation results: named signals with ``.metrics()``, ``.to_dataframe()``, ``.plot()``, ``.save()``."""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lstmac._errors import ConfigError
from lstmac.core import plots
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.metrics import compute_metrics, tracking_error, window_label
from lstmac.core.plots import save_figure
from lstmac.core.reference import Reference
from lstmac.core.signals import LOOP_SIGNALS, Role
from lstmac.core.uncertainty import Uncertainty
from lstmac.store.io import atomic_write, run_metadata, write_json, write_toml

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

__all__ = ["SimulationResult", "BatchResult", "OUTPUTS_MANIFEST"]

#: The list of files a save wrote into its folder.
OUTPUTS_MANIFEST = "outputs.json"


def _previous_outputs(out: Path) -> set[str]:
    """The files a previous save wrote into ``out`` (plain names inside the folder only)."""
    manifest = out / OUTPUTS_MANIFEST
    if manifest.exists():
        try:
            files = json.loads(manifest.read_text()).get("files", [])
        except (OSError, ValueError, AttributeError):
            files = []
        return {f for f in files if isinstance(f, str) and f == Path(f).name and not f.startswith(".")}
    return set()


@dataclass
class SimulationResult:
    """One closed-loop run.

    Attributes:
        signals: ``t`` (N+1,), ``x``, ``x_m``, ``e`` (N+1, n), ``r`` (N+1, s), the baseline
            ``u_bl``, the commanded ``u_cmd`` and applied ``u``, ``f`` and ``f_hat`` (the sum of
            the components' estimates) (N+1, m), the saturation signs ``rate_sat``, ``mag_sat``
            (N+1, m), the active ``segment`` (N+1,), and every component signal (``u_ad``,
            ``v``, ``u_lstm``...).  SI units.
        roles: the role of each component signal (:class:`~lstmac.Role`).
        design: the closed-loop design.
        uncertainty: the schedule that was simulated.
        reference: the command.
        dt: step size.
        seed: the seed of the components' initial states.
        config: the resolved configuration, when the run came from one.
    """

    signals: dict[str, np.ndarray]
    design: ClosedLoopDesign
    uncertainty: Uncertainty
    reference: Reference
    dt: float
    seed: int | None = None
    config: dict | None = None
    label: str = ""
    roles: dict[str, Role] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.signals = {k: np.asarray(v) for k, v in self.signals.items()}

    # ------------------------------------------------------------- accessors
    @property
    def t(self) -> np.ndarray:
        return self.signals["t"]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def error(self, name: str) -> np.ndarray:
        """One error component by name (``alpha``, ``q``, ``xi``...)."""
        names = self.design.plant.error_names
        if name not in names:
            raise KeyError(f"unknown error component {name!r}; available: {names}")
        return tracking_error(self.signals)[:, names.index(name)]

    # --------------------------------------------------------------- metrics
    def default_windows(self) -> list[tuple[float, float]]:
        """The whole run, plus 0-60 s when the run is longer (the paper's figures show 0-60 s)."""
        windows = [(0.0, self.duration)]
        if self.duration > 60.0 + 1e-9:
            windows.insert(0, (0.0, 60.0))
        return windows

    def metrics(
        self,
        windows: Sequence[tuple[float, float]] | None = None,
        *,
        band: float = 0.02,
        cutoff_hz: float | None = None,
    ) -> dict[str, Any]:
        """Metrics of docs/method.md section 4 (see :mod:`lstmac.core.metrics`).

        The top level holds the whole-run values (``rms_e_alpha``, ``peak_e_q``...,
        SI units); ``windows`` maps ``"t0-t1"`` to the same metrics over each window.

        Arguments:
            windows: time windows (default: 0-60 s and the whole run).
            band: settling band as a fraction of the command amplitude (default 0.02).
            cutoff_hz: cut-off of the energy shares (default: the reference model's bandwidth).
        """
        plant = self.design.plant
        cutoff = self.design.bandwidth_hz() if cutoff_hz is None else float(cutoff_hz)
        C_out = np.vstack([plant.C_p, np.zeros((plant.s, plant.s))])
        common = dict(
            dt=self.dt,
            error_names=plant.error_names,
            error_units=plant.error_units,
            output_names=plant.output_names,
            input_names=plant.input_names,
            input_units=plant.input_units,
            C_out=C_out,
            amplitude=self.reference.band_amplitude(),
            switch_times=self.uncertainty.switch_times,
            switch_labels=[self.uncertainty.describe_segment(i + 1) for i in range(len(self.uncertainty.switch_times))],
            band=band,
            cutoff_hz=cutoff,
            roles=self.roles,
        )
        out = compute_metrics(self.signals, window=None, **common)
        wins = self.default_windows() if windows is None else [self._check_window(w) for w in windows]
        out["windows"] = {window_label(w): compute_metrics(self.signals, window=w, **common) for w in wins}
        return out

    def _check_window(self, window: Any) -> tuple[float, float]:
        try:
            t0, t1 = (float(v) for v in window)
        except (TypeError, ValueError):
            raise ConfigError(f"a metrics window is two times (t0, t1), got {window!r}") from None
        if not (np.isfinite(t0) and np.isfinite(t1) and t0 < t1):
            raise ConfigError(f"a metrics window must be finite and run forwards (t0 < t1), got [{t0}, {t1}]")
        if t1 <= float(self.t[0]) or t0 >= self.duration:
            raise ConfigError(
                f"the metrics window [{t0:g}, {t1:g}] s lies outside the run "
                f"[{float(self.t[0]):g}, {self.duration:g}] s"
            )
        return t0, t1

    # ------------------------------------------------------------- exports
    def to_dataframe(self) -> pd.DataFrame:
        """All signals as a pandas DataFrame, one column per named component (SI units)."""
        plant = self.design.plant
        names_for = {
            "x": plant.error_names,
            "x_m": plant.error_names,
            "e": plant.error_names,
            "r": plant.output_names,
        }
        cols: dict[str, np.ndarray] = {"t": self.t}
        order = [k for k in LOOP_SIGNALS if k in self.signals] + [k for k in self.signals if k not in LOOP_SIGNALS]
        for key in order:
            val = self.signals[key]
            if key == "t":
                continue
            arr = np.asarray(val)
            if arr.ndim == 1:
                cols[key] = arr
                continue
            comp = names_for.get(key, plant.input_names)
            if len(comp) != arr.shape[1]:
                comp = tuple(str(i) for i in range(arr.shape[1]))
            for i, cname in enumerate(comp):
                cols[f"{key}_{cname}"] = arr[:, i]
        import pandas as pd  # on first use (0.3 s to import)

        return pd.DataFrame(cols)

    def plot(
        self,
        kind: str = "all",
        *,
        compare: Mapping[str, SimulationResult] | None = None,
        window: tuple[float, float] | None = None,
        zoom: tuple[float, float] | None = None,
    ) -> Figure | dict[str, Figure]:
        """Figures in the style of the paper's Figs 4-6.

        Arguments:
            kind: ``"tracking"``, ``"errors"``, ``"controls"`` or ``"all"`` (a dict of the three).
            compare: other results to draw on the same axes, by label.
            window: time window to show; zoom: a zoomed inset ``(t0, t1)``.
        """
        runs = {self.label or "run": self}
        if compare:
            runs.update(compare)
        makers = {"tracking": plots.plot_tracking, "errors": plots.plot_errors, "controls": plots.plot_controls}
        if kind == "all":
            return {k: fn(runs, window=window, zoom=zoom) for k, fn in makers.items()}
        if kind not in makers:
            raise ConfigError(f"unknown plot kind {kind!r}; choose from {sorted(makers)} or 'all'")
        return makers[kind](runs, window=window, zoom=zoom)

    def save(
        self,
        out_dir: str | Path,
        *,
        figures: bool = True,
        metrics: dict | None = None,
        windows: Sequence[tuple[float, float]] | None = None,
    ) -> Path:
        """Write metrics.json, trajectory.csv, the figures, config.toml (when known) and run.json.

        ``outputs.json`` lists what was written; files that a previous save into the same
        folder wrote and this one does not (e.g. its figures, now with ``figures=False``)
        are removed, so a folder never mixes two runs.  Other files are left alone.
        """
        out = Path(out_dir)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"cannot save the result into {out}: it is a file, not a folder")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"cannot make the folder {out}: {exc.strerror or exc}") from None
        previous = _previous_outputs(out)
        met = metrics if metrics is not None else self.metrics(windows)
        written = ["metrics.json", "trajectory.csv", "run.json"]
        write_json(out / "metrics.json", met)
        df = self.to_dataframe()
        atomic_write(out / "trajectory.csv", lambda fh: df.to_csv(fh, index=False, float_format="%.10g"))
        if self.config is not None:
            write_toml(out / "config.toml", self.config)
            written.append("config.toml")
        write_json(
            out / "run.json",
            run_metadata(
                self.seed,
                plant=self.design.plant.summary(),
                design=self.design.summary(),
                uncertainty=self.uncertainty.summary(),
            ),
        )
        if figures:
            for name, fig in self.plot("all").items():
                written.append(save_figure(fig, out / f"{name}.png", dpi=120))
        for stale in sorted(previous - set(written)):
            (out / stale).unlink(missing_ok=True)
        write_json(out / OUTPUTS_MANIFEST, {"files": written})
        return out


@dataclass
class BatchResult:
    """A batch of runs with a leading run axis on every signal; index it for one run."""

    signals: dict[str, np.ndarray]
    design: ClosedLoopDesign
    uncertainties: list[Uncertainty]
    reference: Reference
    dt: float
    seeds: list[int]
    roles: dict[str, Role] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.signals = {k: np.asarray(v) for k, v in self.signals.items()}

    def __len__(self) -> int:
        return len(self.uncertainties)

    def __getitem__(self, i: int) -> SimulationResult:
        sig = {k: v[i] for k, v in self.signals.items()}
        return SimulationResult(
            sig, self.design, self.uncertainties[i], self.reference, self.dt, self.seeds[i], roles=self.roles
        )

    def __iter__(self) -> Iterator[SimulationResult]:
        return (self[i] for i in range(len(self)))

    def metrics(self, windows: Sequence[tuple[float, float]] | None = None, **kwargs: Any) -> list[dict[str, Any]]:
        return [run.metrics(windows, **kwargs) for run in self]
