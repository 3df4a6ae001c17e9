"""Where a dataset run's tasks execute: :class:`expert.executor.Executor`, with the run's stop signal.

:class:`_Executor` is the project's executor whose local workers also get the driver's
stop event (:func:`expert.dataset_interrupt._worker_init`): a SIGINT may reach only the
driver, which then asks the workers to stop after their current trajectory.
"""

from __future__ import annotations

from typing import Any

from .dataset_interrupt import _worker_init
from .executor import Executor


class _Executor(Executor):
    """:class:`~expert.executor.Executor` for a dataset run; :meth:`stop` reaches the local workers."""

    def __init__(self, backend: str, workers: int, ray_address: str | None) -> None:
        self._stop: Any = None
        if backend == "local" and workers > 1:
            import multiprocessing as mp

            # spawn (the executor's default): no state (CasADi, threads) copied from the parent.
            self._stop = mp.get_context("spawn").Event()
            super().__init__(backend, workers, ray_address, _worker_init, (self._stop,))
        else:
            super().__init__(backend, workers, ray_address)

    def stop(self) -> None:
        """Ask the local workers to stop after their current trajectory (a SIGINT may reach only the driver)."""
        if self._stop is not None:
            self._stop.set()
