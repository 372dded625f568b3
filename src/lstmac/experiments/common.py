"""What every study result shares: the result protocol, number formatting and verdict phrases.

The phrases are pure functions of the numbers they are given, so that a sentence in
report.md cannot disagree with the table above it (tests/paper/test_studies.py checks both
signs of each).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "StudyResult",
    "fmt",
    "fmt_g",
    "pct",
    "finite",
    "median",
    "ratio",
    "ratio_phrase",
    "change_phrase",
    "attribution_sentence",
    "figure_block",
    "markdown_table",
]

#: Relative differences below this read as "unchanged" / "at the same level" in the prose.
SAME = 0.01


@runtime_checkable
class StudyResult(Protocol):
    """A study's result: its numbers, its figures and its report section.

    ``key`` names it in studies.json; ``to_markdown`` must write only from the result's own
    numbers (and the figure names that ``plot`` returned).
    """

    key: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready numbers."""
        ...

    def plot(self, fig_dir: Path) -> dict[str, str]:
        """Write the figures into ``fig_dir``; return ``{figure key: file name}``."""
        ...

    def to_markdown(self, figures: Mapping[str, str] | None = None) -> str:
        """The report section; figures missing from ``figures`` are left out."""
        ...


# ------------------------------------------------------------------ numbers
def finite(x: Any) -> bool:
    """A real, finite number (not None, not NaN)."""
    return isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool) and math.isfinite(x)


def fmt(x: Any, d: int = 3) -> str:
    """Fixed point with ``d`` decimals (scientific below 1e-3); ``n/a`` for None or NaN."""
    if not finite(x):
        return "n/a"
    return f"{x:.{d}f}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2e}"


def fmt_g(x: Any, d: int = 4) -> str:
    """``d`` significant digits; ``n/a`` for None or NaN."""
    return f"{x:.{d}g}" if finite(x) else "n/a"


def pct(x: Any) -> str:
    """A fraction as a whole percentage; ``n/a`` for None or NaN."""
    return f"{100 * x:.0f} %" if finite(x) else "n/a"


def median(values: Sequence[float]) -> float:
    return float(np.median(np.asarray(values, dtype=float))) if len(values) else float("nan")


def ratio(value: Any, reference: Any, *, floor: float = 0.0) -> float | None:
    """``value / reference``, or None where the reference is not above ``floor`` (no meaningful ratio)."""
    if not (finite(value) and finite(reference)) or reference <= floor or reference <= 0:
        return None
    return float(value) / float(reference)


# ------------------------------------------------------------------ phrases
def ratio_phrase(r: float | None, reference: str, *, tol: float = 0.02) -> str:
    """How a ratio to a reference reads: "12 % above the oracle's", "within 2 % of ...", "5 % below ..."."""
    if r is None or not finite(r):
        return f"not comparable with {reference}"
    if abs(r - 1.0) <= tol:
        return f"within {100 * tol:.0f} % of {reference}"
    if r > 1.0:
        return f"{100 * (r - 1.0):.0f} % above {reference}"
    return f"{100 * (1.0 - r):.0f} % below {reference}"


def change_phrase(before: float, after: float, what: str, *, unit: str = "", d: int = 3, tol: float = SAME) -> str:
    """The change from ``before`` to ``after`` in words: "lowers X by 11 % (79.0 -> 70.0 deg)"."""
    u = f" {unit}" if unit else ""
    nums = f"({fmt(before, d)} -> {fmt(after, d)}{u})"
    if not (finite(before) and finite(after)):
        return f"changes {what} {nums}"
    scale = max(abs(before), abs(after))
    if scale == 0 or abs(after - before) <= tol * scale:
        return f"leaves {what} unchanged {nums}"
    rel = abs(after - before) / abs(before) if before else float("inf")
    how = f" by {100 * rel:.0f} %" if math.isfinite(rel) else ""
    return f"{'raises' if after > before else 'lowers'} {what}{how} {nums}"


def attribution_sentence(none: float, blind: float, informed: float, what: str) -> str:
    """Split the change ``none -> informed`` of a metric into what ``blind`` already achieves and the rest.

    ``none``: the LSTM without information; ``informed``: the rate-informed one; ``blind``:
    the rate-informed networks with their flag input zeroed.  The sentence follows the signs:
    a share in [0, 1] is split, a share above 1 means the flag gives part of it back, a
    negative share means zeroing the flag is worse than no information at all.
    """
    total = none - informed
    if not all(finite(v) for v in (none, blind, informed)) or abs(total) <= SAME * max(
        abs(none), abs(informed), 1e-300
    ):
        return (
            f"The rate-informed LSTM leaves the {what} where the LSTM without information has it "
            f"({fmt_g(none, 3)} vs {fmt_g(informed, 3)}), so there is no change to attribute."
        )
    kind = "reduction" if total > 0 else "increase"
    share = (none - blind) / total
    head = (
        f"Of the {kind} in {what} from the LSTM without information to the rate-informed one "
        f"({fmt_g(none, 3)} -> {fmt_g(informed, 3)}), "
    )
    if share > 1.0 + SAME:
        return head + (
            f"the networks with u_r zeroed already achieve {100 * share:.0f} % "
            f"({fmt_g(blind, 3)}): the flag gives back {100 * (share - 1.0):.0f} % of it."
        )
    if share < -SAME:
        return head + (
            f"none is there with u_r zeroed ({fmt_g(blind, 3)}, on the other side of the LSTM without "
            f"information): the flag accounts for all of it and more."
        )
    share = min(max(share, 0.0), 1.0)
    if share >= 1.0 - SAME:
        return head + f"all is already there with u_r zeroed ({fmt_g(blind, 3)}): the flag adds nothing to it."
    if share <= SAME:
        return head + f"nothing is there with u_r zeroed ({fmt_g(blind, 3)}): it is all the flag's."
    return head + (
        f"{100 * share:.0f} % is already there with u_r zeroed ({fmt_g(blind, 3)}, training under "
        f"the limits), the other {100 * (1.0 - share):.0f} % is the flag's."
    )


# ------------------------------------------------------------------ markdown
def figure_block(figures: Mapping[str, str] | None, key: str, title: str | None = None) -> list[str]:
    """Markdown lines of one figure (nothing when it was not drawn)."""
    if not figures or key not in figures:
        return []
    lines = [f"### {title}\n"] if title else []
    return [*lines, f"![{key}](figures/{figures[key]})", ""]


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """A markdown table's lines."""
    return [
        "| " + " | ".join(header) + " |",
        "| " + " | ".join("---" for _ in header) + " |",
        *("| " + " | ".join(r) + " |" for r in rows),
    ]
