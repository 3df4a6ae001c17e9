"""Where a dataset run's tasks execute: in this process, a local process pool, or Ray.

:class:`_Executor` hides the three behind ``map_unordered(fn, arg_tuples)``, which
yields results as they complete; the driver (:mod:`expert.dataset_run`) writes them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from .dataset_interrupt import _worker_init


class _Executor:
    """``map_unordered(fn, arg_tuples)`` yields results as they complete."""

    def __init__(self, backend: str, workers: int, ray_address: str | None) -> None:
        self.backend, self.workers = backend, workers
        self._pool = None
        self._stop = None
        self._ray_started = False
        if backend == "local" and workers > 1:
            import multiprocessing as mp

            # spawn: no state (CasADi, threads) copied from the parent.
            ctx = mp.get_context("spawn")
            self._stop = ctx.Event()
            self._pool = ProcessPoolExecutor(
                max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=(self._stop,)
            )
        elif backend == "ray":
            import ray

            if not ray.is_initialized():
                if ray_address:
                    ray.init(address=ray_address, log_to_driver=False)
                else:
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
                    self._ray_started = True
            self._ray = ray
            self._remote: dict[Callable, Any] = {}
        elif backend not in ("local",):
            raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")

    @property
    def in_process(self) -> bool:
        """Whether the tasks run in this process (which then solves, so defers SIGINT)."""
        return self.backend == "local" and self._pool is None

    def stop(self) -> None:
        """Ask the local workers to stop after their current trajectory (a SIGINT may reach only the driver)."""
        if self._stop is not None:
            self._stop.set()

    def put(self, obj: Any) -> Any:
        return self._ray.put(obj) if self.backend == "ray" else obj

    def map_unordered(self, fn: Callable, args: Iterable[tuple]) -> Iterable[tuple]:
        args = list(args)
        if self.backend == "ray":
            ray = self._ray
            if fn not in self._remote:
                # max_retries: a task whose worker dies is re-run (system failures only).
                self._remote[fn] = ray.remote(num_cpus=1, max_retries=5)(fn)
            pending = [self._remote[fn].remote(*a) for a in args]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        elif self._pool is not None:
            futures = {self._pool.submit(fn, *a) for a in args}
            while futures:
                finished, futures = wait(futures, return_when=FIRST_COMPLETED)
                for fut in finished:
                    yield fut.result()
        else:
            for a in args:
                yield fn(*a)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
        if self._ray_started:
            self._ray.shutdown()
