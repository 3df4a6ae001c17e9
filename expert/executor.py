"""Where a job's independent tasks run: in this process, a local process pool, or Ray.

Every parallel job of the project (the dataset, the relabelling, the course data, the
expert's reference tables and the evaluation suites) hands its tasks to one
:class:`Executor`, so that one switch, ``backend="ray"`` (``--backend ray
[--ray-address HOST:PORT]`` on a command line), moves any of them from this machine's
cores to a Ray cluster without touching the job.

* ``backend="local"``, ``workers=1``: the tasks run here, one after the other, when
  their results are asked for (a job stopping early solves nothing more).
* ``backend="local"``, ``workers > 1``: a process pool. ``start_method="spawn"`` (the
  default) copies no state (CasADi, threads) from this process; a job whose workers
  need state builds it in ``initializer``. ``"fork"`` inherits this process as it is:
  cheap, and the only way to hand a worker objects that do not pickle (closures).
* ``backend="ray"``: a task per call on the Ray instance at ``ray_address``, or on one
  started here with ``workers`` CPUs (shut down by :meth:`Executor.close`). The
  arguments, the results and ``initargs`` travel through Ray's object store, so the
  machines need no shared disk.

``initializer(*initargs)`` prepares each process that runs tasks, once, before its
first one: the pool runs it as each worker starts; a Ray worker, which serves many jobs,
runs it on its first task of this executor; in this process it runs before the first task.

:meth:`Executor.map_unordered` and :meth:`Executor.map_indexed` yield results as tasks complete
(the index puts them back in order); :meth:`Executor.map` returns them in order.
A task that raises reaches the caller as that exception, with a note naming the task.
"""

from __future__ import annotations

import argparse
import numbers
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from types import TracebackType
from typing import Any, NoReturn

__all__ = ["BACKENDS", "Executor", "add_backend_arguments"]

BACKENDS = ("local", "ray")
"""The values of ``backend``: this machine, or Ray."""

_READY: set[str] = set()
"""In a Ray worker process: the executors (by token) whose initializer has run here."""


def _ray_task(token: str, setup: tuple[Callable, list] | None, fn: Callable, *args: Any) -> Any:
    """A task on Ray: this worker's per-process setup for executor ``token``, on its first task, then ``fn``.

    ``args`` are the task's own (top-level, so that Ray resolves an :meth:`Executor.put` reference
    among them); ``setup`` holds the initializer and, in a list (so that Ray does not resolve it for
    every task), the object-store reference of its arguments, fetched only when the setup runs.
    """
    if setup is not None and token not in _READY:
        import ray

        initializer, (initargs,) = setup
        initializer(*ray.get(initargs))
        _READY.add(token)
    return fn(*args)


def _describe(fn: Callable, index: int, args: tuple) -> str:
    """The note added to a task's exception: which task it was, arguments shortened."""
    text = repr(args)
    text = text if len(text) <= 200 else text[:197] + "..."
    return f"in task {index}: {getattr(fn, '__qualname__', repr(fn))}{text}"


def _raise_noted(exc: BaseException, fn: Callable, index: int, args: tuple) -> NoReturn:
    exc.add_note(_describe(fn, index, args))
    raise exc


