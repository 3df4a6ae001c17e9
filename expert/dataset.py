"""The paper's dataset: optimal trajectories from initial states sampled in a box.

    python -m expert.dataset --n 250000 --eps 0.2 --out data/eps0.2 --seed 0
    python -m expert.dataset ... --backend ray [--ray-address HOST:PORT]

Layout of ``--out``::

    manifest.json                 config, eps, seed, K, package version, counts
    library.npz                   warm-start library (solved from the same seed)
    shards/shard-00000.parquet    every state-control pair of trajectories [0, S)
    shards/failures-00000.parquet the failed trajectories of that range, with cause

Consecutive manoeuvres: ``--final-speed MAX`` (or ``MIN MAX``) ends trajectory ``i``
at a velocity of speed uniform in [MIN, MAX] (MIN defaults to 0) and direction
uniform in [0, 2 pi) (from +x towards +z), drawn from ``SeedSequence(seed,
spawn_key=(3, 0, i))``, a stream of its own, so the initial states are those of
the same seed without the option; ``--free-attitude`` leaves the final pitch and
rate free. Both are recorded in the manifest's spec (and so in its content key),
and the shards gain the columns ``vx_f`` and ``vz_f``. Not every velocity in the
box can be reached: with the paper's thrust and drag the drone cannot climb faster
than ``(2 F_max / m - g) / beta`` (4.55 m/s), so such problems are recorded failures.
Without the options the spec, the manifest and the shards are what they were before
the options existed.

Trajectory ``i``'s initial state is drawn from ``SeedSequence(seed, spawn_key=(0, i))``,
so it does not depend on which worker solves it or when. Shard ``j`` holds the
ids ``[S j, S (j + 1))``; it is written to a temporary file, flushed and
renamed (``os.replace``), its failures file first and its data file last, so a
shard exists completely or not at all. A killed run started again with the
same arguments solves only the missing shards: nothing lost, nothing duplicated,
and the same seed gives the same files.

Speed: every worker solves with a :class:`~expert.warmstart.SolutionLibrary`
built first, in stages (64, 256, 1024, 4096 trajectories by default, never
more than ``--n``), each stage warm-started from the previous ones; its
initial states come from the same seed on a separate stream
(``spawn_key=(1, j)``), so it is deterministic too. Determinism is bitwise on
one machine and software stack (IPOPT, MUMPS and BLAS are run single-threaded);
another CPU may differ in the last digits, within the solver tolerance.

Parallelism: ``--workers`` processes (default: all cores), or ``--backend ray``
on an existing cluster (``--ray-address``) or a local one. Ray re-runs a task
whose worker dies; shards are written by the driver, so workers need no shared disk.

Interrupts: Ctrl-C (SIGINT) stops the run after the trajectory being solved,
with a message and exit status 130; the rerun resumes exactly. CasADi would
turn a SIGINT that lands inside IPOPT into a failed solve, which the retry
ladder then answers with another rung, so a process that solves (the command
itself with ``--workers 1``, every local worker) only records the signal and
stops between trajectories (see :func:`_deferred_sigint`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import json
import math
import os
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np
import pandas as pd

from quad2d_env.config import PAPER_INITIAL_BOX, Quad2DConfig, QuadParams
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES

from .quadrotor_ocp import DEFAULT_TF_BOUNDS, COLD_OPTIONS, WARM_OPTIONS, Tolerance, check_initial_state, solve_one
from .warmstart import SolutionLibrary, Trajectory

__all__ = [
    "DatasetSpec", "initial_state", "solve_trajectories", "generate", "load_dataset", "load_failures",
    "load_manifest", "split_ids", "main", "FORMAT", "Interrupted", "check_out", "dataset_status",
    "final_velocity", "data_columns",
]

FORMAT = "quad2d-expert-dataset/1"
LIBRARY_STAGES = (64, 256, 1024, 4096)
CRASH_ENV = "QUAD2D_EXPERT_CRASH_ONCE"
"""Fault injection for tests: if set to a path that does not exist, the first shard
task creates it and kills its own process half-way through the shard."""

_DATA_STREAM, _LIBRARY_STREAM = 0, 1
_FINAL_VELOCITY_STREAM = 3  # 2 is split_ids' permutation


@dataclass(frozen=True)
class DatasetSpec:
    """Everything that determines a dataset's content (the manifest records it)."""

    n: int
    eps: float
    seed: int = 0
    K: int = 81
    shard_size: int = 256
    box: tuple[tuple[float, float], ...] = PAPER_INITIAL_BOX
    tf_bounds: tuple[float, float] = DEFAULT_TF_BOUNDS
    library_size: int = 4096
    params: QuadParams = field(default_factory=QuadParams)
    tolerance: Tolerance = field(default_factory=Tolerance)
    final_speed: tuple[float, float] | None = None
    """Final speed range ``(min, max)``, m/s (a single number is ``(0, max)``); None: at rest."""
    free_attitude: bool = False
    """Leave the final pitch and rate free."""

    def __post_init__(self) -> None:
        for name in ("n", "seed", "K", "shard_size", "library_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"{name} must be an integer, got {v!r}")
        if self.n < 1:
            raise ValueError(f"n must be >= 1, got {self.n}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.K < 3:
            raise ValueError(f"K must be >= 3, got {self.K}")
        if self.shard_size < 1 or self.library_size < 0:
            raise ValueError("shard_size must be >= 1 and library_size >= 0")
        eps = float(self.eps)
        if not (0.0 <= eps <= 1.0):
            raise ValueError(f"eps must lie in [0, 1], got {self.eps!r}")
        lo, hi = (float(v) for v in self.tf_bounds)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"tf_bounds must satisfy 0 < tf_min <= tf_max < inf, got {self.tf_bounds!r}")
        # Validates the box (6 finite pairs, low <= high) with the environment's own rules.
        cfg = Quad2DConfig(params=self.params, initial_box=self.box, flight_box=(1e9, 1e9))
        object.__setattr__(self, "final_speed", _check_final_speed(self.final_speed))
        if not isinstance(self.free_attitude, (bool, np.bool_)):
            raise ValueError(f"free_attitude must be True or False, got {self.free_attitude!r}")
        object.__setattr__(self, "free_attitude", bool(self.free_attitude))
        object.__setattr__(self, "eps", eps)
        object.__setattr__(self, "box", cfg.initial_box)
        object.__setattr__(self, "tf_bounds", (lo, hi))

    @property
    def library_n(self) -> int:
        """Library problems actually solved: ``library_size``, but never more than ``n``."""
        return min(self.library_size, self.n)

    @property
    def n_shards(self) -> int:
        return math.ceil(self.n / self.shard_size)

    def shard_ids(self, shard: int) -> np.ndarray:
        return np.arange(shard * self.shard_size, min((shard + 1) * self.shard_size, self.n))

    def config(self) -> Quad2DConfig:
        """The environment configuration whose simulator verifies every solution."""
        return Quad2DConfig(params=self.params, initial_box=self.box, flight_box=(1e9, 1e9))

    def to_json(self) -> dict:
        d = {
            "n": self.n, "eps": self.eps, "seed": self.seed, "K": self.K, "shard_size": self.shard_size,
            "box": [list(b) for b in self.box], "tf_bounds": list(self.tf_bounds),
            "library_size": self.library_size, "params": dataclasses.asdict(self.params),
            "tolerance": dataclasses.asdict(self.tolerance),
        }
        # Only when set: a dataset at rest keeps the spec (and content key) it had before these options.
        if self.final_speed is not None:
            d["final_speed"] = list(self.final_speed)
        if self.free_attitude:
            d["free_attitude"] = True
        return d

    @classmethod
    def from_json(cls, d: dict) -> "DatasetSpec":
        fs = d.get("final_speed")
        return cls(n=d["n"], eps=d["eps"], seed=d["seed"], K=d["K"], shard_size=d["shard_size"],
                   box=tuple(tuple(b) for b in d["box"]), tf_bounds=tuple(d["tf_bounds"]),
                   library_size=d["library_size"], params=QuadParams(**d["params"]),
                   tolerance=Tolerance(**d["tolerance"]), final_speed=None if fs is None else tuple(fs),
                   free_attitude=bool(d.get("free_attitude", False)))

    @property
    def has_final_velocity(self) -> bool:
        """Whether trajectories end at a sampled velocity (the shards then have ``vx_f``, ``vz_f``)."""
        return self.final_speed is not None

    def content_key(self) -> str:
        """A hash of the whole spec: a directory holds exactly one dataset."""
        d = self.to_json()
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _check_final_speed(value: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        arr = np.array([np.nan])
    if arr.size == 1:
        arr = np.array([0.0, arr[0]])
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or arr[0] < 0 or arr[0] > arr[1]:
        raise ValueError(f"final_speed must be MAX or (MIN, MAX) with 0 <= MIN <= MAX finite, m/s, got {value!r}")
    return float(arr[0]), float(arr[1])


def final_velocity(seed: int, traj_id: int, speed: Sequence[float], stream: int = _DATA_STREAM) -> np.ndarray:
    """The final velocity ``(vx_f, vz_f)`` of trajectory ``traj_id``, from ``(seed, id)`` alone.

    Speed uniform in ``speed = (min, max)``, direction uniform in [0, 2 pi) from +x towards +z.
    """
    rng = np.random.default_rng(np.random.SeedSequence(
        int(seed), spawn_key=(_FINAL_VELOCITY_STREAM, int(stream), int(traj_id))))
    v = rng.uniform(float(speed[0]), float(speed[1]))
    a = rng.uniform(0.0, 2 * math.pi)
    return np.array([v * math.cos(a), v * math.sin(a)])


def _final_velocities(spec: "DatasetSpec", ids: Sequence[int], stream: int = _DATA_STREAM) -> np.ndarray | None:
    if spec.final_speed is None:
        return None
    return np.stack([final_velocity(spec.seed, i, spec.final_speed, stream) for i in ids]).reshape(-1, 2)


def initial_state(seed: int, traj_id: int, box: Sequence[Sequence[float]] = PAPER_INITIAL_BOX,
                  stream: int = _DATA_STREAM) -> np.ndarray:
    """The initial state of trajectory ``traj_id``: uniform in ``box``, from ``(seed, id)`` alone."""
    b = np.asarray(box, dtype=float)
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(stream), int(traj_id))))
    return rng.uniform(b[:, 0], b[:, 1])


