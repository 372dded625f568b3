"""``lstmac compare``: campaign files checked before any work, and a campaign killed mid-run and resumed
gives the tables of an uninterrupted run."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lstmac import ConfigError
from lstmac.experiments.campaign import load_campaign

ROOT = Path(__file__).resolve().parents[2]

#: a b747 run's metrics, as a stand-in row's runs carry them (the table's, and each state's error)
RUN_METRICS = (
    *(
        f"{name}{unit}"
        for name in ("peak_e_y", "rms_e_y", "peak_e_alpha", "rms_e_alpha", "peak_e_q", "rms_e_q")
        + ("peak_rate_u", "total_variation_u")
        for unit in ("", "_deg")
    ),
    "frac_rate_sat",
)

TINY = """
title = "tiny"
settings = ["limits"]
peers = ["baseline", "ann"]
bounds = ["oracle", "mpc-measured"]
[[case]]
name = "rand"
plant = "b747"
schedule = "random"
runs = 2
bound_runs = 1
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "campaign.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "change, words",
    [
        (('peers = ["baseline", "ann"]', 'peers = ["baseline", "bogus"]'), "unknown peers ['bogus']"),
        (('peers = ["baseline", "ann"]', 'peers = ["baseline", "mpc"]'), "unknown peers ['mpc']"),
        (('bounds = ["oracle", "mpc-measured"]', 'bounds = ["ann"]'), "unknown bounds ['ann']"),
        (("bound_runs = 1", "bound_runs = 3"), "bound_runs 3 exceeds its 2 runs"),
        (('plant = "b747"', 'plant = "b777"'), "unknown plant 'b777'"),
        (('settings = ["limits"]', 'settings = ["limits", "limits"]'), "settings repeat a name"),
        (("runs = 2", "runs = 0"), "runs"),
        (('title = "tiny"', 'title = "tiny"\nbogus = 1'), "bogus"),
        (("bound_runs = 1", 'bound_runs = 1\n[[chain]]\nmethod = "differentiable"'), "needs its episodes"),
        (("bound_runs = 1", 'bound_runs = 1\n[[chain]]\nbase = "pid"'), "unknown base law 'pid'"),
        (("bound_runs = 1", 'bound_runs = 1\n[[chain]]\ninputs = ["jump"]'), "unknown compensator input"),
        (("bound_runs = 1", 'bound_runs = 1\n[[chain]]\ninputs = ["error", "flag"]'), "adds the rate flag itself"),
        (('title = "tiny"', 'title = "tiny"\ntuned = "nowhere.toml"'), "the tuned file nowhere.toml does not exist"),
    ],
)
def test_a_bad_campaign_is_refused_naming_the_problem(tmp_path: Path, change: tuple[str, str], words: str) -> None:
    path = _write(tmp_path, TINY.replace(*change))
    with pytest.raises(ConfigError, match="campaign file") as err:
        load_campaign(path)
    assert words in str(err.value)


def test_a_malformed_campaign_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="malformed campaign file"):
        load_campaign(_write(tmp_path, "title = ["))
    with pytest.raises(ConfigError, match="cannot read campaign file"):
        load_campaign(tmp_path / "none.toml")


def test_the_projects_campaigns_are_valid_and_name_their_rows() -> None:
    for path in sorted((ROOT / "campaigns").glob("*.toml")):
        campaign, digest = load_campaign(path)
        assert len(digest) == 64
        for case in campaign.case:
            rows = campaign.rows(case.plant)
            assert rows[: len(campaign.peers[:2])] == campaign.peers[:2]
            assert set(campaign.learned_labels(case.plant)) <= set(rows)


def test_a_chain_names_its_rows_after_its_base_method_and_inputs(tmp_path: Path) -> None:
    chains = """
[[chain]]
base = "baseline"
method = "warm"
episodes = 4
inputs = ["residual", "error"]
[[chain]]
base = "cl-mrac"
inputs = ["residual"]
position = "modelled"
[[chain]]
network = "gru"
[[chain]]
base = "baseline"
method = "warm"
episodes = 4
inputs = ["residual", "error"]
train = { hidden_size = 32 }
"""
    campaign, _ = load_campaign(_write(tmp_path, TINY + chains))
    assert campaign.learned_labels("b747") == [
        "lstm (warm, residual+error)",
        "cl-mrac+lstm (residual, modelled)",
        "ann+gru",
        "lstm (warm, residual+error, 32 hidden)",  # the same chain but for its size: its own row
    ]
    layer = campaign.chain[1].chain(("limits",)).input_layer()
    assert layer == {"controller": {"lstm": {"inputs": ["residual"], "position": "modelled"}}}


def test_a_unit_reports_its_wall_and_compile_seconds_and_the_report_shows_them() -> None:
    import jax
    import jax.numpy as jnp

    from lstmac.experiments.compare import add_clock, run_unit, stage_timings
    from lstmac.experiments.compare_report import timing_lines

    def unit(n: int) -> float:
        return float(jax.jit(lambda x: jnp.sin(x) * n)(jnp.arange(3.0)).sum())

    ran = run_unit(unit, None, (7,))
    assert ran["data"] == pytest.approx(7 * float(jnp.sin(jnp.arange(3.0)).sum()))
    clock = ran["clock"]
    assert clock["seconds"] > 0 and clock["compile"] > 0 and clock["trace"] > 0
    assert clock["seconds"] >= clock["compile"]
    stage: dict[str, float] = {}
    add_clock(stage, clock)
    add_clock(stage, clock)
    assert stage["units"] == 2 and stage["compile"] == pytest.approx(2 * clock["compile"])
    # "train": 12.0, an earlier version's stage wall time, kept apart from the unit type "train"
    timings = stage_timings({"train": 12.0, "row": stage, "stage rows": {"wall": 30.0}})
    assert timings["stage train"] == {"wall": 12.0} and "train" not in timings
    lines = "\n".join(timing_lines(timings))
    assert f"| row | 2 | {2 * clock['seconds']:.0f} |" in lines and "| all units | 2 |" in lines
    assert "| stage train (wall) | | 12 |" in lines and "| stage rows (wall) | | 30 |" in lines
    assert "| total wall | | 42 |" in lines


