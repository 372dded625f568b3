"""`lstmac tune` and `lstmac benchmark` killed part-way, then resumed, end with the files of an
uninterrupted run (timings aside); Ctrl-C stops a search like training: one line, the finished
units saved, Optuna's traceback never shown."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from lstmac.cli import main

BENCH = ["benchmark", "--controllers", "baseline", "--n", "2", "--duration", "2", "--setting", "all", "--quiet"]
TUNE = ["tune", "--setting", "limits", "--trials", "2", "--quiet"]


def _killed(args: list[str], out, after_units: int) -> subprocess.CompletedProcess:
    """The command in another process, killed with SIGKILL right after its n-th unit is committed."""
    env = {**os.environ, "LSTMAC_FAULT": f"unit-saved:{after_units}", "LSTMAC_CPU_DEVICES": "1"}
    return subprocess.run(
        [sys.executable, "-m", "lstmac.cli", *args, "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )


def _without_seconds(obj):
    if isinstance(obj, dict):
        return {k: _without_seconds(v) for k, v in obj.items() if k not in ("seconds", "total_s")}
    if isinstance(obj, list):
        return [_without_seconds(v) for v in obj]
    return obj


@pytest.mark.slow
def test_benchmark_killed_during_a_setting_resumes_bit_identical(tmp_path):
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert main([*BENCH, "--out", str(whole)]) == 0
    proc = _killed(BENCH, cut, after_units=1)  # ideal is done; killed as limits begins
    assert proc.returncode == -9, proc.stderr
    manifest = json.loads((cut / "manifest.json").read_text())
    assert manifest["units"] == ["ideal/baseline"] and not manifest["complete"]
    assert main([*BENCH, "--out", str(cut)]) == 2  # not silently restarted
    assert main([*BENCH, "--out", str(cut), "--resume"]) == 0
    for setting in ("ideal", "limits", "real"):
        a = json.loads((whole / f"benchmark_b747_{setting}.json").read_text())
        b = json.loads((cut / f"benchmark_b747_{setting}.json").read_text())
        assert _without_seconds(a) == _without_seconds(b)
        assert (whole / f"runs_b747_{setting}.csv").read_text() == (cut / f"runs_b747_{setting}.csv").read_text()
        assert (whole / f"table_b747_{setting}.md").read_text() == (cut / f"table_b747_{setting}.md").read_text()
    assert json.loads((cut / "manifest.json").read_text())["complete"]
    # another benchmark into it is refused (tests/store/test_runfolder.py: --overwrite replaces it cleanly)
    one = ["benchmark", "--controllers", "baseline", "--n", "2", "--duration", "2", "--setting", "ideal", "--quiet"]
    assert main([*one, "--out", str(cut)]) == 2


@pytest.mark.slow
def test_tune_killed_after_a_search_resumes_bit_identical(tmp_path, capsys):
    pytest.importorskip("optuna")
    args = [*TUNE, "--controllers", "l1", "mrac"]
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert main([*args, "--out", str(whole)]) == 0
    proc = _killed(args, cut, after_units=1)  # the l1 search is saved; killed before mrac's
    assert proc.returncode == -9, proc.stderr
    assert json.loads((cut / "manifest.json").read_text())["units"] == ["limits/l1"]
    assert main([*args, "--out", str(cut), "--resume"]) == 0
    assert (whole / "tuned.toml").read_text() == (cut / "tuned.toml").read_text()
    for kind in ("l1", "mrac"):
        a = json.loads((whole / f"trials_b747_limits_{kind}.json").read_text())
        b = json.loads((cut / f"trials_b747_limits_{kind}.json").read_text())
        assert _without_seconds(a) == _without_seconds(b)
    capsys.readouterr()
    # a folder of another command or config is refused, naming the difference
    assert main([*TUNE, "--controllers", "l1", "--out", str(cut), "--resume"]) == 2
    assert "differs in: kinds" in capsys.readouterr().err
    assert main([*BENCH, "--out", str(cut), "--resume"]) == 2
    assert "output of `lstmac tune`, not of `lstmac benchmark`" in capsys.readouterr().err


@pytest.mark.slow  # whole commands, interrupts and resumes: the end-to-end tier
def test_tune_interrupted_stops_in_one_line_and_keeps_what_finished(tmp_path, capsys, monkeypatch):
    pytest.importorskip("optuna")
    from lstmac.experiments import tuning

    real = tuning.Objective.evaluate
    calls = []

    def interrupted(self, tables):
        calls.append(self.kind)
        if self.kind == "mrac" and calls.count("mrac") == 2:  # Ctrl-C in the second search's second trial
            raise KeyboardInterrupt
        return real(self, tables)

    monkeypatch.setattr(tuning.Objective, "evaluate", interrupted)
    out = tmp_path / "t"
    code = main([*TUNE, "--controllers", "l1", "mrac", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 130
    assert err.splitlines() == [
        f"lstmac tune: interrupted; 1 of 2 searches (a kind in a setting) finished and "
        f"saved in {out}: run the same command with --resume to do the rest"
    ]
    assert "Traceback" not in err and "Trial" not in err
    assert json.loads((out / "manifest.json").read_text())["units"] == ["limits/l1"]


@pytest.mark.slow  # whole commands, interrupts and resumes: the end-to-end tier
def test_a_resumed_tune_runs_again_only_the_searches_whose_ranges_were_widened_past_their_optimum(
    tmp_path, monkeypatch
):
    pytest.importorskip("optuna")
    import lstmac.experiments.tuning as tuning
    from lstmac.store.runfolder import RunFolder

    # one trial: the defaults (omega 20, F = G = 10); omega's range ends at 20, where L1's optimum then sits
    monkeypatch.setitem(tuning.SPACES, "l1", {**tuning.SPACES["l1"], "l1.omega": (1.0, 20.0)})
    plan = tuning.plan_tuning(kinds=["l1", "ann"], settings=["limits"], trials=1, duration=2.0)
    with RunFolder(tmp_path / "t", command="tune", identity=plan.identity(), resume=False) as folder:
        first = tuning.tune_all(plan, folder=folder)
    assert first[0].best["l1"]["omega"] == 20.0
    ran = []
    real_tune = tuning.tune

    def counting(kind, **kw):
        ran.append(kind)
        return real_tune(kind, **kw)

    monkeypatch.setattr(tuning, "tune", counting)

    def resumed():
        with RunFolder(tmp_path / "t", command="tune", identity=plan.identity(), resume=True) as folder:
            return tuning.tune_all(plan, folder=folder)

    assert [r.best for r in resumed()] == [r.best for r in first] and ran == []  # same ranges: taken back
    monkeypatch.setitem(tuning.SPACES, "ann", {"ann.F": (0.01, 1e4)})  # widened at the end F is far from
    assert resumed()[1].best == first[1].best and ran == []
    monkeypatch.setitem(tuning.SPACES, "l1", {**tuning.SPACES["l1"], "l1.omega": (1.0, 100.0)})  # past omega 20
    widened = resumed()
    assert ran == ["l1"] and widened[0].to_dict()["space"]["l1.omega"] == [1.0, 100.0]
    # started from the earlier best: the search over the wider range never ends above it
    assert widened[0].trials[0]["params"] == first[0].trials[0]["params"]
    assert widened[0].best_value <= first[0].best_value
