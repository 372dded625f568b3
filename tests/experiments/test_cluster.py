"""lstmac.experiments.cluster and the long jobs on it: the chunks of a benchmark, the errors, and (slow tier)
a benchmark and a tuning search on a 2-worker local cluster."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lstmac._errors import ConfigError
from lstmac.experiments.benchmark import benchmark_chunks, run_benchmark
from lstmac.experiments.cluster import Cluster


@pytest.mark.parametrize("n, workers", [(1, 2), (7, 2), (8, 1), (200, 2), (200, 16), (33, 4)])
def test_benchmark_chunks_cover_every_run_once(n, workers):
    chunks = benchmark_chunks(n, workers)
    runs = [i for a, b in chunks for i in range(a, b)]
    assert runs == list(range(n))
    assert len(chunks) <= 2 * workers
    assert all(b - a >= min(8, n) for a, b in chunks[:-1])


@pytest.mark.parametrize(
    "kw, words",
    [
        ({"workers": 0}, "positive"),
        ({"scheduler": " "}, "empty"),
        ({"scheduler": "http://127.0.0.1:8786"}, "http:// is not one of tcp://"),
        ({"scheduler": "127.0.0.1:8786"}, "has no scheme: give tcp://HOST:PORT"),
        ({"scheduler": "tcp://127.0.0.1"}, "needs a host and a port"),
        ({"scheduler": "tcp://h:70000"}, "needs a host and a port"),
        ({"workers": 1000}, "a local cluster runs one worker process per core at most"),
    ],
)
def test_bad_cluster_arguments(kw, words):
    with pytest.raises(ConfigError, match=words):
        Cluster(**kw)


def test_map_outside_the_with_block_is_refused():
    with pytest.raises(RuntimeError, match="outside"):
        Cluster(workers=1).map(abs, [(1,)])


def test_a_scheduler_without_workers_is_a_bounded_wait_that_says_so():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None) as empty:
        with pytest.raises(ConfigError, match=r"0 of the 2 worker\(s\) wanted arrived .* in 1 s"):
            with Cluster(empty.scheduler_address, workers=2, timeout=1):
                pass
        with pytest.raises(ConfigError, match=r"0 of the 1 worker\(s\) wanted"):
            with Cluster(empty.scheduler_address, timeout=1):
                pass


def test_an_unreachable_scheduler_is_named():
    with pytest.raises(ConfigError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        with Cluster("tcp://127.0.0.1:9", timeout=2):
            pass


@pytest.fixture(scope="module")
def cluster():
    with Cluster(workers=2) as c:
        yield c


def _square(x):
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x


@pytest.mark.slow
def test_map_keeps_the_order_and_reports_each_task(cluster):
    seen = []
    out = cluster.map(_square, [(i,) for i in range(6)], progress=lambda n, t, k, r: seen.append((n, t, r)))
    assert out == [i * i for i in range(6)]
    assert [n for n, _, _ in seen] == list(range(1, 7)) and sorted(r for *_, r in seen) == out
    with pytest.raises(ValueError, match="negative: -1"):
        cluster.map(_square, [(2,), (-1,)])


@pytest.mark.slow
def test_a_benchmark_on_the_cluster_gives_every_run_the_same_numbers(cluster):
    kw = dict(controllers=["ann", "mrac"], setting="limits", n=16, duration=6.0)
    here = run_benchmark(**kw)
    chunks = []
    there = run_benchmark(cluster=cluster, on_chunk=lambda k, i, n: chunks.append((k, i, n)), **kw)
    assert [c.kind for c in there.controllers] == ["ann", "mrac"]
    for a, b in zip(here.controllers, there.controllers):
        for key in a.metrics:
            np.testing.assert_array_equal(a.metrics[key], b.metrics[key])
    assert ("ann", 2, 2) in chunks and ("mrac", 2, 2) in chunks


@pytest.mark.slow
def test_a_tuning_search_on_the_cluster_shares_one_study(cluster, tmp_path):
    from lstmac.experiments.tuning import tune

    seen = []
    res = tune(
        "mrac",
        setting="limits",
        trials=5,
        duration=6.0,
        cluster=cluster,
        storage=tmp_path / "s.journal",
        progress=lambda i, n, best: seen.append((i, n, best)),
    )
    assert len(res.trials) == 5
    assert res.best_value == min(t["J"] for t in res.trials)
    assert res.trials[0]["params"] == tune("mrac", setting="limits", trials=1, duration=6.0).trials[0]["params"]
    assert (tmp_path / "s.journal").stat().st_size > 0
    assert seen and seen[-1][0] == 5 and seen[-1][2] == res.best_value
    json.dumps(res.to_dict())


def _sleepy(seconds):
    import time

    time.sleep(seconds)
    return seconds


def test_a_stalled_map_names_the_tasks_on_the_workers_before_those_queued():
    where = Cluster._where
    waiting = ["train-a", "row-b", "row-c", "row-d"]
    assert where(waiting, ["train-a", "row-b"]) == "running: row-b, train-a; 2 more queued"
    assert where(waiting[:2], ["train-a", "row-b"]) == "running: row-b, train-a"
    assert where(waiting, []) == "waiting on train-a, row-b, row-c, row-d"  # the scheduler could not say


@pytest.mark.slow
def test_a_stalled_map_on_the_cluster_says_which_tasks_run(cluster, capsys, monkeypatch):
    monkeypatch.setattr(cluster, "stall", 0.5)
    assert cluster.map(_sleepy, [(2.0,), (2.0,)]) == [2.0, 2.0]
    err = capsys.readouterr().err
    assert "no task has finished for 0.5 s on 2 worker(s); running: _sleepy-" in err and "waiting on" not in err


def _started(seconds):
    import time

    t = time.monotonic()
    time.sleep(seconds)
    return t


def test_a_map_starts_its_tasks_in_order_each_on_the_next_free_worker():
    # a scheduler given every task at once places them up front: a worker busy with the first, long task
    # kept its share of the later ones waiting while the other worker ran the rest out of order
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as local,
        Cluster(local.scheduler_address, workers=2, timeout=30) as cluster,
    ):
        started = cluster.map(_started, [(1.5,)] + [(0.1,)] * 7)
    assert all(b >= a - 0.05 for a, b in zip(started, started[1:])), started
    assert started[-1] - started[0] < 1.4  # the short tasks ran beside the long one (1.5 s), not after it


def test_a_stalled_map_says_so_once_per_silence_even_when_it_polls(capsys):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as local,
        Cluster(local.scheduler_address, workers=1, timeout=30) as cluster,
    ):
        cluster.stall = 0.5
        cluster.map(_sleepy, [(1.6,)], poll=lambda: None, poll_every=0.05)
    lines = capsys.readouterr().err.count("no task has finished for 0.5 s")
    assert 1 <= lines <= 3, lines  # at 0.5, 1.0 and 1.5 s; not at every poll
