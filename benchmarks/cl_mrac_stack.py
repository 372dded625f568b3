"""CL-MRAC's data stack: FIFO against the singular-value-maximising selection (issue 18).

    python benchmarks/cl_mrac_stack.py

1. The tuned cl-mrac of src/lstmac/config/presets/tuned.toml on b747 paper-test x 1 (limits, ideal)
   and wing-rock-test x 1 (ideal), with each stack: peak and RMS e_y, total variation of u.
2. Convergence of the weights on wing rock with a constant f in the regressor's span (gamma 10,
   gamma_c 5, the model's features, 60 s): the relative distance to the true weights W* at 10,
   30 and 60 s, and the stack's least singular value at the end.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

import lstmac as L
from lstmac.config.assembly import build
from lstmac.controllers.cl_mrac import ConcurrentLearningMRAC
from lstmac.core.metrics import shown
from lstmac.experiments.setup import controller_config, run_metrics

STACKS = (("fifo", False), ("svd", False), ("svd", True))


def tuned_runs() -> None:
    tuned = tomllib.loads((Path(L.__file__).parent / "experiments" / "tuned.toml").read_text())
    for plant, schedule, setting, duration in (
        ("b747", "paper-test", "limits", 60.0),
        ("b747", "paper-test", "ideal", 60.0),
        ("wing-rock", "wing-rock-test", "ideal", 110.0),
    ):
        values = tuned[plant][setting]["cl-mrac"]["cl-mrac"]
        for selection, rank in STACKS:
            table = {"cl-mrac": {"cl-mrac": {**values, "selection": selection, "rank_check": rank}}}
            exp = build(controller_config(plant, "cl-mrac", setting, tuned=table))
            unc = L.get_uncertainty(schedule, exp.plant.state_names)
            rec, _ = exp.simulator.rollout(unc, duration=duration)
            m = run_metrics(rec, np.array([-1]), design=exp.design, dt=0.01)
            print(
                f"{plant} {schedule} {setting}: selection {selection}, rank check {rank}: peak e_y "
                f"{m[shown('peak_e_y', m)][0]:.4f}, RMS {m[shown('rms_e_y', m)][0]:.4f}, "
                f"TV u {m[shown('total_variation_u', m)][0]:.1f}",
                flush=True,
            )


def convergence() -> None:
    base = build(controller_config("wing-rock", "baseline", "ideal"))
    d = base.design
    expr = "(0.8 + 0.2314*phi + 0.6918*p - 0.6245*abs(phi)*p + 0.0095*abs(p)*p + 0.0214*phi^3)/3"
    unc = L.Uncertainty.from_expressions([(0.0, 1e9, expr)], d.plant.state_names, name="wing-rock constant")
    W = np.array([0.2314, 0.6918, 0.8, -0.6245, 0.0095, 0.0214]) / 3  # [phi, p, 1, |phi|p, |p|p, phi^3]
    for selection, rank in STACKS:
        comp = ConcurrentLearningMRAC(
            d,
            gamma=10.0,
            gamma_c=5.0,
            features=["abs(phi)*p", "abs(p)*p", "phi^3"],
            selection=selection,
            rank_check=rank,
            theta_max=100.0,
        )
        rec, _ = L.Simulator(d, [comp], reference=base.reference).rollout(unc, duration=60.0)
        err = np.linalg.norm(rec["theta_mrac"] - W[None], axis=1) / np.linalg.norm(W)
        sig = (
            f", least singular value of the stack {rec['sigma_min_clmrac'][-1]:.3g}"
            if "sigma_min_clmrac" in rec
            else ""
        )
        print(
            f"wing rock, constant f: selection {selection}, rank check {rank}: |W - W*| / |W*| at 10/30/60 s "
            + " / ".join(f"{err[int(t / 0.01)]:.3f}" for t in (10, 30, 60))
            + sig,
            flush=True,
        )


if __name__ == "__main__":
    tuned_runs()
    convergence()
