"""The paper's studies, each computed apart from its report.

Every study function returns a typed result with ``.to_dict()`` (JSON-ready numbers),
``.plot(fig_dir) -> {figure key: file name}`` and ``.to_markdown(figures) -> str`` (written
only from the result's own numbers); :mod:`lstmac.paper.report` assembles report.md from them
and :func:`lstmac.paper.reproduce.reproduce` orchestrates.

* :func:`paper_comparison` -> :class:`PaperComparison`: ANN only against ANN + LSTM (Figs 4-9);
* :func:`frequency_roles` -> :class:`FrequencyRoles`: low- and high-frequency energy of u_ad, u_lstm;
* :func:`saturation_study` -> :class:`SaturationStudy`: Section IV-C under the elevator limits,
  read against the perfect-knowledge canceller (Figs 10-12);
* :func:`stability_study` -> :class:`StabilityStudy`: Theorem 1 and the Lyapunov function.
"""

from lstmac.experiments.common import StudyResult
from lstmac.paper.comparison import (
    KEYS,
    TARGETS,
    PaperComparison,
    RunSetup,
    check_targets,
    paper_comparison,
    segment_check,
)
from lstmac.paper.frequency import FrequencyRoles, frequency_roles
from lstmac.paper.saturation import SaturationStudy, saturation_study
from lstmac.paper.theorem import (
    LyapunovTrace,
    StabilityStudy,
    lyapunov_figure,
    lyapunov_run,
    lyapunov_trace,
    stability_study,
    theorem_configuration,
)

__all__ = [
    "FrequencyRoles",
    "KEYS",
    "LyapunovTrace",
    "PaperComparison",
    "RunSetup",
    "SaturationStudy",
    "StabilityStudy",
    "StudyResult",
    "TARGETS",
    "check_targets",
    "frequency_roles",
    "lyapunov_figure",
    "lyapunov_run",
    "lyapunov_trace",
    "paper_comparison",
    "saturation_study",
    "segment_check",
    "stability_study",
    "theorem_configuration",
]
