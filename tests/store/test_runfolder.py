"""Output folders (lstmac.store.runfolder): one writer at a time, a manifest that refuses or cleanly
replaces another run, resumable units; and the two-writer case of the real commands."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

import lstmac as L
from lstmac.store.runfolder import MANIFEST, RunFolder, RunFolderError, lock_folder

IDENT = {"plant": "b747", "settings": ["ideal"], "n": 3}


def _holder(folder) -> subprocess.Popen:
    """Another process that holds the folder's lock until it is killed."""
    code = (
        "import sys, time; from lstmac.store.runfolder import lock_folder\n"
        f"with lock_folder({str(folder)!r}):\n    print('locked', flush=True); time.sleep(600)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_writer_is_refused_and_the_lock_dies_with_its_process(tmp_path):
    out = tmp_path / "run"
    proc = _holder(out)
    try:
        with pytest.raises(L.LstmacError, match=f"another lstmac process is writing to {out}"):
            with RunFolder(out, command="benchmark", identity=IDENT):
                pass
        with pytest.raises(L.LstmacError, match="another lstmac process"):
            with lock_folder(out):
                pass
    finally:
        proc.kill()
        proc.wait()
    with RunFolder(out, command="benchmark", identity=IDENT) as folder:  # SIGKILL released it
        with lock_folder(out):  # the same process may open it again (a study inside a command)
            folder.save_unit("ideal/ann", {"x": 1.0})
    assert json.loads((out / MANIFEST).read_text())["units"] == ["ideal/ann"]


def test_another_run_is_refused_naming_the_difference_or_cleanly_replaced(tmp_path):
    out = tmp_path / "run"
    with RunFolder(out, command="benchmark", identity=IDENT) as f:
        f.save_unit("ideal/ann", {"x": 1.0})
        (out / "table_b747_ideal.md").write_text("old")
        (out / "figures").mkdir()
        (out / "figures" / "boxes_b747_ideal.png").write_bytes(b"png")
        f.finish(["table_b747_ideal.md", out / "figures" / "boxes_b747_ideal.png"])
    (out / "notes.txt").write_text("the user's own file")
    other = {**IDENT, "settings": ["limits"]}
    with pytest.raises(L.LstmacError, match=r"other inputs \(differs in: settings\).*--overwrite"):
        with RunFolder(out, command="benchmark", identity=other):
            pass
    with pytest.raises(L.LstmacError, match=r"--resume continues only the same run"):
        with RunFolder(out, command="benchmark", identity=other, resume=True):
            pass
    with pytest.raises(L.LstmacError, match="output of `lstmac benchmark`, not of `lstmac tune`"):
        with RunFolder(out, command="tune", identity=IDENT):
            pass
    with pytest.raises(L.LstmacError, match="already holds this finished run: pass --resume"):
        with RunFolder(out, command="benchmark", identity=IDENT):
            pass
    with RunFolder(out, command="benchmark", identity=IDENT, resume=True) as f:  # a finished run is reused
        assert f.unit("ideal/ann") == {"x": 1.0} and f.unit("ideal/l1") is None
    with RunFolder(out, command="benchmark", identity=other, overwrite=True) as f:
        assert sorted(f.replaced) == ["figures/boxes_b747_ideal.png", "manifest.json", "table_b747_ideal.md"]
        assert f.units == [] and f.unit("ideal/ann") is None
    left = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert left == ["manifest.json", "notes.txt"]  # nothing stale; the user's own file stays


def test_an_unfinished_run_resumes_and_a_folder_of_before_manifests_is_refused(tmp_path):
    out = tmp_path / "run"
    with RunFolder(out, command="tune", identity=IDENT) as f:
        f.save_unit("limits/l1", {"best": 1})
    with pytest.raises(L.LstmacError, match=r"unfinished run of this command \(1 unit\(s\) done\): pass --resume"):
        with RunFolder(out, command="tune", identity=IDENT):
            pass
    with RunFolder(out, command="tune", identity=IDENT, resume=True) as f:
        assert f.units == ["limits/l1"] and f.unit("limits/l1") == {"best": 1}
    with pytest.raises(L.LstmacError, match="not both"):
        RunFolder(out, command="tune", identity=IDENT, resume=True, overwrite=True)
    old = tmp_path / "old"
    old.mkdir()
    (old / "tuned.toml").write_text("")
    (old / "trials_b747_limits_l1.json").write_text("{}")
    with pytest.raises(L.LstmacError, match="files of an lstmac run without a manifest"):
        with RunFolder(old, command="tune", identity=IDENT, outputs=("tuned.toml", "trials_*.json")):
            pass
    with RunFolder(old, command="tune", identity=IDENT, outputs=("tuned.toml", "trials_*.json"), overwrite=True):
        pass
    assert not (old / "tuned.toml").exists() and not (old / "trials_b747_limits_l1.json").exists()
    (tmp_path / "file").write_text("")
    with pytest.raises(L.LstmacError, match="is a file, not a folder"):
        with RunFolder(tmp_path / "file", command="tune", identity=IDENT):
            pass


@pytest.mark.slow
def test_two_benchmark_processes_on_one_folder_lose_nothing(tmp_path):
    """Two real `lstmac benchmark` processes on the same --out: exactly one writes it, the other
    is refused with a message (before this, both exited 0 and one result was lost)."""
    out = tmp_path / "bench"
    cmd = [
        sys.executable,
        "-m",
        "lstmac.cli",
        "benchmark",
        "--controllers",
        "baseline",
        "oracle",
        "--n",
        "2",
        "--duration",
        "2",
        "--quiet",
        "--out",
        str(out),
    ]
    env = {**os.environ, "LSTMAC_CPU_DEVICES": "1"}
    first = subprocess.Popen(
        [*cmd, "--setting", "ideal"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    deadline = time.time() + 120
    while not (out / "manifest.json").exists() and time.time() < deadline:  # the first one holds the folder
        time.sleep(0.05)
    second = subprocess.run([*cmd, "--setting", "limits"], capture_output=True, text=True, env=env)
    first_err = first.communicate()[1]
    assert first.returncode == 0, first_err
    assert second.returncode == 2
    assert (
        "another lstmac process is writing to" in second.stderr
        or "holds the output of `lstmac benchmark` with other inputs (differs in: settings" in second.stderr
    )
    assert len(second.stderr.strip().splitlines()) == 1
    report = (out / "report.md").read_text()
    assert "ideal" in report and not list(out.glob("*limits*"))


def test_a_start_that_fails_before_any_unit_leaves_the_folder_as_it_found_it(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="no scheduler"):
        with RunFolder(out, command="tune", identity={"a": 1}):
            raise RuntimeError("no scheduler at tcp://nowhere:8786")
    assert not out.exists()  # it made the folder, and took it away again
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "notes.txt").write_text("mine")
    with pytest.raises(RuntimeError):
        with RunFolder(kept, command="tune", identity={"a": 1}):
            raise RuntimeError("cvxpy is missing")
    assert sorted(p.name for p in kept.iterdir()) == ["notes.txt"]
    # the same command without the fault then starts, without --resume
    with RunFolder(out, command="tune", identity={"a": 1}) as rf:
        rf.save_unit("u1", {"x": 1})
        with pytest.raises(RuntimeError):
            with RunFolder(tmp_path / "other", command="tune", identity={"a": 1}) as inner:
                inner.save_unit("v", 1)
                raise RuntimeError("after a unit")
    assert (tmp_path / "other" / "manifest.json").exists()  # a unit was done: resume it
    assert rf.units == ["u1"]


def _folder(tmp_path, name, *files):
    path = tmp_path / name
    for f in files:
        (path / f).parent.mkdir(parents=True, exist_ok=True)
        (path / f).write_text("{}")
    return path


def test_no_command_writes_into_the_folder_of_another(tmp_path, capsys):
    from lstmac.cli import main
    from lstmac.config import experiment_defaults, load_config
    from lstmac.store.runfolder import owner_of
    from lstmac.training.runs import run_training

    sim = _folder(tmp_path, "sim", "trajectory.csv", "metrics.json", "config.toml")
    sweep = _folder(tmp_path, "sweep", "sweep.json", "cells/cell-0000-seed0/cell.json")
    train = _folder(tmp_path, "train", "training_log.csv", "model/model.json")
    assert [owner_of(p) for p in (sim, sweep, train, tmp_path / "none")] == ["simulate", "sweep", "train", None]
    cfg = load_config(base=experiment_defaults("train"))
    for folder, owner in ((sim, "simulate"), (sweep, "sweep")):
        before = {p: p.read_text() for p in folder.rglob("*") if p.is_file()}
        with pytest.raises(RunFolderError, match=f"holds the output of `lstmac {owner}`, not of `lstmac train`"):
            run_training(cfg, folder, resume=True, progress=False)
        assert {p: p.read_text() for p in folder.rglob("*") if p.is_file()} == before  # nothing overwritten
    assert main(["simulate", "--duration", "0.1", "--out", str(train)]) != 0
    assert "holds the output of `lstmac train`, not of `lstmac simulate`" in capsys.readouterr().err
    with pytest.raises(RunFolderError, match="`lstmac train`, not of `lstmac tune`"):
        with RunFolder(train, command="tune", identity={}):
            pass
    assert not (train / MANIFEST).exists()


def test_a_job_without_progress_says_where_it_stands_and_one_that_progresses_is_quiet(capsys):
    from lstmac._threads import Watchdog

    with Watchdog("training runs/x", seconds=0.05) as dog:
        dog.beat("seed 0, episode 3")
        time.sleep(0.3)
    err = capsys.readouterr().err
    assert "lstmac: training runs/x has made no progress for" in err and "it was last at seed 0, episode 3" in err
    assert dog.reports >= 1
    with Watchdog("busy", seconds=0.5) as busy:
        for i in range(10):
            busy.beat(f"step {i}")
            time.sleep(0.02)
    assert busy.reports == 0 and "busy" not in capsys.readouterr().err


def test_the_git_revision_is_read_once_and_the_processes_it_starts_inherit_it(monkeypatch):
    # a commit made while a long campaign runs must not change the revision its later units record
    from lstmac.store import io

    monkeypatch.delenv(io.GIT_REVISION_ENV, raising=False)
    answers = iter(["aaaaaaa", "bbbbbbb"])
    monkeypatch.setattr(io, "_read_git_revision", lambda: next(answers))
    assert io.git_revision() == "aaaaaaa"
    assert io.git_revision() == "aaaaaaa"  # the tree moved on; the process keeps the revision it started from
    assert io.run_metadata()["git_revision"] == "aaaaaaa"
    child = subprocess.run(
        [sys.executable, "-c", "from lstmac.store.io import git_revision; print(git_revision())"],
        capture_output=True,
        text=True,
        check=True,
        env=os.environ.copy(),
    )
    assert child.stdout.strip() == "aaaaaaa"
    monkeypatch.setenv(io.GIT_REVISION_ENV, "")  # read and found none: None, not read again
    assert io.git_revision() is None
