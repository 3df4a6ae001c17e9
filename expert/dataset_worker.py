"""The worker side of a dataset run: solving a shard's trajectories or a block of library problems.

These functions run wherever the executor puts them (this process, a spawned local
worker, a Ray worker); they take the spec as JSON and return plain results, and the
driver writes the files.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quad2d_env.config import Quad2DConfig
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES

from .dataset_interrupt import _check_interrupt
from .dataset_spec import (
    _DATA_STREAM,
    _LIBRARY_STREAM,
    DatasetSpec,
    _dtypes,
    _empty_data,
    _failure_columns,
    _final_velocities,
    data_columns,
    final_velocity,
    initial_state,
)
from .pd_rollouts import prefetch_pd_rollouts
from .quadrotor_ocp import check_initial_state, get_ocp, solve_one
from .warmstart import SolutionLibrary, Trajectory

__all__ = ["solve_trajectories"]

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


def _checked_final_velocities(
    spec: DatasetSpec, ids: Sequence[int] | np.ndarray, final_velocities: np.ndarray | None
) -> np.ndarray | None:
    """The final velocities ``(len(ids), 2)`` the trajectories end at, or None for a dataset at rest."""
    if final_velocities is not None and not spec.has_final_velocity:
        raise ValueError("final_velocities given for a dataset spec without final_speed")
    if not spec.has_final_velocity:
        return None
    vfs = np.asarray(_final_velocities(spec, ids) if final_velocities is None else final_velocities, float)
    if vfs.shape != (len(ids), 2):
        raise ValueError(f"final_velocities must have shape ({len(ids)}, 2), got {vfs.shape}")
    return vfs


def _solution_block(r: Any, tid: int, vf: np.ndarray | None, spec: DatasetSpec) -> pd.DataFrame:
    """The ``K`` data rows of trajectory ``tid``'s accepted solution ``r``."""
    u = np.clip(r.u, 0.0, 1.0)  # IPOPT may relax bounds by ~1e-8
    block = {"traj_id": np.full(spec.K, tid, dtype=np.int64), "node": np.arange(spec.K, dtype=np.int32), "t": r.t}
    block.update({n: r.x[:, i] for i, n in enumerate(STATE_NAMES)})
    block.update({n: u[:, i] for i, n in enumerate(CONTROL_NAMES)})
    block.update(
        tf=np.full(spec.K, r.tf),
        eps=np.full(spec.K, spec.eps),
        cost=np.full(spec.K, r.cost),
        status=[r.status] * spec.K,
        rung=[r.rung] * spec.K,
        iterations=np.full(spec.K, r.iterations, np.int32),
    )
    if vf is not None:
        block.update(vx_f=np.full(spec.K, vf[0]), vz_f=np.full(spec.K, vf[1]))
    failed = sum(not t.verified for t in r.starts_tried)
    block.update(
        start=[r.start] * spec.K,
        cost_spread=np.full(spec.K, r.cost_spread),
        starts_run=np.full(spec.K, len(r.starts_tried), np.int32),
        starts_failed=np.full(spec.K, failed, np.int32),
    )
    return pd.DataFrame(block)


def _solve(
    x0: np.ndarray, vf: np.ndarray | None, spec: DatasetSpec, config: Quad2DConfig, library: SolutionLibrary | None
) -> Any:
    """:func:`solve_one` of ``x0`` with the spec's eps, nodes, time bounds, tolerance and final state."""
    return solve_one(
        x0,
        spec.eps,
        spec.K,
        config=config,
        library=library,
        tf_bounds=spec.tf_bounds,
        tolerance=spec.tolerance,
        final_velocity=vf,
        free_attitude=spec.free_attitude,
        starts=spec.starts,
        agree=spec.agree,
        min_starts=spec.min_starts,
    )


def _solve_one_trajectory(
    tid: int,
    x0: np.ndarray,
    vf: np.ndarray | None,
    spec: DatasetSpec,
    config: Quad2DConfig,
    library: SolutionLibrary | None,
) -> tuple[pd.DataFrame | None, dict | None]:
    """``(data rows, None)`` for an accepted solution, else ``(None, the failure's cause fields)``."""
    try:
        check_initial_state(x0, spec.box)
        if vf is not None and not np.all(np.isfinite(vf)):
            raise ValueError(f"final velocity must be finite, got {vf.tolist()}")
    except ValueError as exc:
        return None, dict(cause=f"invalid_input: {exc}", status="not_run", attempts=0, rungs="")
    try:
        r = _solve(x0, vf, spec, config, library)
        rungs = ",".join(f"{a.start}:{a.rung}" if a.start else a.rung for a in r.attempts)
        if not r.success:
            return None, dict(cause=r.cause, status=r.status, attempts=len(r.attempts), rungs=rungs)
        if not (np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u)) and np.isfinite(r.tf)):
            return None, dict(
                cause="invalid_output: non-finite solution", status=r.status, attempts=len(r.attempts), rungs=rungs
            )
        return _solution_block(r, tid, vf, spec), None
    except Exception as exc:  # one broken problem must never end the run
        return None, dict(cause=f"exception: {type(exc).__name__}: {exc}", status="exception", attempts=0, rungs="")