def _compare(tmp_path: Path, out: Path, *args: str, fault: str | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "LSTMAC_FAULT"}
    if fault:
        env["LSTMAC_FAULT"] = fault
    cmd = [
        sys.executable,
        "-c",
        "from lstmac.cli import main; raise SystemExit(main())",
        "compare",
        str(tmp_path / "campaign.toml"),
        "--out",
        str(out),
        "--quiet",
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)


def _tables(out: Path) -> dict[str, str]:
    """Every table of a campaign folder (the per-run CSVs and the markdown tables; the table CSVs also
    hold each row's wall time, which differs between runs)."""
    return {
        p.relative_to(out).as_posix(): p.read_text()
        for p in sorted(out.rglob("*_b747_limits.*"))
        if p.suffix == ".md" or p.name.startswith("runs_")
    }


@pytest.mark.slow
def test_a_campaign_killed_mid_run_and_resumed_gives_the_tables_of_an_uninterrupted_run(tmp_path: Path) -> None:
    _write(tmp_path, TINY)
    whole = _compare(tmp_path, tmp_path / "whole")
    assert whole.returncode == 0, whole.stderr
    killed = _compare(tmp_path, tmp_path / "cut", fault="unit-saved:2")  # SIGKILL after the second unit
    assert killed.returncode == -9, killed.stderr
    refused = _compare(tmp_path, tmp_path / "cut")
    assert refused.returncode == 2 and "--resume" in refused.stderr
    resumed = _compare(tmp_path, tmp_path / "cut", "--resume")
    assert resumed.returncode == 0, resumed.stderr
    a, b = _tables(tmp_path / "whole"), _tables(tmp_path / "cut")
    assert a and a == b
    report = (tmp_path / "cut" / "report.md").read_text()
    assert "SHA-256" in report and "mpc-measured" in report
    assert "| row |" in report  # the wall-time table, per unit type
    # the wall-time table counts the killed run's finished units too: every unit once, as the whole run's
    counted = [
        re.search(r"^\| all units \| (\d+) \|", r, re.M)
        for r in (report, (tmp_path / "whole" / "report.md").read_text())
    ]
    assert counted[0] and counted[1] and counted[0].group(1) == counted[1].group(1)


