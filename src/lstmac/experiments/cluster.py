"""Where the long jobs run: a Dask distributed cluster (the ``cluster`` extra).

:class:`Cluster` is the one place that knows Dask.  A sweep's cells (:mod:`lstmac.experiments.sweep`),
a tuning search's trials (:func:`lstmac.experiments.tuning.tune`) and a benchmark's chunks of
schedules (:func:`lstmac.experiments.benchmark.run_benchmarks`) are handed to it as plain functions
of picklable arguments, and it gives back their results in order, calling a progress function
as each task finishes.

* With no address it starts a ``LocalCluster`` on this machine: one worker *process* per core
  (``workers``), one thread each, nothing to set up.
* With ``scheduler="tcp://HOST:PORT"`` it connects to a running cluster (``dask scheduler`` on
  one machine, ``dask worker tcp://HOST:PORT --nworkers N --nthreads 1`` on each of the
  others; docs/cluster.md).  The workers must see the same file system as the client (the run
  folders are written by the workers).

Each task sets up its worker before it computes (:func:`worker_setup`): one XLA CPU device
(``LSTMAC_CPU_DEVICES`` on the worker overrides it), since the worker processes share the cores
among themselves, and matplotlib's file-only backend.

A worker that dies in the middle of a task (killed, out of memory) is survived: the scheduler
gives its task to another worker (up to Dask's ``distributed.scheduler.allowed-failures``
times, default 3), and a task that resumes from its own checkpoints ends as an undisturbed one.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from lstmac._errors import ConfigError
from lstmac._threads import stall_seconds

__all__ = ["Cluster", "worker_setup", "cluster_available", "check_address"]

#: the environment of a local cluster's worker processes: one CPU device and one BLAS thread each
WORKER_ENV = {"LSTMAC_CPU_DEVICES": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


#: the address schemes Dask's schedulers listen on
SCHEMES = ("tcp", "tls", "ucx", "inproc")


def check_address(address: Any) -> str:
    """A scheduler address ``tcp://HOST:PORT`` (or tls, ucx, inproc), or a ConfigError that says what is wrong."""
    text = str(address).strip() if isinstance(address, str) else ""
    if not text:
        raise ConfigError("the scheduler address is empty (give tcp://HOST:PORT, or leave it out for a local cluster)")
    scheme, sep, rest = text.partition("://")
    if not sep:
        raise ConfigError(f"the scheduler address {text!r} has no scheme: give tcp://HOST:PORT (e.g. tcp://{text})")
    if scheme not in SCHEMES:
        raise ConfigError(
            f"the scheduler address {text!r} is not a Dask scheduler's ({scheme}:// is not one of "
            f"{', '.join(s + '://' for s in SCHEMES)}): give tcp://HOST:PORT, the address `dask scheduler` prints"
        )
    host, colon, port = rest.rpartition(":") if scheme != "inproc" else (rest, "", "")
    if scheme != "inproc" and (not colon or not host or not port.isdigit() or not 0 < int(port) < 65536):
        raise ConfigError(
            f"the scheduler address {text!r} needs a host and a port: tcp://HOST:PORT (e.g. tcp://10.0.0.1:8786)"
        )
    return text


def cluster_available() -> bool:
    """Whether Dask distributed is installed (``pip install 'lstmac[cluster]'``)."""
    try:
        import distributed  # noqa: F401, PLC0415
    except ImportError:
        return False
    return True


def _distributed() -> Any:
    try:
        import distributed  # noqa: PLC0415 - optional extra
    except ImportError:
        raise ConfigError("running on a cluster needs Dask distributed: pip install 'lstmac[cluster]'") from None
    return distributed


def worker_setup() -> int:
    """What a task does first on its worker: one XLA CPU device (or ``LSTMAC_CPU_DEVICES``) and the
    Agg backend of matplotlib.  Returns the number of CPU devices in effect."""
    import matplotlib  # noqa: PLC0415

    from lstmac._jax import configure_cpu_devices  # noqa: PLC0415

    matplotlib.use("Agg")
    return configure_cpu_devices(int(os.environ.get("LSTMAC_CPU_DEVICES") or 1))