def solve_trajectories(
    ids: Sequence[int] | np.ndarray,
    states: np.ndarray,
    spec: DatasetSpec,
    library: SolutionLibrary | None = None,
    on_solved: Callable[[int], None] | None = None,
    final_velocities: np.ndarray | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Solve trajectories ``ids`` from ``states``; never raises for one bad problem.

    Returns ``(rows, failures)``: ``K`` rows per solved trajectory (columns
    :func:`data_columns`) and one row per failed one (:data:`FAILURE_COLUMNS`,
    plus ``vx_f, vz_f`` with a final velocity), whose ``cause`` says why:
    ``invalid_input: ...`` (non-finite or outside the box, or a non-finite final
    velocity), ``solver: <IPOPT status>``, ``verification: ...``,
    ``invalid_output`` or ``exception: ...``. ``on_solved(count)`` is called after
    the ``count``-th trajectory (from 0), solved or failed.

    With ``spec.final_speed`` each trajectory ends at its final velocity:
    ``final_velocities (len(ids), 2)``, by default :func:`final_velocity` of its id.

    Raises:
        ValueError: ``final_velocities`` for a spec without ``final_speed``, or of the wrong shape.
    """
    config = spec.config()
    blocks, failures = [], []
    states = np.asarray(states, dtype=float)
    columns, fail_columns = data_columns(spec), _failure_columns(spec)
    vfs = _checked_final_velocities(spec, ids, final_velocities)
    for count, (tid, x0) in enumerate(zip(ids, states)):
        _check_interrupt()
        tid = int(tid)
        vf = vfs[count] if vfs is not None else None
        block, fail = _solve_one_trajectory(tid, x0, vf, spec, config, library)
        if block is not None:
            blocks.append(block)
        if fail is not None:
            row = {
                "traj_id": tid,
                **{f"{n}0": float(v) for n, v in zip(STATE_NAMES, np.ravel(x0)[:6])},
                "eps": spec.eps,
                **fail,
            }
            if vf is not None:
                row.update(vx_f=float(vf[0]), vz_f=float(vf[1]))
            failures.append(row)
        if on_solved is not None:
            on_solved(count)
    rows = pd.concat(blocks, ignore_index=True) if blocks else _empty_data(columns)
    fails = pd.DataFrame(failures, columns=fail_columns).astype(_dtypes(fail_columns))
    return rows[columns].astype(_dtypes(columns)), fails


_ROLLOUT_GROUP = 64
"""PD flights are computed for fixed groups of 64 consecutive ids, whoever solves them: the batched
simulator's last bit depends on the batch (a batch of one, or a drone past the last multiple of the
vector width, takes the scalar path), so a trajectory's cold start must not depend on how the ids
were split among workers; within batches of whole groups it does not (checked)."""


def _prefetch_cold_guesses(spec: DatasetSpec, ids: Sequence[int] | np.ndarray, stream: int) -> None:
    """Fly the PD controller for the groups of ``ids`` in one batch, for their cold starts (:mod:`expert.pd_rollouts`)."""
    if "cold" not in spec.starts or len(ids) == 0:
        return
    groups = sorted({int(i) // _ROLLOUT_GROUP for i in ids})
    every = [j for g in groups for j in range(g * _ROLLOUT_GROUP, (g + 1) * _ROLLOUT_GROUP)]
    states = np.stack([initial_state(spec.seed, j, spec.box, stream=stream) for j in every])
    prefetch_pd_rollouts(get_ocp(spec.params, spec.K), states)


def _run_shard(spec_json: dict, shard: int, lib_key: str | None, lib_source: Any) -> tuple:
    """Solve shard ``shard``: ``("shard", shard, rows, failures, trajectories, seconds)``."""
    spec = DatasetSpec.from_json(spec_json)
    ids = spec.shard_ids(shard)
    states = np.stack([initial_state(spec.seed, i, spec.box) for i in ids])
    start = time.perf_counter()
    _prefetch_cold_guesses(spec, ids, _DATA_STREAM)
    rows, fails = solve_trajectories(ids, states, spec, _library(lib_key, lib_source))
    return "shard", shard, rows, fails, len(ids), time.perf_counter() - start


def _run_library_block(spec_json: dict, ids: list[int], lib_key: str | None, lib_source: Any) -> tuple:
    """Solve library problems ``ids`` (their own stream): ``("library", ids, [(id, trajectory)], None, n, 0.0)``.

    A problem that fails or raises is left out: the library holds converged solutions only.
    """
    spec = DatasetSpec.from_json(spec_json)
    library = _library(lib_key, lib_source)
    config = spec.config()
    out = []
    _prefetch_cold_guesses(spec, ids, _LIBRARY_STREAM)
    for j in ids:
        _check_interrupt()
        x0 = initial_state(spec.seed, j, spec.box, stream=_LIBRARY_STREAM)
        vf = None if spec.final_speed is None else final_velocity(spec.seed, j, spec.final_speed, _LIBRARY_STREAM)
        try:
            r = _solve(x0, vf, spec, config, library)
        except Exception:
            continue
        if r.success and r.solution is not None:
            out.append((j, Trajectory.from_solution(r.solution)))
    return "library", ids, out, None, len(ids), 0.0