# ---------------------------------------------------------------------------
# Interrupts
# ---------------------------------------------------------------------------
class Interrupted(KeyboardInterrupt):
    """The run was stopped by SIGINT; the shards written so far are kept and a rerun resumes."""


_SIGINT_SEEN = False
_STOP_EVENT: Any = None
"""In a local worker: the driver's ``multiprocessing.Event``, set when the run stops."""


def _record_sigint(signum: int, frame: Any) -> None:
    global _SIGINT_SEEN
    _SIGINT_SEEN = True


@contextlib.contextmanager
def _deferred_sigint() -> Iterator[None]:
    """While solving: SIGINT only sets a flag that :func:`_check_interrupt` turns into ``KeyboardInterrupt``.

    CasADi runs Python's signal handlers from inside IPOPT and, if one raises,
    reports the solve as failed instead of propagating; the ladder would then try
    another rung and the trajectory would come out differently. A handler that
    does not raise leaves the solve untouched. Only the main thread can set one.
    """
    global _SIGINT_SEEN
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _SIGINT_SEEN = False
    previous = signal.signal(signal.SIGINT, _record_sigint)
    try:
        yield
    finally:
        # A SIGINT after the last check changed nothing: every shard was written whole.
        signal.signal(signal.SIGINT, previous)
        _SIGINT_SEEN = False