@pytest.mark.slow
def test_a_resumed_campaign_runs_again_only_the_rows_whose_values_changed(tmp_path: Path) -> None:
    """The one resume mechanism: a saved row is taken back only where it would run with the same values."""
    tuned = tmp_path / "tuned.toml"
    tuned.write_text("[b747.limits.l1.l1]\nomega = 20.0\n")
    _write(
        tmp_path,
        f'settings = ["limits"]\npeers = ["baseline", "l1"]\ntuned = "{tuned}"\n'
        '[[case]]\nname = "rand"\nschedule = "random"\nruns = 1\n',
    )
    first = _compare(tmp_path, tmp_path / "out")
    assert first.returncode == 0, first.stderr
    tuned.write_text("[b747.limits.l1.l1]\nomega = 7.0\n")
    again = subprocess.run(
        [
            sys.executable,
            "-c",
            "from lstmac.cli import main; raise SystemExit(main())",
            "compare",
            str(tmp_path / "campaign.toml"),
            "--out",
            str(tmp_path / "out"),
            "--resume",
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert again.returncode == 0, again.stderr
    assert "run again: row/rand/limits/l1" in again.stderr and "row/rand/limits/baseline done" not in again.stderr


@pytest.mark.slow
def test_a_campaign_on_a_local_cluster_gives_the_tables_of_a_run_here(tmp_path: Path) -> None:
    _write(tmp_path, TINY)
    here = _compare(tmp_path, tmp_path / "here")
    assert here.returncode == 0, here.stderr
    spread = _compare(tmp_path, tmp_path / "cluster", "--workers", "2")
    assert spread.returncode == 0, spread.stderr
    a, b = _tables(tmp_path / "here"), _tables(tmp_path / "cluster")
    assert a and a == b


def test_the_compilation_cache_is_the_folder_s_unless_the_environment_names_one(tmp_path: Path, monkeypatch) -> None:
    from lstmac._jax import compilation_cache_dir

    monkeypatch.delenv("LSTMAC_COMPILATION_CACHE", raising=False)
    monkeypatch.delenv("LSTMAC_NO_COMPILATION_CACHE", raising=False)
    assert compilation_cache_dir(tmp_path) == str(tmp_path / "jax-cache")
    monkeypatch.setenv("LSTMAC_COMPILATION_CACHE", str(tmp_path / "shared"))
    assert compilation_cache_dir(tmp_path / "a") == compilation_cache_dir(tmp_path / "b") == str(tmp_path / "shared")
    monkeypatch.setenv("LSTMAC_NO_COMPILATION_CACHE", "1")
    assert compilation_cache_dir(tmp_path) is None


@pytest.mark.parametrize(
    "chain, words",
    [
        ('method = "warm"\nepisodes = 4\n[chain.train]\nmethod = "paper"\n', "the chain sets these for each stage"),
        ('method = "warm"\nepisodes = 4\n[chain.differentiable]\nepisodes = 9\n', "the chain sets these"),
        ('method = "warm"\nepisodes = 4\n[chain.train]\nscales = [-1.0]\n', "[chain.train]: scales.0"),
        ('method = "warm"\nepisodes = 4\n[chain.differentiable]\nkeep_start = true\nkeep_best = false\n', "keep_start"),
        ('method = "supervised"\n[chain.differentiable]\nlr = 0.001\n', "no differentiable stage"),
        ('method = "supervised"\nepisodes = 4\n[chain.train]\ntracking_peak = 2.0\n', "tracking_peak"),
    ],
)
def test_a_chain_s_train_values_are_checked_as_its_stages_read_them(tmp_path: Path, chain: str, words: str) -> None:
    path = _write(tmp_path, TINY + "[[chain]]\n" + chain)
    with pytest.raises(ConfigError, match=re.escape(words)):
        load_campaign(path)


def test_the_clairvoyant_s_schedules_are_the_first_whose_start_holds() -> None:
    from lstmac.experiments.compare import pick_of

    row = {"kind": "clairvoyant"}
    held = {i: {"i": i, "row": row} for i in range(3)}
    assert pick_of(held, runs=5, bound_runs=3) == ({"idx": [0, 1, 2], "skipped": [], "rows": [row] * 3}, [])
    one_off = {**held, 1: {"i": 1, "skipped": "the start diverges"}}
    assert pick_of(one_off, runs=5, bound_runs=3) == (None, [3])  # one more in the place of schedule 1
    pick, todo = pick_of({**one_off, 3: {"i": 3, "row": row}}, runs=5, bound_runs=3)
    assert todo == [] and pick == {"idx": [0, 2, 3], "skipped": [[1, "the start diverges"]], "rows": [row] * 3}
    short, todo = pick_of(one_off, runs=3, bound_runs=3)  # no schedule left to replace it
    assert todo == [] and short is not None and short["idx"] == [0, 2]


class _HereCluster:
    """A cluster stand-in: its map runs the tasks here, in order."""

    def map(self, fn, args, *, keys, progress):
        out = []
        for i, (a, key) in enumerate(zip(args, keys), 1):
            out.append(fn(*a))
            progress(i, len(args), key, out[-1])
        return out


@pytest.mark.parametrize("cluster", [False, True])
def test_a_schedule_passed_over_is_replaced_and_the_bounds_run_on_the_chosen_ones(
    tmp_path: Path, monkeypatch, cluster: bool
) -> None:
    """The campaign's stages, with its units replaced by stand-ins that record their calls.  Here the bounds
    run once, after the pick; on a cluster at once on the first schedules, and again on the clairvoyant's
    once its start diverged on one.  A resumed run takes every unit back and runs none."""
    from lstmac.experiments import compare as C
    from lstmac.store.runfolder import RunFolder

    calls: list[tuple[str, ...]] = []

    def row(_c, case, setting, kind, _models):
        calls.append(("row", kind))
        return {"kind": kind, "metrics": {"peak_e_y": [0.0]}, "seconds": 0.0, "config": {}}

    def pick(_c, case, setting, i):
        calls.append(("pick", str(i)))
        return {"i": i, "skipped": "the start diverges"} if i == 0 else {"i": i, "row": {"kind": "clairvoyant"}}

    def ref(_c, case, setting, kind, idx):
        calls.append(("bound", kind, str(idx)))
        return {"kind": kind, "metrics": {}, "seconds": 0.0, "config": {}, "idx": sorted(idx)}

    monkeypatch.setattr(C, "unit_row", row)
    monkeypatch.setattr(C, "unit_pick", pick)
    monkeypatch.setattr(C, "unit_ref", ref)
    monkeypatch.setattr(C.CampaignRun, "_current", lambda self, u, d, a: ("idx" not in d) or d["idx"] == a[4])
    text = TINY.replace('"mpc-measured"', '"mpc-measured", "clairvoyant"').replace("runs = 2", "runs = 3")
    campaign, _ = load_campaign(_write(tmp_path, text))
    for resume in (False, True):
        calls.clear()
        with RunFolder(tmp_path / "out", command="compare", identity=C.identity(campaign), resume=resume) as folder:
            run = C.CampaignRun(campaign, folder, tmp_path / "out", cluster=_HereCluster() if cluster else None)
            done = run.tables({})
        assert done["pick/rand/limits"]["idx"] == [1] and done["pick/rand/limits"]["skipped"][0][0] == 0
        assert done["bound/rand/limits/mpc-measured"]["idx"] == [1]
        if resume:
            assert calls == []
        else:
            assert [c for c in calls if c[0] == "pick"] == [("pick", "0"), ("pick", "1")]
            bounds = [("bound", "mpc-measured", "[0]")] if cluster else []
            assert [c for c in calls if c[0] == "bound"] == [*bounds, ("bound", "mpc-measured", "[1]")]


def test_a_folder_of_the_earlier_version_keeps_its_whole_pick_and_its_bounds(tmp_path: Path, monkeypatch) -> None:
    """An earlier version saved the clairvoyant's pick as one unit and its bounds without their schedules:
    a resumed run takes both back and runs neither."""
    from lstmac.experiments import compare as C
    from lstmac.store.runfolder import RunFolder

    calls: list[str] = []
    monkeypatch.setattr(C, "unit_pick", lambda *a: calls.append("pick"))
    monkeypatch.setattr(C, "unit_ref", lambda *a: calls.append("bound"))
    monkeypatch.setattr(C.CampaignRun, "_current", lambda self, u, d, a: ("idx" not in d) or d["idx"] == a[4])
    text = TINY.replace('"mpc-measured"', '"mpc-measured", "clairvoyant"').replace('"baseline", "ann"', '"baseline"')
    campaign, _ = load_campaign(_write(tmp_path, text))
    out = tmp_path / "out"
    runs = {"metrics": {"peak_e_y": [0.0]}, "seconds": 0.0, "config": {}}
    with RunFolder(out, command="compare", identity=C.identity(campaign)) as folder:
        folder.save_unit("pick/rand/limits", {"idx": [1], "skipped": [[0, "diverges"]], "rows": []})
        folder.save_unit("bound/rand/limits/mpc-measured", {"kind": "mpc-measured", **runs})
        for kind in ("baseline", "oracle"):
            folder.save_unit(f"row/rand/limits/{kind}", {"kind": kind, **runs})
    with RunFolder(out, command="compare", identity=C.identity(campaign), resume=True) as folder:
        done = C.CampaignRun(campaign, folder, out).tables({})
    assert calls == [] and done["pick/rand/limits"]["idx"] == [1]
    assert done["bound/rand/limits/mpc-measured"]["kind"] == "mpc-measured"


def test_reuse_takes_the_matching_peers_and_bounds_of_another_folder_and_runs_only_the_rest(
    tmp_path: Path, monkeypatch
) -> None:
    """``--reuse``: the peers' rows, the clairvoyant's schedules and the bounds that another campaign's folder
    finished on a case of the same name and spec are copied, and run nowhere again; a row saved with other
    values than now runs again; a case of another spec gives nothing; a learned row is never taken."""
    from lstmac.experiments import compare as C
    from lstmac.store.runfolder import RunFolder, RunFolderError, read_units

    calls: list[tuple[str, ...]] = []
    stale = {"ann"}

    def row(_c, case, setting, kind, _models):
        calls.append(("row", kind))
        return {"kind": kind, "metrics": {"peak_e_y": [0.0]}, "seconds": 0.0, "config": {"stale": kind in stale}}

    def pick(_c, case, setting, i):
        calls.append(("pick", str(i)))
        return {"i": i, "row": {"kind": "clairvoyant", "config": {}}}

    def ref(_c, case, setting, kind, idx):
        calls.append(("bound", kind))
        return {"kind": kind, "metrics": {}, "seconds": 0.0, "config": {}, "idx": sorted(idx)}

    def current(self, u, d, a):
        return not d.get("config", {}).get("stale") and (("idx" not in d) or d["idx"] == a[4])

    monkeypatch.setattr(C, "unit_row", row)
    monkeypatch.setattr(C, "unit_pick", pick)
    monkeypatch.setattr(C, "unit_ref", ref)
    monkeypatch.setattr(C.CampaignRun, "_current", current)
    text = TINY.replace('"mpc-measured"', '"mpc-measured", "clairvoyant"')
    first, _ = load_campaign(_write(tmp_path, text))
    with RunFolder(tmp_path / "a", command="compare", identity=C.identity(first)) as folder:
        C.CampaignRun(first, folder, tmp_path / "a").tables({})
    ran_first = list(calls)
    assert ("row", "baseline") in ran_first and ("bound", "mpc-measured") in ran_first

    stale.clear()  # the second campaign's ann runs with values the first's did not have
    chain = '\n[[chain]]\nplant = "b747"\nbase = "ann"\nmethod = "warm"\nepisodes = 2\n'
    second, _ = load_campaign(_write(tmp_path, text.replace('title = "tiny"', 'title = "second"') + chain))
    with RunFolder(tmp_path / "b", command="compare", identity=C.identity(second)) as folder:
        run = C.CampaignRun(second, folder, tmp_path / "b")
        taken = run.adopt([tmp_path / "a"])
        learned = second.learned_labels("b747")[0]
        assert not run._adoptable(first, f"row/rand/limits/{learned}", {"kind": learned, "config": {}})
        calls.clear()
        done = run.tables({})
    assert taken[0]["units"] == len(ran_first) - 1 and taken[0]["folder"] == str(tmp_path / "a")
    assert calls == [("row", "ann")]
    assert done["pick/rand/limits"]["idx"] == [0]

    other, _ = load_campaign(_write(tmp_path, text.replace("runs = 2", "runs = 3")))
    with RunFolder(tmp_path / "c", command="compare", identity=C.identity(other)) as folder:
        assert C.CampaignRun(other, folder, tmp_path / "c").adopt([tmp_path / "a"]) == []
        with pytest.raises(RunFolderError, match="own --out"):
            C.CampaignRun(other, folder, tmp_path / "c").adopt([tmp_path / "c"])
    with RunFolder(tmp_path / "t", command="tune", identity={}) as folder:
        pass
    with pytest.raises(RunFolderError, match="lstmac tune"):
        read_units(tmp_path / "t", "compare")
    with pytest.raises(RunFolderError, match="does not exist"):
        read_units(tmp_path / "missing", "compare")


def test_the_report_reads_each_learned_row_against_the_lowest_peer_and_the_measured_limit(tmp_path: Path) -> None:
    """The report's "against the peers" table: the ratios to the lowest peer's figures, the best peer's total
    variation and divergences, the share of the gap to mpc-measured closed on the subset, and the fixed case
    over mpc-measured, each computed here from the same runs."""
    import json

    import numpy as np

    from lstmac.experiments.benchmark_result import BenchmarkResult, ControllerRuns
    from lstmac.experiments.compare_report import against_peers

    rng = np.random.default_rng(0)
    scale = {"l1": 1.0, "indi": 1.2, "mpc-measured": 0.5, "lstm (warm, residual+error)": 0.8}
    base = rng.uniform(1.0, 2.0, size=(len(RUN_METRICS), 6))

    def result(n: int, kinds: list[str]) -> BenchmarkResult:
        runs = []
        for k in kinds:
            m = {key: base[i, :n] * scale[k] * (1.0 + 0.1 * i) for i, key in enumerate(RUN_METRICS)}
            m["diverged"] = np.zeros(n)
            runs.append(ControllerRuns(k, m, 1.0))
        return BenchmarkResult(
            "b747", "real", "random", n, 0, list(range(n)), 60.0, 0.01, "q", {"y": "deg/s", "u": "deg"}, runs, None
        )

    learned = "lstm (warm, residual+error)"
    for folder, stem, n, kinds in (
        ("mc", "benchmark", 6, ["l1", "indi", learned]),
        ("mc", "refs", 3, ["l1", "indi", "mpc-measured", learned]),
        ("large", "benchmark", 1, ["l1", "mpc-measured", learned]),
    ):
        (tmp_path / folder).mkdir(exist_ok=True)
        (tmp_path / folder / f"{stem}_b747_real.json").write_text(json.dumps(result(n, kinds).to_dict()))
    text = TINY.replace('name = "rand"', 'name = "mc"').replace('["limits"]', '["real"]')
    text += '[[case]]\nname = "large"\nplant = "b747"\nschedule = "paper-test"\n'
    campaign, _ = load_campaign(_write(tmp_path, text))
    lines = "\n".join(against_peers(tmp_path, campaign))
    row = next(line for line in lines.splitlines() if line.startswith(f"| `{learned}`"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1].endswith("[0.80, 0.80]") and cells[2].endswith("[0.80, 0.80]")  # 0.8 x l1's, the lowest
    assert "`l1`" in lines and cells[4] == "0/6"
    assert cells[5] == "0.40 / 0.40"  # (1 - 0.8) / (1 - 0.5) of the gap between l1 and the limit
    assert cells[6] == "1.600 / 1.600"  # 0.8 / 0.5 of mpc-measured's on the fixed case


def test_every_stage_of_a_chain_and_its_pretraining_train_at_the_chain_s_network_size(
    tmp_path: Path, monkeypatch
) -> None:
    """``[chain.train] hidden_size`` shapes the pretraining too: a stage warm-starts from it (a 32-unit chain
    had pretrained at 128 units, and its first stage could not start from that model)."""
    from types import SimpleNamespace

    from lstmac.experiments import chain as CH

    sizes: list[tuple[str, int]] = []

    def stand_in(cfg, folder, seeds, **_kw):
        sizes.append((folder.relative_to(tmp_path).as_posix(), cfg.train.hidden_size))
        return SimpleNamespace(out=folder, normalisation=None, model_dirs=[folder]), [None]

    monkeypatch.setattr(CH, "_train", stand_in)
    spec = CH.Chain(
        plant="b747", base="baseline", method="warm", episodes=4, inputs=("residual", "error"), train={"hidden_size": 8}
    )
    CH.train_chain(spec, tmp_path)
    assert sizes[0][0] == "ideal" and len(sizes) == 1 + 2 * 3
    assert {n for _, n in sizes} == {8}


def test_a_chain_takes_another_chain_s_pretraining_of_the_same_config_and_seeds(tmp_path: Path, monkeypatch) -> None:
    """Chains over one base law and network share their pretraining (the same config and seeds give the same
    weights: measured, the ANN chains of campaigns/learned.toml); another network, other seeds or an
    unfinished pretraining are trained, not taken."""
    import json
    from types import SimpleNamespace

    from lstmac.config.schema import dump_config
    from lstmac.experiments import chain as CH

    trained: list[str] = []

    def stand_in(cfg, folder, seeds, **_kw):  # writes what a finished training leaves
        trained.append(folder.relative_to(tmp_path).as_posix())
        folder.mkdir(parents=True, exist_ok=True)
        if not (folder / "config.toml").exists():
            dump_config(cfg, folder / "config.toml")
            (folder / "run.json").write_text(json.dumps({"seeds": list(seeds), "seconds": 1.0}))
            (folder / "checkpoint").mkdir()
            (folder / "checkpoint" / "state.json").write_text(json.dumps({"episode": cfg.train.episodes}))
            for s in seeds:
                (folder / f"seed-{s}" / "model").mkdir(parents=True)
                (folder / f"seed-{s}" / "model" / "model.json").write_text("{}")
        return SimpleNamespace(out=folder, normalisation=None, model_dirs=[folder] * len(seeds)), [None] * len(seeds)

    monkeypatch.setattr(CH, "_train", stand_in)
    warm = dict(plant="b747", base="ann", method="warm", episodes=4, seeds=(0, 1), settings=("limits",))
    CH.train_chain(CH.Chain(**warm), tmp_path / "a")
    assert trained[0] == "a/ideal"
    lines: list[str] = []
    trained.clear()
    others = [tmp_path / "c" / "ideal", tmp_path / "a" / "ideal"]  # c's does not exist: passed over
    CH.train_chain(
        CH.Chain(**{**warm, "method": "differentiable"}), tmp_path / "b", pretrained=others, log=lines.append
    )
    assert (tmp_path / "b" / "ideal" / "taken_from.json").exists() and "b/ideal" in trained  # taken back, not trained
    assert (tmp_path / "b" / "ideal" / "config.toml").read_bytes() == (
        tmp_path / "a" / "ideal" / "config.toml"
    ).read_bytes()
    assert any("taken from" in line for line in lines)
    for other, name in ((dict(network="gru"), "g"), (dict(seeds=(0, 2)), "s")):
        CH.train_chain(CH.Chain(**{**warm, **other}), tmp_path / name, pretrained=[tmp_path / "a" / "ideal"])
        assert not (tmp_path / name / "ideal" / "taken_from.json").exists()
    state = tmp_path / "a" / "ideal" / "checkpoint" / "state.json"
    state.write_text(json.dumps({"episode": 1}))  # an unfinished pretraining
    CH.train_chain(CH.Chain(**{**warm, "method": "supervised"}), tmp_path / "u", pretrained=[tmp_path / "a" / "ideal"])
    assert not (tmp_path / "u" / "ideal" / "taken_from.json").exists()
    assert not [p for p in tmp_path.rglob(".ideal.taking-*")]  # no copy in progress left behind


@pytest.mark.parametrize("quick", [False, True])
def test_the_saturation_study_trains_the_recipe_chain_s_limits_stage(tmp_path: Path, monkeypatch, quick) -> None:
    """One training chain: the reproduction's saturation study fine-tunes through the chain's limits stage
    (:func:`lstmac.experiments.chain.recipe_stage`), so it hands training the config, seeds, start and
    normalisation that the presets' recipe chain gives its limits stage after the same ideal training."""
    from types import SimpleNamespace

    from lstmac.config import experiment_defaults, load_config
    from lstmac.config.training import quick_overrides, saturation_quick_overrides
    from lstmac.experiments import chain as CH
    from lstmac.paper.saturation import saturation_study

    seen: dict[str, dict] = {}

    class Stop(Exception):
        pass

    def stand_in(cfg, folder, seeds, *, normalisation, init_from, **_kw):
        seen[folder.name] = {"cfg": cfg, "seeds": list(seeds), "norm": normalisation, "start": list(init_from or [])}
        if folder.name == "train_rate_info":
            raise Stop  # the study's training is all this test reads
        run = SimpleNamespace(out=folder, normalisation="the ideal training's", model_dirs=[folder] * len(seeds))
        return run, [f"{folder.name} net {s}" for s in seeds]

    monkeypatch.setattr(CH, "_train", stand_in)
    CH.train_chain(CH.Chain(plant="b747", seeds=(0, 1), settings=("limits",), quick=quick), tmp_path / "chain")
    ideal = load_config(None, quick_overrides() if quick else {}, base=experiment_defaults("reproduce"))
    assert seen["ideal"]["cfg"] == ideal  # the chain's pretraining is the reproduction's training
    models = {f"seed {s}": SimpleNamespace(net=f"ideal net {s}") for s in (0, 1)}
    with pytest.raises(Stop):
        saturation_study(
            ideal,
            tmp_path / "study",
            models=models,
            labels=list(models),
            seed_list=[0, 1],
            normalisation="the ideal training's",
            progress=False,
            train_overrides=saturation_quick_overrides() if quick else None,
        )
    study, stage = seen["train_rate_info"], seen["limits"]
    assert study["cfg"] == stage["cfg"] and study["cfg"].train.rate_info
    assert study["seeds"] == stage["seeds"] == [0, 1] and study["start"] == stage["start"] == [
        "ideal net 0",
        "ideal net 1",
    ]
    assert study["norm"] == stage["norm"] == "the ideal training's"


def test_reuse_copies_the_trained_stages_of_the_same_chain_only(tmp_path: Path) -> None:
    """``--reuse``: a chain that is the other campaign's too (same spec) gets that folder's stage folders
    (its unit then takes back each stage whose fingerprint matches); another chain gets nothing."""
    from lstmac.experiments import compare as C
    from lstmac.store.runfolder import RunFolder

    chains = (
        '\n[[chain]]\nplant = "b747"\nbase = "baseline"\nmethod = "warm"\nepisodes = 4\ninputs = ["residual", "error"]\n'
        '\n[[chain]]\nplant = "b747"\nbase = "ann"\nmethod = "warm"\nepisodes = 4\n'
    )
    first, _ = load_campaign(_write(tmp_path, TINY + chains))
    with RunFolder(tmp_path / "a", command="compare", identity=C.identity(first)) as folder:
        run = C.CampaignRun(first, folder, tmp_path / "a")
        for i in range(2):
            stage = first.chain_folder(i, tmp_path / "a") / "warm" / "limits"
            stage.mkdir(parents=True)
            (stage / "run.json").write_text(str(i))
    second, _ = load_campaign(_write(tmp_path, TINY + chains.replace("episodes = 4\ninputs", "episodes = 6\ninputs")))
    with RunFolder(tmp_path / "b", command="compare", identity=C.identity(second)) as folder:
        run = C.CampaignRun(second, folder, tmp_path / "b")
        (taken,) = run.adopt([tmp_path / "a"])
        assert taken["trainings"] == ["ann+lstm (warm)"] and taken["units"] == 0
        assert (second.chain_folder(1, tmp_path / "b") / "warm" / "limits" / "run.json").read_text() == "1"
        assert not second.chain_folder(0, tmp_path / "b").exists()
        assert run.adopt([tmp_path / "a"]) == []  # copied once: the folder's own stages are never replaced


def test_two_learned_rows_of_one_kind_are_two_rows_of_the_table(tmp_path: Path, monkeypatch) -> None:
    """Two chains of one controller kind (``ann+lstm (warm)`` and ``ann+lstm (warm, residual+error)``) are two
    rows of the assembled table, each with its own runs (they had been keyed by kind, and one row's runs
    stood under both names)."""
    import json

    from lstmac.experiments import compare as C
    from lstmac.store.runfolder import RunFolder

    def row(_c, case, setting, kind, _models):
        value = {"baseline": 3.0, "ann+lstm (warm)": 2.0}.get(kind, 1.0)
        metrics = {k: [value, value] for k in RUN_METRICS} | {"diverged": [0.0, 0.0]}
        return {"kind": kind, "metrics": metrics, "seconds": 0.0, "config": {}}

    monkeypatch.setattr(C, "unit_row", row)
    monkeypatch.setattr(C.CampaignRun, "_current", lambda self, u, d, a: True)
    chains = (
        '\n[[chain]]\nplant = "b747"\nbase = "ann"\nmethod = "warm"\nepisodes = 4\n'
        '\n[[chain]]\nplant = "b747"\nbase = "ann"\nmethod = "warm"\nepisodes = 4\ninputs = ["residual", "error"]\n'
    )
    text = TINY.replace('peers = ["baseline", "ann"]', 'peers = ["baseline"]').replace(
        'bounds = ["oracle", "mpc-measured"]', "bounds = []"
    )
    campaign, _ = load_campaign(_write(tmp_path, text + chains))
    labels = campaign.learned_labels("b747")
    assert labels == ["ann+lstm (warm)", "ann+lstm (warm, residual+error)"]
    with RunFolder(tmp_path / "out", command="compare", identity=C.identity(campaign)) as folder:
        run = C.CampaignRun(campaign, folder, tmp_path / "out")
        done = run.tables({"b747": {"limits": {label: ["somewhere"] for label in labels}}})
        (path,) = run.assemble(done)["rand"]
    saved = json.loads(path.read_text())
    assert list(saved["runs"]) == ["baseline", *labels]
    assert [saved["runs"][k]["peak_e_y"][0] for k in saved["runs"]] == [3.0, 2.0, 1.0]


def test_the_chains_train_beside_the_units_that_need_no_model_and_the_learned_rows_follow(
    tmp_path: Path, monkeypatch
) -> None:
    """On a cluster the chains' training units come first in the stage that holds every peer's row and bound,
    so that a worker a long chain leaves free runs those meanwhile; the learned rows run after it on the
    models trained.  A resumed run takes every unit back and runs none."""
    from lstmac.experiments import compare as C
    from lstmac.store.runfolder import RunFolder

    maps: list[list[str]] = []

    class Recording(_HereCluster):
        def map(self, fn, args, *, keys, progress):
            maps.append(list(keys))
            return super().map(fn, args, keys=keys, progress=progress)

    def train(_c, index, root, _others, _waiting):
        return {"models": {"limits": [f"{root}/model-{index}"]}}

    got: dict[str, object] = {}

    def row(_c, case, setting, kind, models):
        got[kind] = models
        return {"kind": kind, "metrics": {"peak_e_y": [0.0]}, "seconds": 0.0, "config": {}}

    monkeypatch.setattr(C, "unit_train", train)
    monkeypatch.setattr(C, "unit_row", row)
    monkeypatch.setattr(C.CampaignRun, "_current", lambda self, u, d, a: True)
    chains = (
        '\n[[chain]]\nplant = "b747"\nbase = "ann"\nmethod = "warm"\nepisodes = 4\n'
        '\n[[chain]]\nplant = "b747"\nbase = "ann"\nmethod = "supervised"\nepisodes = 4\n'
    )
    text = TINY.replace('bounds = ["oracle", "mpc-measured"]', 'bounds = ["oracle"]')
    campaign, _ = load_campaign(_write(tmp_path, text + chains))
    labels = campaign.learned_labels("b747")
    for resume in (False, True):
        maps.clear()
        got.clear()
        with RunFolder(tmp_path / "out", command="compare", identity=C.identity(campaign), resume=resume) as folder:
            run = C.CampaignRun(campaign, folder, tmp_path / "out", cluster=Recording())
            done = run.tables(train=run.train_units())
        models = run.models_of(done)
        assert sorted(models["b747"]["limits"]) == sorted(labels)
        if resume:
            assert maps == [] and got == {}
            continue
        first, *later = maps
        assert [k.split("-")[0] for k in first[:2]] == ["train", "train"]
        assert {k for k in first if k.startswith("row-")} == {
            C._key(f"row/rand/limits/{r}") for r in ["baseline", "ann", "oracle"]
        }
        assert later == [[C._key(f"row/rand/limits/{label}") for label in labels]]
        for label in labels:  # each learned row runs on its own chain's models
            assert got[label] == {"lstm": models["b747"]["limits"][label]}


def test_a_campaign_starts_the_chains_that_share_a_pretraining_apart() -> None:
    """The train stage takes the chains in turns over their pretraining groups, each group in its order."""
    from lstmac.experiments.campaign import ChainSpec
    from lstmac.experiments.compare import _pretraining_group, _spread

    specs = [
        ChainSpec(base="ann", method="supervised"),
        ChainSpec(base="ann", method="warm", episodes=4),
        ChainSpec(base="cl-mrac", method="supervised"),
        ChainSpec(base="ann", network="gru"),
        ChainSpec(base="cl-mrac", method="warm", episodes=4),
        ChainSpec(base="ann", method="warm", episodes=4, train={"hidden_size": 32}),
    ]
    order = _spread(list(range(len(specs))), [_pretraining_group(s) for s in specs])
    assert order == [0, 2, 3, 5, 1, 4]


def test_a_chain_waits_for_the_pretraining_an_earlier_chain_of_its_group_trains(tmp_path: Path) -> None:
    """Two chains of one group started at once: the later one waits while the earlier one trains the same
    pretraining and copies it when it is finished, instead of training the same weights beside it.  It gives
    up (and trains its own) on a folder that never appears or stops changing."""
    import json
    import threading
    import time

    from lstmac.config.schema import config_to_dict, load_config
    from lstmac.experiments import chain as CH
    from lstmac.store.io import toml_text

    cfg = load_config(None, {"train": {"episodes": 3}})
    first = tmp_path / "a" / "ideal"

    def train_slowly() -> None:  # what the earlier chain's training writes, episode by episode
        first.mkdir(parents=True)
        (first / "config.toml").write_text(toml_text(config_to_dict(cfg)))
        (first / "run.json").write_text(json.dumps({"seeds": [0]}))
        (first / "checkpoint").mkdir()
        for episode in range(1, 4):
            time.sleep(0.6)  # the waiting chain polls once a second: it sees the training at least once
            (first / "checkpoint" / "state.json").write_text(json.dumps({"episode": episode}))
        (first / "seed-0" / "model").mkdir(parents=True)
        (first / "seed-0" / "model" / "model.json").write_text("{}")
        (first / "checkpoint" / "state.json").write_text(json.dumps({"episode": 3}))  # the models, then the end

    writer = threading.Thread(target=train_slowly)
    writer.start()
    lines: list[str] = []
    try:
        taken = CH._take_pretraining(cfg, tmp_path / "b" / "ideal", [0], [first], lines.append, waiting=[first])
    finally:
        writer.join()
    assert taken == first and (tmp_path / "b" / "ideal" / "taken_from.json").exists()
    assert any("waiting for the pretraining" in line for line in lines), lines
    # without the wait the same start finds nothing finished and trains its own
    (tmp_path / "c").mkdir()
    unfinished = tmp_path / "c" / "ideal"
    import shutil

    shutil.copytree(first, unfinished)
    (unfinished / "checkpoint" / "state.json").write_text(json.dumps({"episode": 1}))
    assert CH._take_pretraining(cfg, tmp_path / "d" / "ideal", [0], [unfinished], None) is None
    # a folder that stopped changing, or never appears, is given up within the bounds
    t0 = time.monotonic()
    CH._await_pretraining(toml_text(config_to_dict(cfg)), [0], 3, [unfinished], None, quiet=0.0, poll=0.05)
    CH._await_pretraining("", [0], 3, [tmp_path / "none"], None, appear=0.2, poll=0.05)
    assert time.monotonic() - t0 < 5.0
    assert CH._pretraining_state(unfinished, "another config", [0], 3) == "other"


def test_a_campaign_s_chain_waits_only_for_the_earlier_chains_of_its_group(tmp_path: Path) -> None:
    from lstmac.experiments import compare as C
    from lstmac.store.runfolder import RunFolder

    chains = "".join(
        f'\n[[chain]]\nbase = "{base}"\nmethod = "{method}"\nepisodes = 4\n'
        for base, method in (
            ("ann", "supervised"),
            ("cl-mrac", "supervised"),
            ("ann", "warm"),
            ("ann", "differentiable"),
        )
    )
    campaign, _ = load_campaign(_write(tmp_path, TINY + chains))
    with RunFolder(tmp_path / "out", command="compare", identity=C.identity(campaign)) as folder:
        units = C.CampaignRun(campaign, folder, tmp_path / "out").train_units()
    waits = {name.split("/")[-1]: [Path(w).parent.name for w in args[4]] for name, _, args in units}
    assert waits == {
        "ann+lstm (supervised)": [],
        "cl-mrac+lstm (supervised)": [],
        "ann+lstm (warm)": [campaign.chain_folder(0, tmp_path / "out").name],
        "ann+lstm (differentiable)": [
            campaign.chain_folder(0, tmp_path / "out").name,
            campaign.chain_folder(2, tmp_path / "out").name,
        ],
    }


def test_the_training_cost_counts_a_resumed_stage_s_whole_time_and_not_a_taken_one(tmp_path: Path) -> None:
    import json

    from lstmac.experiments.compare_report import training_cost

    campaign, _ = load_campaign(
        _write(tmp_path, TINY + '\n[[chain]]\nbase = "baseline"\nmethod = "warm"\nepisodes = 4\n')
    )
    root = campaign.chain_folder(0, tmp_path / "out")
    stages = {
        "ideal": ({"episodes": 4, "seconds": 30.0}, False),
        "limits": ({"episodes": 4, "seconds": 50.0, "seconds_before_resume_measured": False}, False),
        "real": ({"episodes": 2, "seconds": 70.0}, True),
    }
    for name, (run, taken) in stages.items():
        (root / name).mkdir(parents=True)
        (root / name / "run.json").write_text(json.dumps(run))
        (root / name / "config.toml").write_text('[train]\nmethod = "warm"\n')
        if taken:
            (root / name / "taken_from.json").write_text("{}")
    rows = {
        line.split("|")[2].strip(): line for line in training_cost(tmp_path / "out", campaign) if line.startswith("| `")
    }
    assert "| 30 |" in rows["ideal"] and "| >= 50 |" in rows["limits"] and "0 (taken)" in rows["real"]
    assert "**80**" in rows["**all**"]  # the taken stage's time is the other chain's


def test_the_headline_shows_a_learned_row_s_seed_spread_in_the_units_of_its_median(tmp_path: Path) -> None:
    """The headline's seeds' spread reads the columns its median does: the degrees, not the SI."""
    import json

    import numpy as np

    from lstmac.core.units import RAD2DEG
    from lstmac.experiments.benchmark_result import BenchmarkResult, ControllerRuns
    from lstmac.experiments.compare_report import headline

    def runs(kind: str, peaks: list[float], members: list[str] = ()) -> ControllerRuns:
        deg = np.asarray(peaks)
        m = {"peak_e_y": deg / RAD2DEG, "peak_e_y_deg": deg, "rms_e_y": deg / RAD2DEG, "rms_e_y_deg": deg}
        m |= {"total_variation_u": deg, "diverged": np.zeros(deg.size)}
        index = None if not members else np.arange(len(members))
        return ControllerRuns(kind, m, 1.0, {}, list(members), index)

    def save(folder: str, rows: list[ControllerRuns]) -> None:
        res = BenchmarkResult("b747", "limits", "x", 1, 0, [0], 60.0, 0.01, "q", {"y": "deg/s", "u": "deg"}, rows, None)
        (tmp_path / folder).mkdir(exist_ok=True)
        (tmp_path / folder / "benchmark_b747_limits.json").write_text(json.dumps(res.to_dict()))

    learned = runs("ann+lstm", [2.0, 4.0, 3.0], ["a", "b", "c"])
    save("large", [runs("mpc", [1.0]), runs("mpc-measured", [1.5]), learned])
    save("mc", [runs("oracle", [1.0]), learned])
    lines = headline(tmp_path, "limits", large_case="large", mc_case="mc", large_name="large")
    row = next(line for line in lines if line.startswith("| `ann+lstm`"))
    assert row.split("|")[2].strip().startswith("3.000") and "(2.000-4.000)" in row  # the median, the spread: deg/s


def test_the_effort_text_reads_l1_s_points_in_the_units_of_the_learned_row() -> None:
    """L1's bandwidth points (``unit_effort``: the summary's shown medians) against a learned row at the same
    peak |du/dt|: only the bandwidths within it (+1 %) count, in the degrees both are stored in."""
    from lstmac.experiments.compare_report import effort_text, l1_best_within

    def point(omega: float, rate: float, peak: float) -> dict:
        return {"omega": omega, "peak_rate_u_deg_median": rate, "peak_e_y_deg_median": peak, "rms_e_y_deg_median": 0.1}

    points = [point(10.0, 30.0, 0.5), point(100.0, 50.0, 0.2), point(1000.0, float("inf"), float("inf"))]
    assert l1_best_within(points, 35.0) == 0.5 and l1_best_within(points, 50.0) == 0.2
    assert l1_best_within(points, 20.0) is None
    best = {"controller": "ann+lstm", "peak_e_y_deg_median": 0.4, "peak_rate_u_deg_median": 35.0}
    text = effort_text("limits", best, {"peak_e_y_deg_median": 0.1}, {"points": points, "target_dudt": 35.0})
    assert "peak e_y 0.400 at peak |du/dt| 35.0 (4.00x the canceller's 0.100)" in text
    assert "lower by 20 %" in text and "omega 1000: peak |du/dt| diverged" in text


def test_a_report_describes_the_bounds_its_campaign_runs_and_no_other() -> None:
    from lstmac.experiments.compare_report import bounds_text

    every = bounds_text(["oracle", "oracle-measured", "mpc", "mpc-measured", "clairvoyant"], 0.25)
    page = (ROOT / "docs" / "methods_results.md").read_text().splitlines()  # a campaign of every bound wrote it
    assert every in page
    four = bounds_text(["mpc-measured", "oracle", "mpc", "oracle-measured"], 0.5)
    assert "clairvoyant" not in four and "horizon 0.5 s" in four
    assert four.index("`oracle`") < four.index("`mpc-measured`") and " and `mpc-measured`" in four
    assert bounds_text(["oracle"], 0.25).startswith("Bounds: `oracle` (") and bounds_text([], 0.25) == ""
