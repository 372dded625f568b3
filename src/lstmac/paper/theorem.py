"""Stability (Theorem 1, Remark 8, Appendix): the theorem's report for the paper's settings and for a
configuration inside it, and the Lyapunov function along the ANN-only large test.

The ANN of the Lyapunov run is built by the one factory, :func:`lstmac.config.build_ann`
(with the config's V(0) range and every other setting).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lstmac._errors import SimulationDiverged
from lstmac.config import Config, build_ann
from lstmac.controllers import ANNConfig, Compensator
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.plots import plot_lyapunov, save_figure
from lstmac.core.result import SimulationResult
from lstmac.core.simulator import Simulator
from lstmac.core.uncertainty import get_uncertainty
from lstmac.experiments.common import figure_block, fmt_g, markdown_table
from lstmac.paper.stability import StabilityConstants, StabilityReport, analyse, lyapunov_function
from lstmac.training.runs import experiment_for_training

__all__ = [
    "StabilityStudy",
    "LyapunovTrace",
    "stability_study",
    "theorem_configuration",
    "theorem_run",
    "lyapunov_run",
    "lyapunov_trace",
    "lyapunov_figure",
]


#: the theorem configuration is also simulated with the step divided by this
FINE_STEP = 5


@dataclass
class LyapunovTrace:
    """V(t) and its terms along one run, the ideal-weight fits, and what the prose says about them.

    Attributes:
        t, V, e_term, W_term, V_term: the trajectory (figure only, not in ``to_dict``).
        fits: per uncertainty segment, the fit residual and the norms of the stand-in ideal weights.
        segments_decreasing: segments in which V ends lower than it starts (after the switch's jump).
        segments: segments with at least two samples.
        e_max: the largest |e| along the run.
    """

    t: np.ndarray = field(repr=False)
    V: np.ndarray = field(repr=False)
    e_term: np.ndarray = field(repr=False)
    W_term: np.ndarray = field(repr=False)
    V_term: np.ndarray = field(repr=False)
    fits: list[dict[str, Any]]
    segments_decreasing: int
    segments: int
    e_max: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "fits": self.fits,
            "segments_decreasing": self.segments_decreasing,
            "segments": self.segments,
            "e_max": self.e_max,
        }

    def sentence(self) -> str:
        """What V(t) does, from the segment counts."""
        if self.segments and self.segments_decreasing == self.segments:
            between = "between them it decreases in every segment as the ANN adapts"
        elif self.segments_decreasing == 0:
            between = "between them it does not decrease in any segment"
        else:
            between = (
                f"between them it decreases in {self.segments_decreasing} of the {self.segments} segments "
                "(in the others it ends higher than it starts)"
            )
        return f"V(t) therefore jumps at the switches; {between}."

    def figure(self, path: Path) -> str:
        return save_figure(
            plot_lyapunov(
                self.t,
                {"V": self.V, "e^T P e": self.e_term, "W term": self.W_term, "V term": self.V_term},
                title="Lyapunov function, ANN only, f_test x 1 (stand-in ideal weights per segment)",
            ),
            path,
        )


@dataclass
class StabilityStudy:
    """Theorem 1 for the paper's settings and for a configuration that meets it, and V(t).

    Attributes:
        constants: the known constants (eps_N, W_M, V_M, b_x, C_m).
        median_label, u_bar: the model whose output bound (Remark 8, doubled by the zero offset) is used.
        paper, paper_kappa, paper_k_z: the report for the config's own kappa and k_z.
        theorem, theorem_kappa, theorem_k_z, theorem_b_x: the report for :func:`theorem_configuration`.
        n_hidden: the ANN's hidden units (the Lyapunov stand-in has the same).
        lyapunov: V(t) along the ANN-only large test (the config's settings).
        theorem_runs: f_test x 1, 0-60 s, the ANN of the theorem configuration alone (its v in
            the loop) at the config's step and at a 5 times finer one (:func:`theorem_run`).
    """

    key: ClassVar[str] = "stability"

    constants: StabilityConstants
    median_label: str
    u_bar: float | None
    paper: StabilityReport
    paper_kappa: float
    paper_k_z: float
    theorem: StabilityReport
    theorem_kappa: float
    theorem_k_z: float
    theorem_b_x: float
    n_hidden: int
    lyapunov: LyapunovTrace
    theorem_runs: dict[str, dict[str, float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "paper_settings": self.paper.to_dict(),
            "theorem_configuration": {
                **self.theorem.to_dict(),
                "kappa": self.theorem_kappa,
                "k_z": self.theorem_k_z,
                "b_x": self.theorem_b_x,
                "simulated": self.theorem_runs,
            },
            "lyapunov_fits": self.lyapunov.fits,
            "lyapunov": self.lyapunov.to_dict(),
            "u_lstm_bound": self.u_bar,
        }

    def plot(self, fig_dir: Path) -> dict[str, str]:
        return {"lyapunov": self.lyapunov.figure(Path(fig_dir) / "lyapunov.png")}

    def _window(self) -> str:
        spans = sorted({r.get("duration", 60.0) for r in self.theorem_runs.values()})
        return " and ".join(f"0-{d:g} s" for d in spans) if spans else "0-60 s"

    def conservatism_sentence(self) -> str:
        e_bound = self.theorem.e_bound
        if e_bound is None or not math.isfinite(e_bound):
            return "The configuration gives no finite bound on |e|."
        seen = {label: r["e_max"] for label, r in self.theorem_runs.items() if r["diverged_at"] is None}
        what = f"the largest |e| simulated with it on f_test x 1 over {self._window()} is"
        if not seen:
            seen = {"ANN only, the paper's settings": self.lyapunov.e_max}
            what = "no run of it stayed finite; with the paper's settings the largest |e| on f_test x 1 is"
        worst = max(seen.values())
        factor = e_bound / worst if worst > 0 else float("inf")
        how = "very conservative" if factor > 100 else ("conservative" if factor > 2 else "close to what is seen")
        runs = ", ".join(f"{fmt_g(v, 3)} ({label})" for label, v in seen.items())
        return (
            f"The guarantee is {how}: it needs the approximation to hold on a set of radius "
            f"{fmt_g(self.theorem_b_x)}, and bounds |e| by {fmt_g(e_bound, 3)}, while {what} {runs}: "
            f"a factor {fmt_g(factor, 2)} below the bound."
        )

    def divergence_sentence(self) -> str:
        bad = {label: r["diverged_at"] for label, r in self.theorem_runs.items() if r["diverged_at"] is not None}
        if not bad:
            return ""
        runs = ", ".join(f"{label} at t = {t:.2f} s" for label, t in bad.items())
        ok = [label for label, r in self.theorem_runs.items() if r["diverged_at"] is None]
        tail = (
            f"; {', '.join(ok)} stays finite, so the divergence is the integration step's, not the theorem's"
            if ok
            else ""
        )
        return (
            f"Simulated, the configuration diverges numerically ({runs}): the robustifying term is a high "
            f"gain, k_z (|Z_hat|_F + Z_M) times |e|, and the loop is too stiff for that step{tail}."
        )

    def theorem_runs_markdown(self) -> list[str]:
        if not self.theorem_runs:
            return []
        rows = [
            [
                label,
                "diverged at t = " + f"{r['diverged_at']:.2f} s" if r["diverged_at"] is not None else "no",
                fmt_g(r["e_max"], 3),
                fmt_g(r["peak_e_q_deg"], 3),
                fmt_g(r["rms_e_q_deg"], 3),
                fmt_g(r["rms_v_deg"], 3),
            ]
            for label, r in self.theorem_runs.items()
        ]
        lines = [
            f"This configuration simulated on f_test x 1 ({self._window()}, no actuator limits; the robustifying term v "
            "is part of the commanded input):\n",
            *markdown_table(
                ["loop", "diverged", "max abs(e)", "peak abs(e_q) [deg/s]", "RMS e_q [deg/s]", "RMS v [deg]"], rows
            ),
            "",
        ]
        div = self.divergence_sentence()
        return [*lines, div, ""] if div else lines

    def to_markdown(self, figures: Mapping[str, str] | None = None) -> str:
        c = self.constants
        u_bar = "none (no model)" if self.u_bar is None else f"{self.u_bar:.3f}"
        L = [
            "## Stability (Theorem 1, Remark 8, Appendix)\n",
            f"Known constants (b747 defaults, docs/stability.md): eps_N = {c.eps_N}, W_M = {c.W_M}, V_M = {c.V_M}, "
            f"b_x = {c.b_x}; C_m from the reference model and the command.  LSTM bound from the median model "
            f"({self.median_label}): u_bar = 2 (|W_fc|_F sqrt(n_h) + |b_fc|) = {u_bar} (the zero offset subtracts "
            "a second output of the same network).\n",
            f"### The paper's settings (kappa = {self.paper_kappa:g}, k_z = {self.paper_k_z:g})\n",
            "```",
            self.paper.text(),
            "```\n",
            f"### A configuration inside the theorem (kappa = {self.theorem_kappa:g}, k_z = {self.theorem_k_z:.3g}, "
            f"b_x = {self.theorem_b_x:.4g})\n",
            "```",
            self.theorem.text(),
            "```\n",
            *self.theorem_runs_markdown(),
            (
                self.conservatism_sentence()
                if self.theorem.assumptions_hold
                else "**The assumptions do not all hold for this configuration** (see the list above): it gives no "
                "guarantee."
            )
            + "\n",
            "### Lyapunov function along the large test\n",
            "The ideal weights are unknown; the stand-in for each uncertainty segment is the weights of an n_h = "
            f"{self.n_hidden} network fitted offline to f on the states that segment visits "
            f"(`lstmac.paper.stability.fit_ideal_weights`).  {self.lyapunov.sentence()}\n",
        ]
        L += figure_block(figures, "lyapunov")
        return "\n".join(L)


# ------------------------------------------------------------------ compute
def theorem_configuration(
    design: ClosedLoopDesign, activation: str, n_hidden: int, u_bar: float | None, constants: StabilityConstants
) -> dict[str, Any]:
    """A configuration that meets Theorem 1: kappa = 1, k_z = 1.1 C_2, and the smallest b_x
    (rounded up to a power of ten) for which the lambda_min(Q) condition holds with Q = I."""
    probe = analyse(
        design, kappa=1.0, k_z=0.0, activation=activation, n_hidden=n_hidden, constants=constants, u_lstm_bound=u_bar
    )
    k_z = 1.1 * probe.C2
    num = probe.e_bound * 2.0 * probe.lambda_min_Q  # kappa q_1^2 + 4 q_0
    b_x = probe.C_m + num / (2.0 * probe.lambda_min_Q)
    b_x = float(10 ** math.ceil(math.log10(b_x * 1.05)) if b_x > 0 else 1.0)
    b_x = max(b_x, constants.b_x)
    cons = StabilityConstants(eps_N=constants.eps_N, W_M=constants.W_M, V_M=constants.V_M, b_x=b_x, C_m=constants.C_m)
    rep = analyse(
        design, kappa=1.0, k_z=k_z, activation=activation, n_hidden=n_hidden, constants=cons, u_lstm_bound=u_bar
    )
    return {"kappa": 1.0, "k_z": k_z, "constants": cons, "report": rep}


def theorem_run(
    cfg: Config, ann_config: ANNConfig, extra: Sequence[Any] = (), *, dt: float | None = None, duration: float = 60.0
) -> dict[str, Any]:
    """f_test x 1 with the ANN of ``ann_config`` (from the factory) and ``extra`` components, no limits.

    Returns ``dt``, ``diverged_at`` (the time the state became non-finite, or None) and, when it
    did not diverge, the largest |e|, the peak and RMS of e_q and the RMS of v (NaN otherwise).
    """
    exp = experiment_for_training(cfg)
    dt = cfg.simulation.dt if dt is None else float(dt)
    ann = build_ann(ann_config, exp.design)
    out: dict[str, Any] = {
        "dt": dt,
        "duration": float(duration),
        "diverged_at": None,
        "e_max": float("nan"),
        "peak_e_q_deg": float("nan"),
        "rms_e_q_deg": float("nan"),
        "rms_v_deg": float("nan"),
    }
    try:
        res = Simulator(exp.design, [ann, *extra], dt=dt).run(
            get_uncertainty("paper-test", exp.plant.state_names, m=exp.plant.m), duration=duration, seed=cfg.seed
        )
    except SimulationDiverged as exc:
        out["diverged_at"] = float(exc.time)
        return out
    met = res.metrics([(0.0, duration)])["windows"][f"0-{duration:g}"]
    out.update(
        {
            "e_max": float(np.max(np.linalg.norm(np.asarray(res["e"]), axis=1))),
            "peak_e_q_deg": met["peak_e_q_deg"],
            "rms_e_q_deg": met["rms_e_q_deg"],
            "rms_v_deg": met.get("rms_v_deg", float("nan")),
        }
    )
    return out


def lyapunov_run(cfg: Config, *, duration: float = 60.0) -> SimulationResult:
    """The ANN-only large test (f_test x 1) with the ANN's weights recorded, the ANN from the factory."""
    exp = experiment_for_training(cfg)
    ann = build_ann(cfg.controller.ann, exp.design, record_weights=True)
    sim = Simulator(exp.design, [ann], dt=cfg.simulation.dt)
    return sim.run(
        get_uncertainty("paper-test", exp.plant.state_names, m=exp.plant.m), duration=duration, seed=cfg.seed
    )


def lyapunov_trace(cfg: Config, *, duration: float = 60.0) -> LyapunovTrace:
    """V(t) along :func:`lyapunov_run`, with its summary."""
    res = lyapunov_run(cfg, duration=duration)
    a = cfg.controller.ann
    n_h, n_p, m = a.n_hidden, res.design.plant.n_p, res.design.plant.m
    ly = lyapunov_function(
        res,
        F=np.asarray(a.F, float),
        G=np.asarray(a.G, float),
        n_hidden=n_h,
        activation=a.activation,
        W_traj=res["ann_W"].reshape(-1, n_h + 1, m),
        V_traj=res["ann_V"].reshape(-1, n_p + 1, n_h),
    )
    seg = np.asarray(res["segment"])
    V = np.asarray(ly["V"])
    counted = decreasing = 0
    for i in np.unique(seg):
        vals = V[seg == i]
        if vals.size >= 2:
            counted += 1
            decreasing += int(vals[-1] < vals[0])
    e_max = float(np.max(np.linalg.norm(np.asarray(res["e"]), axis=1)))
    return LyapunovTrace(
        t=np.asarray(ly["t"]),
        V=V,
        e_term=np.asarray(ly["e_term"]),
        W_term=np.asarray(ly["W_term"]),
        V_term=np.asarray(ly["V_term"]),
        fits=ly["fits"],
        segments_decreasing=decreasing,
        segments=counted,
        e_max=e_max,
    )


def lyapunov_figure(cfg: Config, path: Path, *, duration: float = 60.0) -> dict[str, Any]:
    """V(t) along the ANN-only large test, plotted to ``path`` (``lstmac stability --lyapunov``);
    returns ``{"figure": file name, "fits": ...}``."""
    trace = lyapunov_trace(cfg, duration=duration)
    return {"figure": trace.figure(Path(path)), **trace.to_dict()}


def stability_study(
    cfg: Config, *, models: Mapping[str, Compensator], median_label: str, theorem_duration: float = 60.0
) -> StabilityStudy:
    """The Theorem-1 reports (the config's settings, a configuration that satisfies the theorem) with the
    median model's output bound, and the Lyapunov function along the ANN-only large test."""
    exp = experiment_for_training(cfg)
    a = cfg.controller.ann
    constants = StabilityConstants.from_config(cfg)
    u_bar = models[median_label].output_bound() if median_label in models else None
    paper = analyse(
        exp.design,
        kappa=a.kappa,
        k_z=a.k_z,
        activation=a.activation,
        n_hidden=a.n_hidden,
        constants=constants,
        u_lstm_bound=u_bar,
    )
    ok = theorem_configuration(exp.design, a.activation, a.n_hidden, u_bar, constants)
    inside = a.model_copy(update={"kappa": ok["kappa"], "k_z": ok["k_z"]})
    # the ANN of the theorem (its v in the loop) at the study's step and at a step fine enough for the
    # stiff robustifying term.  ANN only: the LSTM is trained for its own sampling period (and with the
    # median LSTM the loop diverges at the same step of dt = 0.01 s, t = 1.27 s, measured once)
    fine = cfg.simulation.dt / FINE_STEP
    runs = {
        f"ANN only, dt = {dt:g} s": theorem_run(cfg, inside, dt=dt, duration=theorem_duration)
        for dt in (cfg.simulation.dt, fine)
    }
    return StabilityStudy(
        constants=constants,
        median_label=median_label,
        u_bar=u_bar,
        paper=paper,
        paper_kappa=float(a.kappa),
        paper_k_z=float(a.k_z),
        theorem=ok["report"],
        theorem_kappa=ok["kappa"],
        theorem_k_z=ok["k_z"],
        theorem_b_x=ok["constants"].b_x,
        n_hidden=a.n_hidden,
        lyapunov=lyapunov_trace(cfg),
        theorem_runs=runs,
    )