def _check_interrupt() -> None:
    """Raise ``KeyboardInterrupt`` between two solves if this run was interrupted."""
    if _SIGINT_SEEN or (_STOP_EVENT is not None and _STOP_EVENT.is_set()):
        raise KeyboardInterrupt


def _worker_init(stop_event: Any) -> None:
    """A local worker defers SIGINT (a terminal's Ctrl-C reaches the whole process group)."""
    global _STOP_EVENT
    _STOP_EVENT = stop_event
    signal.signal(signal.SIGINT, _record_sigint)


# ---------------------------------------------------------------------------
# Worker side
# ---------------------------------------------------------------------------
_LIBRARY_CACHE: dict[str, SolutionLibrary | None] = {}


def _library(key: str | None, source: Any) -> SolutionLibrary | None:
    """The library, built once per process (``source`` is a path or the saved arrays)."""
    if key is None:
        return None
    if key not in _LIBRARY_CACHE:
        _LIBRARY_CACHE.clear()
        if isinstance(source, (str, Path)):
            _LIBRARY_CACHE[key] = SolutionLibrary.load(source)
        else:
            _LIBRARY_CACHE[key] = SolutionLibrary.from_arrays(source)
    return _LIBRARY_CACHE[key]


DATA_COLUMNS = ["traj_id", "node", "t", *STATE_NAMES, *CONTROL_NAMES, "tf", "eps", "cost", "status", "rung",
                "iterations"]
FAILURE_COLUMNS = ["traj_id", *(f"{n}0" for n in STATE_NAMES), "eps", "cause", "status", "attempts", "rungs"]


FINAL_VELOCITY_COLUMNS = ["vx_f", "vz_f"]


def data_columns(spec: "DatasetSpec") -> list[str]:
    """The columns of ``spec``'s data shards: :data:`DATA_COLUMNS`, then ``vx_f, vz_f`` if it has them."""
    return DATA_COLUMNS + FINAL_VELOCITY_COLUMNS if spec.has_final_velocity else DATA_COLUMNS


def _failure_columns(spec: "DatasetSpec") -> list[str]:
    return FAILURE_COLUMNS + FINAL_VELOCITY_COLUMNS if spec.has_final_velocity else FAILURE_COLUMNS


def _empty_data(columns: list[str] = DATA_COLUMNS) -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=t) for c, t in _dtypes(columns).items()})


def _dtypes(cols: list[str]) -> dict[str, str]:
    ints = {"traj_id": "int64", "node": "int32", "iterations": "int32", "attempts": "int32"}
    strs = {"status", "rung", "cause", "rungs"}
    return {c: ints.get(c, "object" if c in strs else "float64") for c in cols}