def _call(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
    worker_setup()
    return fn(*args, **kwargs)


class Cluster:
    """A Dask client over a local or remote cluster, used as a context manager.

    Arguments:
        scheduler: ``tcp://HOST:PORT`` of a running Dask scheduler, or None for a ``LocalCluster``.
        workers: the local cluster's worker processes (default: one per core); with a scheduler,
            how many workers to wait for before the first task (default: none).
        timeout: seconds to wait for the scheduler and the workers.

    Example:
        >>> with Cluster(workers=2) as cluster:                      # doctest: +SKIP
        ...     squares = cluster.map(pow, [(2, 2), (3, 2)])
    """

    def __init__(self, scheduler: str | None = None, *, workers: int | None = None, timeout: float = 120.0) -> None:
        if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
            raise ConfigError(f"workers must be a positive integer, got {workers!r}")
        if scheduler is not None:
            scheduler = check_address(scheduler)
        if scheduler is None and workers is not None and int(workers) > (os.cpu_count() or 1):
            raise ConfigError(
                f"--workers {workers}: this machine has {os.cpu_count() or 1} core(s), and a local cluster runs "
                "one worker process per core at most; for more, start a Dask cluster over several machines "
                "and give --scheduler tcp://HOST:PORT (docs/cluster.md)"
            )
        self.scheduler = scheduler
        self.workers = None if workers is None else int(workers)
        self.timeout = float(timeout)
        #: seconds without a finished task after which :meth:`map` reports the tasks it waits on
        self.stall = stall_seconds()
        self.client: Any = None
        self._local: Any = None

    def __enter__(self) -> Cluster:
        distributed = _distributed()
        if self.scheduler is None:
            n = self.workers or os.cpu_count() or 1
            self._local = distributed.LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, env=dict(WORKER_ENV)
            )
            self.client = distributed.Client(self._local, timeout=self.timeout)
        else:
            try:
                self.client = distributed.Client(self.scheduler, timeout=self.timeout)
            except (OSError, TimeoutError, ValueError, TypeError) as exc:
                raise ConfigError(f"cannot reach the Dask scheduler at {self.scheduler}: {exc}") from None
        # a bounded wait: a scheduler without workers would hold every task for ever
        want = self.workers if self.workers is not None else 1
        try:
            self.client.wait_for_workers(want, timeout=self.timeout)
        except (TimeoutError, OSError) as exc:
            have = self.n_workers
            self.__exit__(None, None, None)
            where = f"the Dask scheduler at {self.scheduler}" if self.scheduler else "the local cluster"
            hint = f" (start them: dask worker {self.scheduler} --nworkers N --nthreads 1)" if self.scheduler else ""
            raise ConfigError(
                f"{have} of the {want} worker(s) wanted arrived at {where} in {self.timeout:g} s{hint}"
            ) from exc
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.client is not None:
            self.client.close()
        if self._local is not None:
            self._local.close()
        self.client = self._local = None

    @property
    def n_workers(self) -> int:
        """The workers the scheduler knows now."""
        return len(self.client.scheduler_info()["workers"]) if self.client is not None else 0

    def _threads(self) -> int:
        """The worker threads the scheduler knows now (at least 1: tasks handed to a cluster without workers
        wait for one)."""
        try:
            return max(1, sum(self.client.nthreads().values()))  # type: ignore[union-attr]
        except Exception:  # a scheduler that has gone: the wait below says so
            return 1

    def _on_workers(self) -> list[str]:
        """The keys of the tasks the workers hold now (running, or next on a worker); [] where the scheduler
        cannot say."""
        try:
            return [k for held in self.client.processing().values() for k in held]  # type: ignore[union-attr]
        except Exception:  # an old scheduler, or one that has gone: the message names the waiting tasks only
            return []

    @staticmethod
    def _where(waiting: Sequence[str], running: Sequence[str]) -> str:
        """Where a stalled map stands: the tasks on the workers, then the count of those queued behind them."""

        def names(items: Sequence[str]) -> str:
            return ", ".join(items[:5]) + (f" and {len(items) - 5} more" if len(items) > 5 else "")

        if not running:
            return f"waiting on {names(list(waiting))}"
        queued = len(waiting) - len(running)
        return f"running: {names(sorted(running))}" + (f"; {queued} more queued" if queued > 0 else "")

    @property
    def address(self) -> str:
        return self.client.scheduler.address if self.client is not None else ""

    def map(
        self,
        fn: Callable[..., Any],
        args: Sequence[tuple[Any, ...]],
        *,
        kwargs: Sequence[dict[str, Any]] | None = None,
        keys: Sequence[str] | None = None,
        progress: Callable[[int, int, str, Any], None] | None = None,
        poll: Callable[[], None] | None = None,
        poll_every: float = 2.0,
    ) -> list[Any]:
        """Run ``fn(*args[i], **kwargs[i])`` for every ``i`` on the workers; their results, in order.

        The tasks start in the order given: the cluster holds at most one task per worker thread, and the
        next is handed over as one finishes, so a free worker always takes the first task not yet started
        (a scheduler given every task at once places them on the workers up front, and a worker busy with a
        long task keeps its share waiting while another runs the later ones).

        Arguments:
            fn: a module-level function (it is pickled to the workers).
            args, kwargs: the calls' arguments.
            keys: a name per task (shown in progress and in errors; default ``fn``'s name and ``i``).
            progress: called with ``(finished, total, key, result)`` as each task finishes.
            poll: called every ``poll_every`` seconds while tasks run (e.g. to report the trials of a
                shared Optuna study).

        Raises:
            Exception: the first failed task's error, re-raised here (the other tasks are cancelled).
        """
        if self.client is None:
            raise RuntimeError("Cluster.map outside its with block")
        client = self.client
        kwargs = list(kwargs) if kwargs is not None else [{} for _ in args]
        keys = list(keys) if keys is not None else [f"{getattr(fn, '__name__', 'task')}-{i}" for i in range(len(args))]
        if not (len(kwargs) == len(args) == len(keys)):
            raise ValueError("args, kwargs and keys differ in length")
        distributed = _distributed()
        stamp = f"{time.time_ns():x}"
        futures: list[Any] = []
        where: dict[str, int] = {}
        out: list[Any] = [None] * len(args)
        pending: set[Any] = set()

        def hand_over() -> None:  # the next tasks, one per free worker thread
            while len(futures) < len(args) and len(pending) < self._threads():
                i = len(futures)
                fut = client.submit(
                    _call, fn, tuple(args[i]), dict(kwargs[i]), key=f"lstmac-{keys[i]}-{stamp}", pure=False
                )
                futures.append(fut)
                where[fut.key] = i
                pending.add(fut)

        n = 0
        last = time.monotonic()
        try:
            hand_over()
            while pending:
                try:
                    done, pending = distributed.wait(
                        list(pending),
                        timeout=min(poll_every, self.stall) if poll else self.stall,
                        return_when="FIRST_COMPLETED",
                    )
                except TimeoutError:  # nothing finished in that time
                    done = set()
                pending = set(pending)
                if done:
                    last = time.monotonic()
                elif time.monotonic() - last >= self.stall:
                    stalled = [keys[where[f.key]] for f in pending] + keys[len(futures) :]
                    print(
                        f"lstmac: no task has finished for {self.stall:g} s on {self.n_workers} worker(s); "
                        + self._where(sorted(stalled), [keys[where[k]] for k in self._on_workers() if k in where]),
                        file=sys.stderr,
                        flush=True,
                    )
                    if self.n_workers == 0:
                        raise ConfigError(
                            f"every worker has left the cluster at {self.address}; {len(stalled)} task(s) wait: "
                            "start workers, then run the same command with --resume"
                        )
                    last = time.monotonic()  # the next line after another such silence, not at every poll
                for fut in sorted(done, key=lambda f: where[f.key]):
                    i = where[fut.key]
                    out[i] = fut.result()
                    n += 1
                    if progress is not None:
                        progress(n, len(args), keys[i], out[i])
                hand_over()
                if poll is not None:
                    poll()
        except BaseException:
            for f in futures:
                f.cancel()
            raise
        return out
