"""The seeds' worker pool of training: the seeds train free between checkpoints.

Each worker thread (one per CPU device) runs one seed's next episode (and its validation when
due) at a time, always taking the seed that is furthest behind, so 3 seeds on 2 cores keep both
cores busy (a lock-step episode of 3 seeds took two rounds of the slowest seed).  JAX releases
the GIL while it computes, and every thread computes on the one task device, so that each kernel
compiles once (:func:`lstmac._jax.task_device`).  A seed's numbers do not depend on where or
beside which seeds it runs.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol

import jax
import numpy as np

__all__ = ["SeedPool", "SeedTrainer"]


class SeedTrainer(Protocol):
    """What the pool needs of a trainer (:class:`lstmac.training.trainer.Trainer`)."""

    seeds: list[int]

    def devices(self) -> list: ...

    def device_for(self, i: int) -> jax.Device: ...

    def seed_episode(self, state: Any, i: int, ep: int, device: jax.Device) -> dict: ...


class SeedPool:
    """The worker threads that train a trainer's seeds (:class:`SeedTrainer`).

    Arguments:
        workers: the most threads it starts (one per CPU device).
    """

    def __init__(self, workers: int) -> None:
        self.workers = max(1, int(workers))
        self._executor: ThreadPoolExecutor | None = None

    def executor(self, workers: int) -> ThreadPoolExecutor:
        """The thread pool, made on first use and kept (its threads are reused block after block)."""
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max(workers, self.workers), thread_name_prefix="lstmac-seed")
        return self._executor

    def run_block(self, trainer: SeedTrainer, state: Any, stop: int, bar: Any) -> None:
        """Train every seed of ``trainer`` from ``state.episode`` to ``stop``; one worker thread per
        device, each taking the seed furthest behind (all compute on the task device); the log rows
        are appended in (episode, seed) order.  On an error or an interrupt, ``state`` goes back to
        the block's start."""
        n_seeds = len(trainer.seeds)
        devices = trainer.devices()
        workers = min(n_seeds, len(devices))
        done = [state.episode] * n_seeds
        busy = [False] * n_seeds
        rows: list[dict] = []
        errors: list[BaseException] = []
        lock = threading.Lock()
        shown: dict[str, Any] = {"min": state.episode, "loss": {}, "val": {}}

        def finished(i: int, ep: int, row: dict) -> None:
            with lock:
                done[i] = ep + 1
                busy[i] = False
                rows.append(row)
                shown["loss"][i] = row["loss"]
                if not math.isnan(row["val_score"]):
                    shown["val"][i] = row["val_score"]
                low = min(done)
                if low > shown["min"]:
                    bar.update(low - shown["min"])
                    shown["min"] = low
                    post = {"loss": f"{np.median(list(shown['loss'].values())):.3g}"}
                    if shown["val"]:
                        post["val"] = f"{np.median(list(shown['val'].values())):.3g}"
                    bar.set_postfix(post)

        # on an error or an interrupt the state goes back to the block's start (the last checkpoint's
        # state), not a mix of seeds at different episodes
        saved = (
            list(state.params),
            list(state.opt_state),
            list(state.average),
            list(state.best_params),
            state.best_score.copy(),
            state.best_episode.copy(),
        )

        def restore() -> None:
            state.params, state.opt_state, state.average, state.best_params = (list(x) for x in saved[:4])
            state.best_score, state.best_episode = saved[4].copy(), saved[5].copy()

        if workers <= 1:  # one device: the seeds in turn, each validation spread over the devices
            try:
                for ep in range(state.episode, stop):
                    for i in range(n_seeds):
                        finished(i, ep, trainer.seed_episode(state, i, ep, None))
            except BaseException:
                restore()
                raise
        else:

            def worker() -> None:
                while True:
                    with lock:
                        free = [i for i in range(n_seeds) if not busy[i] and done[i] < stop]
                        if errors or not free:
                            return
                        i = min(free, key=lambda j: (done[j], j))
                        busy[i] = True
                        ep = done[i]
                    try:
                        row = trainer.seed_episode(state, i, ep, trainer.device_for(i))
                    except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                        with lock:
                            errors.append(exc)
                        return
                    finished(i, ep, row)

            futures = [self.executor(len(devices)).submit(worker) for _ in range(workers)]
            try:
                for fut in futures:
                    fut.result()
            except BaseException as exc:  # Ctrl-C here: the workers stop after their current episode
                with lock:
                    errors.append(exc)
                for fut in futures:
                    while not fut.done():
                        try:
                            fut.result()
                        except BaseException:  # noqa: BLE001, S110 - a second Ctrl-C while they finish
                            pass
                restore()
                raise
            if errors:
                restore()
                raise errors[0]
        rows.sort(key=lambda r: (r["episode"], trainer.seeds.index(r["seed"])))
        state.log.extend(rows)