def solve_trajectories(ids: Sequence[int], states: np.ndarray, spec: DatasetSpec,
                       library: SolutionLibrary | None = None,
                       on_solved: Callable[[int], None] | None = None,
                       final_velocities: np.ndarray | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Solve trajectories ``ids`` from ``states``; never raises for one bad problem.

    Returns ``(rows, failures)``: ``K`` rows per solved trajectory (columns
    :func:`data_columns`) and one row per failed one (:data:`FAILURE_COLUMNS`,
    plus ``vx_f, vz_f`` with a final velocity), whose ``cause`` says why:
    ``invalid_input: ...`` (non-finite or outside the box, or a non-finite final
    velocity), ``solver: <IPOPT status>``, ``verification: ...``,
    ``invalid_output`` or ``exception: ...``.

    With ``spec.final_speed`` each trajectory ends at its final velocity:
    ``final_velocities (len(ids), 2)``, by default :func:`final_velocity` of its id.

    Raises:
        ValueError: ``final_velocities`` for a spec without ``final_speed``, or of the wrong shape.
    """
    config = spec.config()
    blocks, failures = [], []
    states = np.asarray(states, dtype=float)
    columns, fail_columns = data_columns(spec), _failure_columns(spec)
    if final_velocities is not None and not spec.has_final_velocity:
        raise ValueError("final_velocities given for a dataset spec without final_speed")
    if spec.has_final_velocity:
        vfs = _final_velocities(spec, ids) if final_velocities is None else np.asarray(final_velocities, float)
        if vfs.shape != (len(ids), 2):
            raise ValueError(f"final_velocities must have shape ({len(ids)}, 2), got {vfs.shape}")
    for count, (tid, x0) in enumerate(zip(ids, states)):
        _check_interrupt()
        tid = int(tid)
        fail = None
        vf = vfs[count] if spec.has_final_velocity else None
        try:
            check_initial_state(x0, spec.box)
            if vf is not None and not np.all(np.isfinite(vf)):
                raise ValueError(f"final velocity must be finite, got {vf.tolist()}")
        except ValueError as exc:
            fail = dict(cause=f"invalid_input: {exc}", status="not_run", attempts=0, rungs="")
        if fail is None:
            try:
                r = solve_one(x0, spec.eps, spec.K, config=config, library=library,
                              tf_bounds=spec.tf_bounds, tolerance=spec.tolerance,
                              final_velocity=vf, free_attitude=spec.free_attitude)
                rungs = ",".join(a.rung for a in r.attempts)
                if not r.success:
                    fail = dict(cause=r.cause, status=r.status, attempts=len(r.attempts), rungs=rungs)
                elif not (np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u)) and np.isfinite(r.tf)):
                    fail = dict(cause="invalid_output: non-finite solution", status=r.status,
                                attempts=len(r.attempts), rungs=rungs)
                else:
                    u = np.clip(r.u, 0.0, 1.0)  # IPOPT may relax bounds by ~1e-8
                    block = {"traj_id": np.full(spec.K, tid, dtype=np.int64),
                             "node": np.arange(spec.K, dtype=np.int32), "t": r.t}
                    block.update({n: r.x[:, i] for i, n in enumerate(STATE_NAMES)})
                    block.update({n: u[:, i] for i, n in enumerate(CONTROL_NAMES)})
                    block.update(tf=np.full(spec.K, r.tf), eps=np.full(spec.K, spec.eps),
                                 cost=np.full(spec.K, r.cost), status=[r.status] * spec.K,
                                 rung=[r.rung] * spec.K, iterations=np.full(spec.K, r.iterations, np.int32))
                    if vf is not None:
                        block.update(vx_f=np.full(spec.K, vf[0]), vz_f=np.full(spec.K, vf[1]))
                    blocks.append(pd.DataFrame(block))
            except Exception as exc:  # one broken problem must never end the run
                fail = dict(cause=f"exception: {type(exc).__name__}: {exc}", status="exception",
                            attempts=0, rungs="")
        if fail is not None:
            row = {"traj_id": tid, **{f"{n}0": float(v) for n, v in zip(STATE_NAMES, np.ravel(x0)[:6])},
                   "eps": spec.eps, **fail}
            if vf is not None:
                row.update(vx_f=float(vf[0]), vz_f=float(vf[1]))
            failures.append(row)
        if on_solved is not None:
            on_solved(count)
    rows = pd.concat(blocks, ignore_index=True) if blocks else _empty_data(columns)
    fails = pd.DataFrame(failures, columns=fail_columns).astype(_dtypes(fail_columns))
    return rows[columns].astype(_dtypes(columns)), fails


def _crash_hook() -> Callable[[int], None] | None:
    marker = os.environ.get(CRASH_ENV)
    if not marker or os.path.exists(marker):
        return None

    def hook(count: int) -> None:
        if count >= 1 and not os.path.exists(marker):
            Path(marker).write_text(str(os.getpid()))
            os._exit(137)  # as if the worker was killed

    return hook


def _run_shard(spec_json: dict, shard: int, lib_key: str | None, lib_source: Any) -> tuple:
    spec = DatasetSpec.from_json(spec_json)
    ids = spec.shard_ids(shard)
    states = np.stack([initial_state(spec.seed, i, spec.box) for i in ids])
    start = time.perf_counter()
    rows, fails = solve_trajectories(ids, states, spec, _library(lib_key, lib_source), on_solved=_crash_hook())
    return "shard", shard, rows, fails, len(ids), time.perf_counter() - start


def _run_library_block(spec_json: dict, ids: list[int], lib_key: str | None, lib_source: Any) -> tuple:
    spec = DatasetSpec.from_json(spec_json)
    library = _library(lib_key, lib_source)
    config = spec.config()
    out = []
    for j in ids:
        _check_interrupt()
        x0 = initial_state(spec.seed, j, spec.box, stream=_LIBRARY_STREAM)
        vf = None if spec.final_speed is None else final_velocity(spec.seed, j, spec.final_speed, _LIBRARY_STREAM)
        try:
            r = solve_one(x0, spec.eps, spec.K, config=config, library=library, tf_bounds=spec.tf_bounds,
                          tolerance=spec.tolerance, final_velocity=vf, free_attitude=spec.free_attitude)
        except Exception:
            continue
        if r.success:
            out.append((j, Trajectory.from_solution(r.solution)))
    return "library", ids, out, None, len(ids), 0.0


# ---------------------------------------------------------------------------
# Executors: in-process, local process pool, Ray
# ---------------------------------------------------------------------------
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
            self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                             initargs=(self._stop,))
        elif backend == "ray":
            import ray

            if not ray.is_initialized():
                if ray_address:
                    ray.init(address=ray_address, log_to_driver=False)
                else:
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
                    self._ray_started = True
            self._ray = ray
            self._remote = {}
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
            pending = {self._pool.submit(fn, *a) for a in args}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield fut.result()
        else:
            for a in args:
                yield fn(*a)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
        if self._ray_started:
            self._ray.shutdown()


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------
def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _write_parquet(path: Path, df: pd.DataFrame) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    _atomic_write(path, lambda p: pq.write_table(table, p))


def _shard_paths(out: Path, shard: int) -> tuple[Path, Path]:
    d = out / "shards"
    return d / f"shard-{shard:05d}.parquet", d / f"failures-{shard:05d}.parquet"


def _package_version() -> str:
    try:
        from importlib.metadata import version

        return version("quad2d")
    except Exception:
        import quad2d_env

        return getattr(quad2d_env, "__version__", "unknown")


def load_manifest(out: str | Path) -> dict:
    return json.loads((Path(out) / "manifest.json").read_text())


def _write_manifest(out: Path, manifest: dict) -> None:
    text = json.dumps(manifest, indent=2, sort_keys=True)
    _atomic_write(out / "manifest.json", lambda p: p.write_text(text))


# ---------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------
def _library_stages(size: int) -> list[tuple[int, int]]:
    bounds = [s for s in LIBRARY_STAGES if s < size] + [size] if size > 0 else []
    return [(a, b) for a, b in zip([0] + bounds[:-1], bounds)]


def _build_library(out: Path, spec: DatasetSpec, ex: _Executor, log: Callable[[str], None]) -> tuple[str | None, Any]:
    """Build (or load) ``library.npz``; returns the cache key and a source for workers.

    Workers get the library as a path (local backend: every process loads it once)
    or as arrays in the object store (Ray: the machines may not share a disk).
    """
    if spec.library_n == 0:
        return None, None
    path = out / "library.npz"
    key = f"{spec.content_key()}-{spec.library_n}"

    def source(library: SolutionLibrary, file: Path) -> Any:
        if ex.backend == "ray":
            return ex.put(library.to_arrays())
        if not file.exists():
            library.save(file)
        return str(file)

    if not path.exists():
        trajs: dict[int, Trajectory] = {}
        lib_key, lib_src = None, None
        for a, b in _library_stages(spec.library_n):
            t0 = time.perf_counter()
            ids = list(range(a, b))
            chunk = max(1, math.ceil(len(ids) / (4 * ex.workers)))
            blocks = [ids[i:i + chunk] for i in range(0, len(ids), chunk)]
            for _, _, solved, *_ in ex.map_unordered(
                    _run_library_block, [(spec.to_json(), blk, lib_key, lib_src) for blk in blocks]):
                trajs.update(solved)
            if not trajs:
                raise RuntimeError("no library problem converged; check the box and tf bounds")
            library = SolutionLibrary([trajs[j] for j in sorted(trajs)], spec.eps)  # by id: deterministic
            lib_key = f"{key}-stage{b}"
            stage_file = out / f".library-stage{b}.npz"
            lib_src = source(library, stage_file)
            log(f"library: {len(trajs)}/{b} solved in {time.perf_counter() - t0:.1f} s")
        library.save(path)
        for f in out.glob(".library-stage*.npz"):
            f.unlink()
    return key, source(SolutionLibrary.load(path), path)


def check_out(out: str | Path, spec: DatasetSpec) -> None:
    """``ValueError`` unless ``out`` is a new directory or holds (part of) the dataset ``spec``."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} is a file, not a dataset directory")
    if (out / "manifest.json").is_file():
        old = load_manifest(out)
        if old.get("content_key") != spec.content_key():
            raise ValueError(f"{out} holds a different dataset ({old.get('spec')}); choose another --out")


