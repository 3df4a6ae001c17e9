"""Test-only fault injection for the dataset command: a worker that dies half-way through a shard.

Not part of the package: a test puts ``tests/`` on the workers' path and names
:func:`crash_once` as Ray's ``worker_process_setup_hook``. Each new worker process
then wraps :func:`expert.dataset_worker.solve_trajectories` so that the first shard
task to get past its first trajectory writes the marker file (path in
:data:`MARKER_ENV`) and kills its own process, as if the worker was killed; once the
marker exists, workers solve normally.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

MARKER_ENV = "QUAD2D_TEST_CRASH_MARKER"


def crash_once() -> None:
    """Make this process's next shard task die mid-shard unless the marker file already exists."""
    marker = os.environ.get(MARKER_ENV)
    if not marker or os.path.exists(marker):
        return
    from expert import dataset_worker

    solve = dataset_worker.solve_trajectories

    def die_after_the_first(count: int) -> None:
        if count >= 1 and not os.path.exists(marker):
            Path(marker).write_text(str(os.getpid()))
            os._exit(137)

    def solve_and_die(*args: Any, **kwargs: Any) -> Any:
        return solve(*args, on_solved=die_after_the_first, **kwargs)

    dataset_worker.solve_trajectories = solve_and_die
