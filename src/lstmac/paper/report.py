"""report.md of ``lstmac reproduce``, assembled from the study results (no computation here).

The header states the run's settings (:class:`~lstmac.paper.RunSetup`); then come the
main comparison's sections and every study's section, in order, each written by its
result's ``to_markdown`` with the figure names its ``plot`` returned.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from lstmac.paper import PaperComparison, StudyResult

__all__ = ["assemble_report", "header_markdown"]

TITLE = "# lstmac reproduction of Inanc et al., *Neural Network Adaptive Control with LSTM*\n"
QUICK_NOTE = (
    "> **Quick mode**: a smoke test with a handful of episodes. The numbers below say nothing "
    "about the method; run `lstmac reproduce --out DIR` for the real reproduction.\n"
)


def header_markdown(comparison: PaperComparison, *, quick: bool, total_seconds: float) -> str:
    """Title, quick-mode note, the run's settings and the normalisation constants."""
    s = comparison.setup
    L = [TITLE]
    if quick:
        L.append(QUICK_NOTE)
    L.append(
        f"Plant {s.plant} (docs/method.md section 2), ANN n_h = {s.n_hidden}, F = {s.F}, G = {s.G}, LSTM {s.hidden_size} "
        f"hidden units, T = dt = {s.dt} s.  Training: method **{s.method}**, {s.episodes} episodes, k_lstm ramp "
        f"over {s.ramp_episodes}, scales {s.scales}, seeds {s.seeds}; {s.train_seconds:.0f} s for normalisation "
        f"and training of all seeds (total run {total_seconds:.0f} s).\n"
    )
    L.append(
        f"Normalisation ({s.normalisation_runs} runs of f_train x U[0, 1]): e_min = "
        f"{np.round(s.e_min, 5).tolist()}, e_max = {np.round(s.e_max, 5).tolist()} (alpha rad, q rad/s, xi rad).\n"
    )
    return "\n".join(L)


def assemble_report(
    comparison: PaperComparison,
    studies: Sequence[StudyResult],
    figures: Mapping[str, Mapping[str, str]],
    *,
    quick: bool,
    total_seconds: float,
) -> str:
    """report.md: the header, the main comparison, then each study.

    Arguments:
        comparison: the main comparison.
        studies: the other studies' results, in report order.
        figures: result key -> what its ``plot`` returned.
        quick: add the quick-mode note.
        total_seconds: the run's wall time, for the header.
    """
    parts = [
        header_markdown(comparison, quick=quick, total_seconds=total_seconds),
        comparison.to_markdown(figures.get(comparison.key, {})),
    ]
    parts += [study.to_markdown(figures.get(study.key, {})) for study in studies]
    return "\n".join(parts).rstrip("\n") + "\n"