class Executor:
    """Run independent tasks here, in a local process pool or on Ray (see the module docstring).

    Use it as a context manager (or call :meth:`close`): the pool's processes and a Ray
    instance started here live until then.
    """

    def __init__(
        self,
        backend: str = "local",
        workers: int = 1,
        ray_address: str | None = None,
        initializer: Callable[..., None] | None = None,
        initargs: tuple = (),
        *,
        start_method: str = "spawn",
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
        if isinstance(workers, bool) or not isinstance(workers, numbers.Integral) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self.backend: str = backend
        self.workers: int = int(workers)
        self._initializer: Callable[..., None] | None = initializer
        self._initargs: tuple = tuple(initargs)
        self._pool: ProcessPoolExecutor | None = None
        self._ray: Any = None
        self._ray_started: bool = False
        if backend == "local" and workers > 1:
            import multiprocessing as mp

            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=mp.get_context(start_method),
                initializer=initializer,
                initargs=self._initargs,
            )
        elif backend == "ray":
            self._start_ray(ray_address)

    def _start_ray(self, ray_address: str | None) -> None:
        import ray

        if not ray.is_initialized():
            if ray_address:
                ray.init(address=ray_address, log_to_driver=False)
            else:
                ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False)
                self._ray_started = True
        self._ray = ray
        # max_retries: a task whose worker dies is run again (system failures only, not the task's exceptions).
        self._task = ray.remote(num_cpus=1, max_retries=5)(_ray_task)
        self._token = uuid.uuid4().hex
        self._setup = None if self._initializer is None else (self._initializer, [ray.put(self._initargs)])

    @property
    def in_process(self) -> bool:
        """Whether the tasks run in this process (a job that solves here then defers SIGINT itself)."""
        return self._pool is None and self._ray is None

    def put(self, obj: Any) -> Any:
        """``obj`` as a task argument shared by many tasks: on Ray, stored once (a reference); else itself."""
        return self._ray.put(obj) if self._ray is not None else obj

    def map_unordered(self, fn: Callable, arg_tuples: Iterable[tuple]) -> Iterator[Any]:
        """``fn(*args)`` for each tuple of ``arg_tuples``, yielded as each completes (any order but in process)."""
        return (result for _, result in self.map_indexed(fn, arg_tuples))

    def map(self, fn: Callable, arg_tuples: Iterable[tuple], each: Callable[[Any], None] | None = None) -> list:
        """``[fn(*args) for args in arg_tuples]``, in that order; ``each(result)`` as each completes (progress)."""
        args = list(arg_tuples)
        results: list = [None] * len(args)
        for i, value in self.map_indexed(fn, args):
            results[i] = value
            if each is not None:
                each(value)
        return results

    def map_indexed(self, fn: Callable, arg_tuples: Iterable[tuple]) -> Iterator[tuple[int, Any]]:
        """``(i, fn(*args_i))`` as each task completes: the index puts results back in order.

        A pool or Ray gets every task at once, before this returns (so this process can do
        other work meanwhile); in this process each task runs when the iterator reaches it.
        """
        args = [tuple(a) for a in arg_tuples]
        if self._ray is not None:
            return self._collect_ray(fn, args)
        if self._pool is not None:
            futures = {self._pool.submit(fn, *a): i for i, a in enumerate(args)}
            return self._collect_pool(fn, args, futures)
        return self._run_here(fn, args)

    def _run_here(self, fn: Callable, args: list[tuple]) -> Iterator[tuple[int, Any]]:
        if self._initializer is not None:
            self._initializer(*self._initargs)
            self._initializer = None  # once per process
        for i, a in enumerate(args):
            try:
                value = fn(*a)
            except Exception as exc:
                _raise_noted(exc, fn, i, a)
            yield i, value

    def _collect_pool(self, fn: Callable, args: list[tuple], futures: dict[Future, int]) -> Iterator[tuple[int, Any]]:
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in sorted(finished, key=futures.__getitem__):
                i = futures[fut]
                try:
                    value = fut.result()
                except Exception as exc:
                    _raise_noted(exc, fn, i, args[i])
                yield i, value

    def _collect_ray(self, fn: Callable, args: list[tuple]) -> Iterator[tuple[int, Any]]:
        name = getattr(fn, "__qualname__", "task")
        refs = [self._task.options(name=name).remote(self._token, self._setup, fn, *a) for a in args]
        return self._wait_ray(fn, args, refs)

    def _wait_ray(self, fn: Callable, args: list[tuple], refs: list) -> Iterator[tuple[int, Any]]:
        index, pending = {ref: i for i, ref in enumerate(refs)}, refs
        while pending:
            done, pending = self._ray.wait(pending, num_returns=1)
            i = index[done[0]]
            try:
                value = self._ray.get(done[0])
            except Exception as exc:
                _raise_noted(exc, fn, i, args[i])
            yield i, value

    def close(self) -> None:
        """Stop the pool (cancelling tasks not yet started) and a Ray instance started here."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
        if self._ray_started:
            self._ray.shutdown()
            self._ray_started = False

    def __enter__(self) -> Executor:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """``--backend {local,ray}`` and ``--ray-address``: every parallel command offers them alike."""
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local", help="local: --workers processes here; ray: Ray tasks"
    )
    parser.add_argument(
        "--ray-address", default=None, help="an existing Ray cluster, HOST:PORT (default: start a local one)"
    )
