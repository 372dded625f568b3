"""benchmarks/learned_summary.py: the learned rows of several learned.py runs merged beside the peers."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import learned_summary  # noqa: E402
from lstmac.experiments.benchmark import BenchmarkResult, run_benchmark  # noqa: E402


def test_the_recipe_tag_names_the_non_default_training_flags():
    assert learned_summary.recipe(["--out", "x", "--bases", "ann", "--settings", "limits"]) == ("b747", "")
    plant, tag = learned_summary.recipe(
        [
            "--plant",
            "wing-rock",
            "--val-generator",
            "4",
            "--diff-train",
            "tracking_rate=0.03",
            "--generator",
            "8",
            "--resume",
        ]
    )
    assert plant == "wing-rock" and tag == "val_generator 4, tracking_rate 0.03"
    assert (
        learned_summary.recipe(["--generator", "0", "--train-scales", "0.12", "0.5"])[1]
        == "generator 0, train_scales 0.12 0.5"
    )


def _run(folder: Path, argv: list[str], res: BenchmarkResult, learned: dict[str, str]) -> None:
    """A learned.py run folder: its run.json and both b747 cases, with ``learned`` rows (new name ->
    the peer row they copy) after the peers'."""
    data = res.to_dict()
    out = BenchmarkResult.from_dict(data)
    for name, src in learned.items():
        row = next(c for c in BenchmarkResult.from_dict(data).controllers if c.kind == src)
        row.kind = name
        out.controllers.append(row)
    (folder).mkdir(parents=True)
    (folder / "run.json").write_text(json.dumps({"argv": argv}))
    for case in ("b747-large", "b747-random"):
        (folder / case).mkdir()
        (folder / case / "benchmark_b747_limits.json").write_text(json.dumps(out.to_dict()))


def test_the_summary_keeps_every_learned_row_once_named_by_its_recipe(tmp_path, monkeypatch):
    res = run_benchmark(controllers=["baseline", "oracle"], setting="limits", n=2, seed=1, duration=8.0)
    base, oracle = ({r["controller"]: r for r in res.summary()}[k]["peak_e_y_median"] for k in ("baseline", "oracle"))
    assert base > 2 * oracle  # the two rows differ, so a copy of one is told from the other
    _run(
        tmp_path / "a",
        ["--out", "a"],
        res,
        {
            "ann+lstm (differentiable)": "oracle",
            "ann+lstm (supervised)": "baseline",
            "oracle (supervised)": "oracle",  # the peer's own row: dropped
            "baseline (supervised)": "oracle",
        },
    )  # another row: kept
    _run(
        tmp_path / "b",
        ["--out", "b", "--val-generator", "4"],
        res,
        {"ann+lstm (differentiable)": "baseline", "ann+lstm (supervised)": "baseline"},
    )
    out = tmp_path / "summary"
    monkeypatch.setattr(
        sys, "argv", ["learned_summary.py", "--runs", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]
    )
    assert learned_summary.main() == 0
    merged = BenchmarkResult.from_dict(json.loads((out / "b747-random" / "benchmark_b747_limits.json").read_text()))
    kinds = [c.kind for c in merged.controllers]
    assert kinds == [
        "baseline",
        "oracle",
        "ann+lstm (differentiable)",
        "ann+lstm (supervised)",
        "baseline (supervised)",
        "ann+lstm (differentiable, val_generator 4)",
    ]
    # the tagged row is run b's: the baseline's numbers, not run a's (the oracle's)
    rows = {r["controller"]: r for r in merged.summary()}
    assert rows["ann+lstm (differentiable, val_generator 4)"]["peak_e_y_median"] == rows["baseline"]["peak_e_y_median"]
    assert rows["ann+lstm (differentiable)"]["peak_e_y_median"] == rows["oracle"]["peak_e_y_median"]
    report = (out / "report.md").read_text()
    assert "## b747, limits" in report and "`ann+lstm (differentiable, val_generator 4)`" in report


def test_the_summary_refuses_a_folder_that_is_not_a_run(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["learned_summary.py", "--runs", str(tmp_path), "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit):
        learned_summary.main()