def generate(spec: DatasetSpec, out: str | Path, workers: int | None = None, backend: str = "local",
             ray_address: str | None = None, progress: bool = True, log: Callable[[str], None] | None = None
             ) -> dict:
    """Generate (or resume) the dataset ``spec`` into ``out``; returns the final manifest.

    Raises:
        ValueError: ``out`` holds a dataset with a different content (eps, seed, K, box, ...).
        Interrupted: SIGINT stopped the run; the manifest says ``complete: false`` and a rerun resumes.
    """
    out = Path(out)
    check_out(out, spec)
    (out / "shards").mkdir(parents=True, exist_ok=True)
    log = log or (lambda msg: print(msg, file=sys.stderr))
    workers = int(workers or os.cpu_count() or 1)
    for stale in (out / "shards").glob(".*.tmp"):
        stale.unlink()
    manifest = {
        "format": FORMAT, "package_version": _package_version(), "spec": spec.to_json(),
        "content_key": spec.content_key(), "eps": spec.eps, "seed": spec.seed, "K": spec.K,
        "config": {"params": dataclasses.asdict(spec.params), "initial_box": [list(b) for b in spec.box],
                   "substeps": spec.config().substeps},
        "verification": {"simulator": "quad2d_env.simulator.Simulator", "max_control_period_s": spec.config().dt,
                         "tolerance": dataclasses.asdict(spec.tolerance.resolve(spec.config()))},
        "solver": {"name": "ipopt", "cold_options": COLD_OPTIONS, "warm_options": WARM_OPTIONS,
                   "transcription": "Hermite-Simpson (compressed), piecewise-linear controls"},
        "complete": False,
    }
    if spec.has_final_velocity or spec.free_attitude:
        manifest["final_state"] = {
            "speed_range_m_s": None if spec.final_speed is None else list(spec.final_speed),
            "direction": "uniform in [0, 2 pi) from +x towards +z" if spec.final_speed is not None else None,
            "free_attitude": spec.free_attitude,
            "columns": FINAL_VELOCITY_COLUMNS if spec.has_final_velocity else []}
    _write_manifest(out, manifest)
    # Single-threaded BLAS in every worker: one solve per core (inherited by spawned processes).
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    ex = _Executor(backend, workers, ray_address)
    started = time.perf_counter()
    try:
        with _deferred_sigint() if ex.in_process else contextlib.nullcontext():
            library_s, solve_s, solved_in_run = _solve_all(out, spec, ex, log, progress, started)
    except KeyboardInterrupt:
        ex.stop()
        manifest["counts"] = _count(out, spec)
        _write_manifest(out, manifest)  # complete: false, with what is on disk
        c = manifest["counts"]
        raise Interrupted(f"interrupted: {c['shards_done']} of {c['n_shards']} shards are written in {out}; "
                          "run the same command again to resume") from None
    finally:
        ex.close()
    manifest["counts"] = _count(out, spec)
    if (out / "library.npz").exists():
        with np.load(out / "library.npz") as z:
            manifest["library"] = {"problems": spec.library_n, "solved": int(len(z["tf"])),
                                   "stages": [b for _, b in _library_stages(spec.library_n)]}
    manifest["complete"] = manifest["counts"]["shards_done"] == spec.n_shards
    manifest["last_run"] = {"backend": backend, "workers": workers, "wall_s": time.perf_counter() - started,
                            "library_s": library_s, "solve_s": solve_s, "trajectories": solved_in_run,
                            "solves_per_s": solved_in_run / solve_s if solve_s > 0 else None,
                            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    _write_manifest(out, manifest)
    return manifest


def _solve_all(out: Path, spec: DatasetSpec, ex: _Executor, log: Callable[[str], None], progress: bool,
               started: float) -> tuple:
    """The library, then every missing shard; returns (library seconds, shard seconds, trajectories solved)."""
    from tqdm import tqdm

    lib_key, lib_src = _build_library(out, spec, ex, log)
    library_s = time.perf_counter() - started
    _discard_unreadable_shards(out, spec, log)
    todo = [s for s in range(spec.n_shards) if not _shard_paths(out, s)[0].exists()]
    done_before = spec.n - sum(len(spec.shard_ids(s)) for s in todo)
    bar = tqdm(total=spec.n, initial=done_before, unit="traj", disable=not progress, dynamic_ncols=True,
               desc=f"eps={spec.eps:g}")
    t0, solved_now, ok_now = time.perf_counter(), 0, 0
    for _, shard, rows, fails, n_ids, _secs in ex.map_unordered(
            _run_shard, [(spec.to_json(), s, lib_key, lib_src) for s in todo]):
        data_path, fail_path = _shard_paths(out, shard)
        _write_parquet(fail_path, fails)  # failures first: the data file marks the shard done
        _write_parquet(data_path, rows)
        solved_now += n_ids
        ok_now += n_ids - len(fails)
        rate = solved_now / max(time.perf_counter() - t0, 1e-9)
        bar.set_postfix({"solves/s": f"{rate:.1f}", "converged": f"{100 * ok_now / solved_now:.2f}%"})
        bar.update(n_ids)
    bar.close()
    return library_s, time.perf_counter() - t0, solved_now


def _unreadable(path: Path) -> str | None:
    """Why the Parquet file at ``path`` cannot be read (truncated, not Parquet), or None."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        pq.ParquetFile(path).metadata  # footer and schema: what a cut-off write loses
    except (pa.ArrowException, OSError) as err:
        return f"{type(err).__name__}: {err}"
    return None


def _discard_unreadable_shards(out: Path, spec: DatasetSpec, log: Callable[[str], None]) -> None:
    """Move every shard whose data or failure file is unreadable aside, so the run redoes it.

    Shards are written atomically, so an unreadable one was damaged after the fact (a cut
    copy, a full disk). Its pair is renamed ``*.unreadable`` rather than deleted, and the
    log names it.
    """
    for shard in range(spec.n_shards):
        data_path, fail_path = _shard_paths(out, shard)
        if not data_path.exists():
            continue
        bad = [(p, why) for p in (data_path, fail_path) if p.exists() and (why := _unreadable(p))]
        if not fail_path.exists():
            bad.append((fail_path, "missing"))
        if not bad:
            continue
        for p, why in bad:
            log(f"shard {shard}: {p} is unreadable ({why}); the shard is solved again")
        for p in (data_path, fail_path):
            if p.exists():
                os.replace(p, p.with_name(p.name + ".unreadable"))


def _count(out: Path, spec: DatasetSpec) -> dict:
    import pyarrow.parquet as pq

    rows, shards = 0, 0
    for s in range(spec.n_shards):
        data_path, _ = _shard_paths(out, s)
        if data_path.exists():
            shards += 1
            try:
                rows += pq.ParquetFile(data_path).metadata.num_rows
            except Exception as err:
                raise ValueError(f"shard file {data_path} is unreadable ({type(err).__name__}: {err}); "
                                 "rerun the dataset command to solve it again") from None
    fails = load_failures(out)
    by_cause = fails["cause"].map(_cause_kind).value_counts().to_dict() if len(fails) else {}
    done = sum(len(spec.shard_ids(s)) for s in range(spec.n_shards) if _shard_paths(out, s)[0].exists())
    return {"shards_done": shards, "n_shards": spec.n_shards, "trajectories_done": done,
            "trajectories_solved": rows // spec.K, "trajectories_failed": len(fails), "rows": rows,
            "convergence": (rows // spec.K) / done if done else None,
            "failures_by_cause": {str(k): int(v) for k, v in by_cause.items()}}


def dataset_status(out: str | Path) -> tuple[dict, dict, list[str]]:
    """(manifest, counts of what is on disk, problems) of the dataset at ``out``.

    ``problems`` is empty for a finished dataset whose shards all exist and agree with the
    manifest's counts; otherwise it says what is wrong (a stopped run, missing shards,
    counts that differ), so that a consumer can refuse to train on it.
    """
    out = Path(out)
    manifest = load_manifest(out)
    counts = _count(out, DatasetSpec.from_json(manifest["spec"]))
    problems = []
    if not manifest.get("complete"):
        problems.append("its manifest says complete: false (the run that writes it was stopped or is running)")
    if counts["shards_done"] < counts["n_shards"]:
        problems.append(f"{counts['n_shards'] - counts['shards_done']} of its {counts['n_shards']} shards are missing")
    recorded = manifest.get("counts") or {}
    differ = [k for k in ("rows", "trajectories_done", "trajectories_failed") if recorded.get(k) != counts[k]]
    if manifest.get("complete") and differ:
        problems.append("its shards disagree with the manifest's counts: "
                        + ", ".join(f"{k} {counts[k]} on disk, {recorded.get(k)} recorded" for k in differ))
    return manifest, counts, problems


def _cause_kind(cause: str) -> str:
    """``solver: Infeasible_Problem_Detected`` stays; verification details are dropped."""
    return cause if cause.startswith("solver:") else cause.split(":")[0]


# ---------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------
def _read(out: Path, pattern: str, empty: Callable[[], pd.DataFrame], columns: list[str] | None = None
          ) -> pd.DataFrame:
    files = sorted((Path(out) / "shards").glob(pattern))
    if not files:
        return empty() if columns is None else empty()[columns]
    frames = []
    for f in files:
        if why := _unreadable(f):
            raise ValueError(f"shard file {f} is unreadable ({why}); "
                             "rerun the dataset command on this folder to solve it again")
        frames.append(pd.read_parquet(f, columns=columns))
    return pd.concat(frames, ignore_index=True)


def load_dataset(out: str | Path, split: str | None = None, seed: int = 0,
                 columns: Sequence[str] | None = None) -> pd.DataFrame:
    """All state-control rows (sorted by trajectory and node), or one split of them.

    ``columns`` limits what is read (``traj_id`` and ``node`` are always included),
    e.g. ``columns=STATE_NAMES + CONTROL_NAMES`` for training.
    """
    cols = None if columns is None else list(dict.fromkeys(["traj_id", "node", *columns]))
    df = _read(Path(out), "shard-*.parquet", _empty_data, cols).sort_values(["traj_id", "node"], ignore_index=True)
    if split is None:
        return df
    ids = split_ids(df["traj_id"].unique(), seed=seed)
    if split not in ids:
        raise ValueError(f"split must be one of {sorted(ids)}, got {split!r}")
    return df[df["traj_id"].isin(ids[split])].reset_index(drop=True)


def load_failures(out: str | Path) -> pd.DataFrame:
    empty = lambda: pd.DataFrame({c: pd.Series(dtype=t) for c, t in _dtypes(FAILURE_COLUMNS).items()})  # noqa: E731
    return _read(Path(out), "failures-*.parquet", empty).sort_values("traj_id", ignore_index=True)


def split_ids(traj_ids: Iterable[int], seed: int = 0, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
              ) -> dict[str, np.ndarray]:
    """The paper's 80/10/10 split by trajectory: a seeded permutation of the sorted ids.

    Deterministic: the same ids and seed give the same split, whatever their order.
    """
    ids = np.unique(np.asarray(list(traj_ids), dtype=np.int64))
    if len(fractions) != 3 or min(fractions) < 0 or abs(sum(fractions) - 1) > 1e-9:
        raise ValueError(f"fractions must be three non-negative numbers summing to 1, got {fractions!r}")
    perm = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(2,))).permutation(len(ids))
    n_train = int(round(fractions[0] * len(ids)))
    n_val = int(round(fractions[1] * len(ids)))
    parts = np.split(ids[perm], [n_train, n_train + n_val])
    return {name: np.sort(p) for name, p in zip(("train", "val", "test"), parts)}


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------
def _parse_box(text: str | None) -> tuple:
    if text is None:
        return PAPER_INITIAL_BOX
    values = json.loads(text)
    return tuple(tuple(float(v) for v in pair) for pair in values)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m expert.dataset", description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, required=True, help="number of trajectories")
    p.add_argument("--eps", type=float, required=True, help="power weight of the cost, in [0, 1]")
    p.add_argument("--out", required=True, help="output directory (resumed if it exists)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--K", type=int, default=81, help="Hermite-Simpson nodes (the paper: 81)")
    p.add_argument("--shard-size", type=int, default=256)
    p.add_argument("--library-size", type=int, default=4096,
                   help="warm-start library problems, capped at --n (0: none)")
    p.add_argument("--box", default=None,
                   help='initial-state box as JSON, 6 [low, high] pairs (default: the paper\'s)')
    p.add_argument("--tf-bounds", type=float, nargs=2, default=DEFAULT_TF_BOUNDS, metavar=("MIN", "MAX"))
    p.add_argument("--final-speed", type=float, nargs="+", default=None, metavar="SPEED",
                   help="end at a velocity of speed uniform in [0, MAX] (or [MIN, MAX]), direction uniform, "
                        "m/s (default: at rest)")
    p.add_argument("--free-attitude", action="store_true", help="leave the final pitch and pitch rate free")
    p.add_argument("--workers", type=int, default=None, help="parallel workers (default: all cores)")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--ray-address", default=None, help="existing Ray cluster (default: start a local one)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    try:
        box = _parse_box(a.box)
    except (ValueError, TypeError, json.JSONDecodeError) as exc:
        p.error(f"--box must be JSON of 6 [low, high] pairs, e.g. '[[-1, 1], ...]': {exc}")
    try:
        spec = DatasetSpec(n=a.n, eps=a.eps, seed=a.seed, K=a.K, shard_size=a.shard_size,
                           box=box, tf_bounds=tuple(a.tf_bounds), library_size=a.library_size,
                           final_speed=None if a.final_speed is None else tuple(a.final_speed),
                           free_attitude=a.free_attitude)
    except (ValueError, TypeError) as exc:
        p.error(str(exc))
    if a.workers is not None and a.workers < 1:
        p.error(f"--workers must be >= 1, got {a.workers}")
    try:  # before any work: the command's own errors name the option
        check_out(a.out, spec)
    except (ValueError, json.JSONDecodeError) as exc:
        p.error(f"--out: {exc}")
    try:
        manifest = generate(spec, a.out, workers=a.workers, backend=a.backend, ray_address=a.ray_address,
                            progress=not a.no_progress)
    except Interrupted as exc:
        print(f"{p.prog}: {exc}", file=sys.stderr)
        return 130  # the shell's status for a SIGINT
    print(json.dumps(manifest["counts"], indent=2))
    return 0 if manifest["complete"] else 1


if __name__ == "__main__":
    sys.exit(main())
