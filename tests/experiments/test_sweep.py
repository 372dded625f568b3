"""lstmac sweep: the sweep file's checks, the cells, the tables and figures; end to end (slow tier):
a sweep killed and restarted, and a sweep on a 2-worker local cluster with a worker killed in the
middle of a cell, both ending with the numbers of an undisturbed sweep."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from lstmac._errors import ConfigError
from lstmac.experiments.sweep import SweepResult, SweepSpec, load_sweep, plan_cell, sweep_cells

TINY = """seeds = [0]
[set]
"train.episodes" = 6
"train.duration" = 4.0
"train.hidden_size" = 4
"train.normalisation_runs" = 4
"train.offset_samples" = 20
"train.val_random" = 0
"train.val_every" = 2
"train.val_scales" = [0.5]
"train.checkpoint_every" = 1
"train.ramp_episodes" = 2
[axes]
"train.lr" = [0.001, 0.003]
[[evaluate]]
kind = "paper-test"
duration = 4.0
"""


def _write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_grid_cells_and_names(tmp_path):
    spec = load_sweep(
        _write(
            tmp_path,
            TINY.replace("seeds = [0]", "seeds = [0, 5]")
            .replace('"train.lr" = [0.001, 0.003]', '"train.lr" = [0.001, 0.003]\n"train.hidden_size" = [4, 8, 16]')
            .replace('"train.hidden_size" = 4\n', ""),
        )
    )
    cells = sweep_cells(spec)
    assert len(cells) == 2 * 3 * 2
    assert len({c.name for c in cells}) == len(cells)
    assert {(c.point["train.lr"], c.point["train.hidden_size"], c.seed) for c in cells} == {
        (lr, h, s) for lr in (0.001, 0.003) for h in (4, 8, 16) for s in (0, 5)
    }
    plan = plan_cell(spec, cells[-1])
    assert plan.config["train"]["hidden_size"] == cells[-1].point["train.hidden_size"]
    assert plan.config["seed"] == cells[-1].seed and plan.kind == "ann+lstm" and plan.network == "lstm"


def test_random_draw_is_seeded_and_in_range(tmp_path):
    text = (
        TINY.replace(
            '"train.lr" = [0.001, 0.003]',
            '"train.lr" = {low = 1e-4, high = 1e-2, log = true}\n'
            '"train.hidden_size" = {low = 4, high = 32, integer = true}',
        )
        .replace('"train.hidden_size" = 4\n', "")
        .replace("seeds = [0]", 'seeds = [0]\nmode = "random"\nsamples = 7')
    )
    a, b = (sweep_cells(load_sweep(_write(tmp_path, text, f"s{i}.toml"))) for i in range(2))
    assert [c.point for c in a] == [c.point for c in b] and len(a) == 7
    assert all(1e-4 <= c.point["train.lr"] <= 1e-2 and 4 <= c.point["train.hidden_size"] <= 32 for c in a)
    assert all(isinstance(c.point["train.hidden_size"], int) for c in a)
    assert len({c.point["train.lr"] for c in a}) == 7


@pytest.mark.parametrize(
    "text, words",
    [
        ("seeds = [0]\n", "at least one axis"),
        ('[axes]\n"train.lr" = []\n', "no values"),
        ('[axes]\n"train.lr" = {low = 1.0, high = 0.1}\n', "must be below"),
        ('[axes]\n"train.lr" = {low = 0.1, high = 1.0}\n', "a grid needs a list"),
        ('mode = "spiral"\n[axes]\n"train.lr" = [0.1]\n', "mode"),
        ('seeds = [1, 1]\n[axes]\n"train.lr" = [0.1]\n', "distinct"),
        ('[set]\n"train.lr" = 0.1\n[axes]\n"train.lr" = [0.1]\n', "both an axis"),
        ('colour = 3\n[axes]\n"train.lr" = [0.1]\n', "colour"),
        ("[axes\n", "not valid TOML"),
    ],
)
def test_bad_sweep_files_are_named(tmp_path, text, words):
    with pytest.raises(ConfigError, match=words):
        load_sweep(_write(tmp_path, text))


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read the sweep file"):
        load_sweep(tmp_path / "nope.toml")


def test_a_bad_config_key_is_refused_before_any_work(tmp_path):
    spec = load_sweep(_write(tmp_path, TINY.replace('"train.lr" = [0.001, 0.003]', '"train.lrr" = [0.001]')))
    with pytest.raises(ConfigError, match="lrr"):
        plan_cell(spec, sweep_cells(spec)[0])
    from lstmac.experiments.sweep import run_sweep

    with pytest.raises(ConfigError, match="lrr"):
        run_sweep(spec, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_peer_cells_evaluate_the_cell_values_without_training(tmp_path):
    spec = load_sweep(
        _write(
            tmp_path, 'controller = "cl-mrac"\nsetting = "limits"\n[axes]\n"controller.cl-mrac.gamma" = [10.0, 100.0]\n'
        )
    )
    plans = [plan_cell(spec, c) for c in sweep_cells(spec)]
    assert [p.config for p in plans] == [None, None]
    assert [p.tuned["cl-mrac"]["cl-mrac"]["gamma"] for p in plans] == [10.0, 100.0]


PEER = 'controller = "cl-mrac"\nsetting = "limits"\n'


@pytest.mark.parametrize(
    "head, axis, words",
    [
        (PEER, '"train.lr" = [0.001, 0.01]', "cl-mrac is not trained: no cell reads [train]"),
        (PEER, '"controller.l1.omega" = [10.0, 20.0]', "which has no 'l1'"),
        (PEER, '"simulation.dt" = [0.01, 0.02]', "the benchmark's simulation"),
        (PEER, '"seed" = [1, 2]', "the sweep's seeds"),
        (PEER, '"plant" = ["wing-rock"]', "one per sweep"),
        (PEER, '"uncertainty.scale" = [0.5, 1.0]', "their own schedules"),
        ("", '"train.network" = ["gru"]', "sweep controller instead"),
        ("", '"train.base" = ["cl-mrac"]', "sweep controller instead"),
        ("", '"actuator.lag" = [0.05]', "the setting gives the actuator"),
        (PEER + "seeds = [0, 1]\n", '"controller.cl-mrac.gamma" = [10.0, 20.0]', "every seed gives the same row"),
        (PEER, '"controller.cl-mrac.gamma" = [10.0, -1.0]', "gamma"),
    ],
)
def test_an_axis_that_reaches_no_cell_is_refused_before_any_cell_runs(tmp_path, head, axis, words):
    from lstmac.experiments.sweep import run_sweep

    text = head + "[axes]\n" + axis + "\n"
    spec = load_sweep(_write(tmp_path, text))
    with pytest.raises(ConfigError, match=re.escape(words)) as err:
        run_sweep(spec, tmp_path / "out")
    assert len(str(err.value).splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_a_grid_too_large_is_refused_by_its_size_before_it_is_built(tmp_path):
    axes = "".join(f'"controller.cl-mrac.x{i}" = [{", ".join(str(v) for v in range(10))}]\n' for i in range(5))
    spec = load_sweep(_write(tmp_path, PEER + "[axes]\n" + axes))
    with pytest.raises(ConfigError, match="100000 cells .* more than the 10000"):
        sweep_cells(spec)


@pytest.mark.parametrize(
    "head, axis",
    [
        # MRAC, whose loop compiles in a third of CL-MRAC's time: a controller's table, the setting, the controller
        ('controller = "mrac"\nsetting = "limits"\n', '"controller.mrac.gamma" = [10.0, 3000.0]'),
        ('controller = "mrac"\n', '"setting" = ["ideal", "limits"]'),
        ('setting = "limits"\n', '"controller" = ["mrac", "ann"]'),
    ],
)
def test_the_cells_of_each_axis_kind_differ(tmp_path, head, axis):
    from lstmac.experiments.sweep import run_sweep

    text = head + "[axes]\n" + axis + '\n[[evaluate]]\nkind = "paper-test"\nduration = 10.0\n'
    res = run_sweep(load_sweep(_write(tmp_path, text)), tmp_path / "out")
    a, b = (c["metrics"]["paper-test-x1"]["peak_e_y_deg"] for c in res.cells)
    assert a != b


def test_result_tables_and_figures(tmp_path, monkeypatch):
    spec = SweepSpec.model_validate(
        {"seeds": [0, 1], "axes": {"train.lr": [0.001, 0.01], "train.method": ["recipe", "paper"]}}
    )
    cells = []
    for c in sweep_cells(spec):
        v = c.point["train.lr"] * 100 + (c.point["train.method"] == "paper") + c.seed
        cells.append(
            {
                **c.to_dict(),
                "name": c.name,
                "setting": "ideal",
                "controller": "ann+lstm",
                "metrics": {
                    "paper-test-x1": {
                        "peak_e_y": v,
                        "rms_e_y": v / 10,
                        "total_variation_u": 1.0,
                        "diverged": 0,
                        "runs": 1,
                    }
                },
                "train": {"seconds": 1.0, "episodes": 3, "best_score": 0.5, "best_episode": 2},
            }
        )
    res = SweepResult(spec, cells, 3.0, 2)
    df = res.to_dataframe()
    assert len(df) == 8 and {"train.lr", "train.method", "seed", "paper-test-x1.peak_e_y"} <= set(df.columns)
    summ = res.summary()
    assert len(summ) == 4
    row = summ[(summ["train.lr"] == 0.01) & (summ["train.method"] == "paper")].iloc[0]
    assert row["paper-test-x1.peak_e_y"] == pytest.approx(2.5)
    assert row["paper-test-x1.peak_e_y min"] == pytest.approx(2.0) and row["paper-test-x1.peak_e_y max"] == 3.0
    assert res.best()["value"] == pytest.approx(0.6) and res.best()["train.method"] == "recipe"
    files = res.save(tmp_path)
    assert (tmp_path / "figures" / "axis_train_lr.png").stat().st_size > 0
    assert (tmp_path / "figures" / "axis_train_method.png").stat().st_size > 0
    pd.testing.assert_frame_equal(
        pd.read_csv(tmp_path / "results.csv").drop(columns="cell_seconds"),
        df.drop(columns="cell_seconds"),
        check_dtype=False,
    )
    if "results.parquet" in files:
        assert len(pd.read_parquet(tmp_path / "results.parquet")) == 8
    md = (tmp_path / "report.md").read_text()
    assert "| 0.001 | recipe | 0.6 [0.1, 1.1] |" in md  # the median of the seeds' 0.1 and 1.1

    # without pyarrow: no parquet file is claimed, none is left, and the reason is given
    def no_pyarrow(*args, **kwargs):
        raise ImportError("Missing optional dependency 'pyarrow'")

    monkeypatch.setattr(pd.DataFrame, "to_parquet", no_pyarrow)
    files = res.save(tmp_path)
    assert "results.parquet" not in files and not (tmp_path / "results.parquet").exists()
    assert "pyarrow is not installed" in res.not_written["results.parquet"]


# ------------------------------------------------------------------ end to end (slow tier)
def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("LSTMAC_FAULT",)}
    env["LSTMAC_CPU_DEVICES"] = "1"
    env.update(extra)
    return env


def _sweep(spec: Path, out: Path, *extra: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "lstmac.cli", "sweep", str(spec), "--out", str(out), "--quiet", *extra],
        capture_output=True,
        text=True,
        env=env or _env(),
        timeout=900,
    )


def _numbers(out: Path) -> pd.DataFrame:
    df = pd.read_csv(out / "results.csv")
    return df[[c for c in df.columns if not c.endswith("seconds")]]


def _attempts(out: Path, cell: str) -> list[int]:
    return [json.loads(line)["pid"] for line in (out / "cells" / cell / "attempts.jsonl").read_text().splitlines()]


def _episodes_done(cell: Path) -> int:
    try:
        return int(json.loads((cell / "train" / "checkpoint" / "state.json").read_text())["episode"])
    except (OSError, ValueError, KeyError):
        return 0


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    spec = root / "tiny.toml"
    spec.write_text(TINY)
    res = _sweep(spec, root / "straight", "--no-cluster")
    assert res.returncode == 0, res.stderr
    numbers = _numbers(root / "straight")
    # the train.lr axis reaches its cells: the two learning rates train two different models
    metrics = numbers[[c for c in numbers.columns if c.startswith("paper-test")]]
    assert len(metrics) == 2 and len(metrics.drop_duplicates()) == 2
    return spec, root, numbers


@pytest.mark.slow
def test_a_killed_sweep_restarted_skips_finished_cells_and_resumes_the_others(undisturbed):
    spec, root, straight = undisturbed
    out = root / "killed"
    # the 9th episode is the third of the second cell (6 episodes each; a checkpoint after every episode)
    res = _sweep(spec, out, "--no-cluster", env=_env(LSTMAC_FAULT="episode:9"))
    assert res.returncode == -signal.SIGKILL
    assert (out / "cells" / "cell-0000-seed0" / "result.json").exists()
    assert not (out / "cells" / "cell-0001-seed0" / "result.json").exists()
    assert (out / "cells" / "cell-0001-seed0" / "train" / "checkpoint" / "state.json").exists()
    again = _sweep(spec, out, "--no-cluster")
    assert again.returncode == 0, again.stderr
    assert len(_attempts(out, "cell-0000-seed0")) == 1  # finished: not run again
    assert len(_attempts(out, "cell-0001-seed0")) == 2  # resumed from its checkpoint
    log = pd.read_csv(out / "cells" / "cell-0001-seed0" / "train" / "training_log.csv")
    assert len(log) == 6
    pd.testing.assert_frame_equal(_numbers(out), straight)


@pytest.mark.slow
def test_a_worker_killed_in_a_cell_is_survived_on_a_two_worker_cluster(undisturbed):
    spec, root, straight = undisturbed
    out = root / "cluster"
    proc = subprocess.Popen(
        [sys.executable, "-m", "lstmac.cli", "sweep", str(spec), "--out", str(out), "--quiet", "--workers", "2"],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    killed = None
    deadline = time.time() + 600
    try:
        while killed is None and time.time() < deadline and proc.poll() is None:
            for cell in ("cell-0000-seed0", "cell-0001-seed0"):
                folder = out / "cells" / cell
                if _episodes_done(folder) >= 2 and not (folder / "result.json").exists():
                    killed = (cell, _attempts(out, cell)[-1])
                    os.kill(killed[1], signal.SIGKILL)  # the worker computing it
                    break
            time.sleep(0.2)
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed is not None, "no cell was seen in the middle of its training"
    assert proc.returncode == 0, stderr
    pids = _attempts(out, killed[0])
    assert len(pids) == 2 and pids[0] == killed[1] and pids[1] != killed[1]  # retried by another process
    assert json.loads((out / "run.json").read_text())["workers"] >= 1
    pd.testing.assert_frame_equal(_numbers(out), straight)
    assert (out / "results.parquet").exists() and (out / "figures" / "axis_train_lr.png").exists()


@pytest.mark.slow
def test_a_sweep_on_an_existing_cluster_started_from_the_dask_command_line(undisturbed):
    """docs/cluster.md's recipe on loopback: `dask scheduler`, `dask worker` with 2 processes, then
    `lstmac sweep --scheduler ADDRESS --workers 2`."""
    spec, root, straight = undisturbed
    file = root / "scheduler.json"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    env = _env()
    sched = subprocess.Popen(
        dask + ["--scheduler-file", str(file), "--port", "0", "--no-dashboard", "--host", "127.0.0.1"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    worker = None
    try:
        deadline = time.time() + 60
        while not file.exists() and time.time() < deadline:
            time.sleep(0.2)
        address = json.loads(file.read_text())["address"]
        worker = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_worker",
                "--scheduler-file",
                str(file),
                "--nworkers",
                "2",
                "--nthreads",
                "1",
                "--no-dashboard",
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        out = root / "external"
        res = _sweep(spec, out, "--scheduler", address, "--workers", "2")
        assert res.returncode == 0, res.stderr
        pd.testing.assert_frame_equal(_numbers(out), straight)
        run = json.loads((out / "run.json").read_text())
        assert run["scheduler"] == address and run["workers"] == 2
        pids = {_attempts(out, c)[0] for c in ("cell-0000-seed0", "cell-0001-seed0")}
        assert len(pids) == 2  # the two cells ran in the two worker processes
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()


def test_a_finished_cell_of_the_old_metric_names_is_read_under_the_new():
    from lstmac.experiments.sweep import upgrade_cell

    fixed = {"peak_e_y": 2.0, "rms_e_y": 0.2, "tv_u": 30.0, "diverged": 0, "runs": 1}
    old = {"name": "c", "metrics": {"paper-test-x1": fixed, "random": {"peak_e_y_median": 1.0, "tv_u_p90": 3.0}}}
    new = upgrade_cell(old, "b747")
    assert new["metrics"]["paper-test-x1"] == {
        "peak_e_y_deg": 2.0,
        "rms_e_y_deg": 0.2,
        "total_variation_u_deg": 30.0,
        "diverged": 0,
        "runs": 1,
    }
    assert new["metrics"]["random"] == {"peak_e_y_deg_median": 1.0, "total_variation_u_deg_p90": 3.0}
    assert upgrade_cell(new, "b747") == new and new["name"] == "c"  # the names now pass through
