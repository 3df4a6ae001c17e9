"""The suites' framework: a suite is a :class:`Plan` of independent :class:`Cell` s, run by :func:`run_cells`.

A cell is one picklable piece of work, ``fn(policies[policy], *args)`` (a batch of flights of
one policy); a plan is a suite's cells and the function that builds its table from their
results. :func:`run_cells` runs the cells of any number of plans together, each distinct cell
once, in this process, a local pool or on Ray (:class:`expert.executor.Executor`); every cell
is deterministic, so the tables do not depend on where they ran. The suites themselves are in
:mod:`evaluate.suites` (the box, the flight test, ...) and :mod:`evaluate.course_suite`.
"""

from __future__ import annotations

import copy
import hashlib
import os
import pickle
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from quad2d_env.config import Quad2DConfig

__all__ = ["PolicyFactory", "Cell", "Plan", "chain", "run_cells", "default_workers"]

PolicyFactory = Callable[[Quad2DConfig], Callable]
"""A config to a fresh controller for it."""


@dataclass(frozen=True)
class Cell:
    """One independent piece of a suite: ``fn(policies[policy], *args)``, picklable (see :func:`run_cells`).

    ``cost`` orders the work (largest first) when cells run in parallel.
    """

    policy: str
    fn: Callable
    args: tuple
    cost: float = 1.0

    def key(self) -> tuple:
        """Equal for cells that compute the same thing (so it is computed once)."""
        return (self.policy, self.fn.__module__, self.fn.__qualname__, _fingerprint(self.args))


def _fingerprint(value) -> str:
    if isinstance(value, np.ndarray):
        digest = hashlib.sha1(np.ascontiguousarray(value).tobytes()).hexdigest()
        return f"array{value.shape}{value.dtype}:{digest}"
    if isinstance(value, (tuple, list)):
        return "(" + ",".join(_fingerprint(v) for v in value) + ")"
    if isinstance(value, pd.DataFrame):
        return "frame:" + hashlib.sha1(pd.util.hash_pandas_object(value).to_numpy().tobytes()).hexdigest()
    if callable(value) and hasattr(value, "__qualname__"):
        return f"{getattr(value, '__module__', '')}.{value.__qualname__}"
    return repr(value)


@dataclass
class Plan:
    """A suite as cells and the function that builds its table from their results (in cell order)."""

    cells: list[Cell]
    assemble: Callable[[list], pd.DataFrame]

    def run(self, policies: Mapping[str, PolicyFactory], workers: int = 1, **where) -> pd.DataFrame:
        """The suite's table, its cells run by :func:`run_cells` (``where``: its ``backend``, ``ray_address``)."""
        return self.assemble(run_cells(self.cells, policies, workers, **where))


def chain(plans: list[Plan], combine: Callable[[list[pd.DataFrame]], pd.DataFrame]) -> Plan:
    """One plan of several: their cells in order, their tables handed to ``combine``."""
    sizes = [len(p.cells) for p in plans]

    def assemble(results):
        tables, at = [], 0
        for plan, size in zip(plans, sizes):
            tables.append(plan.assemble(results[at : at + size]))
            at += size
        return combine(tables)

    return Plan([c for p in plans for c in p.cells], assemble)


_POLICIES: Mapping[str, PolicyFactory] = {}
"""In a worker process: the factories of the cells (set by :func:`_worker_init`)."""


def _run_cell(cell: Cell):
    return cell.fn(_POLICIES[cell.policy], *cell.args)


def _worker_init(policies: Mapping[str, PolicyFactory]) -> None:
    """A worker's setup: the cells' factories, and one BLAS thread (small matrices: one thread per worker is
    faster, and the workers fill the cores)."""
    from threadpoolctl import threadpool_limits

    global _POLICIES
    _POLICIES = policies
    threadpool_limits(1)


def _picklable(cell: Cell) -> bool:
    try:
        pickle.dumps(cell)
    except Exception:  # lambdas, closures, open handles: run in this process instead
        return False
    return True


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def run_cells(
    cells: list[Cell],
    policies: Mapping[str, PolicyFactory],
    workers: int = 1,
    progress: bool = False,
    done: Callable[[int], None] | None = None,
    *,
    backend: str = "local",
    ray_address: str | None = None,
) -> list:
    """The results of ``cells``, in order, each computed once (equal :meth:`Cell.key`).

    ``workers`` > 1 (or ``backend="ray"``) runs them on an :class:`expert.executor.Executor`,
    largest ``cost`` first; a cell that cannot be pickled runs here. The local pool forks: its
    workers inherit ``policies`` as they are (the registry's factories are closures, which do
    not pickle), while Ray gets them through cloudpickle. Every cell is deterministic, so the
    results equal the serial ones. ``done(i)`` is called as each distinct cell ``i`` finishes.
    """
    from tqdm.auto import tqdm

    from expert.executor import Executor

    unique: dict[tuple, int] = {}
    index = [unique.setdefault(cell.key(), len(unique)) for cell in cells]
    first = {u: i for i, u in reversed(list(enumerate(index)))}
    todo = [cells[first[u]] for u in range(len(unique))]
    out: list = [None] * len(todo)
    bar = tqdm(total=len(todo), desc="flights", unit="cell", disable=not progress)

    def finish(u, value):
        out[u] = value
        bar.update()
        if done is not None:
            done(u)

    parallel = workers > 1 or backend == "ray"
    remote = sorted((u for u in range(len(todo)) if parallel and _picklable(todo[u])), key=lambda u: -todo[u].cost)
    local = sorted(set(range(len(todo))) - set(remote))
    if remote:
        size = min(workers, len(remote))
        with Executor(backend, size, ray_address, _worker_init, (policies,), start_method="fork") as ex:
            running = ex.map_indexed(_run_cell, [(todo[u],) for u in remote])  # submitted: they run meanwhile
            for u in local:
                finish(u, todo[u].fn(policies[todo[u].policy], *todo[u].args))
            for j, value in running:
                finish(remote[j], value)
    else:
        for u in local:
            finish(u, todo[u].fn(policies[todo[u].policy], *todo[u].args))
    bar.close()
    # A result used by several cells is copied, so that one table's edits do not reach another's.
    seen: set[int] = set()
    results = []
    for u in index:
        results.append(copy.deepcopy(out[u]) if u in seen else out[u])
        seen.add(u)
    return results
