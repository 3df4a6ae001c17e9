"""Reference trajectories and optimal final times from the policies' own teachers.

* DiffG&C's reference is its minimum-snap polynomial from the same start.
* A G&CNet's reference is the expert's optimal trajectory from the same start
  under the cost it was trained on (its eps), as in the paper's tracking error.
* The optimality gap of a policy with an eps compares against the expert's t_f.

Expert solves go through :mod:`evaluate.expert_cache` (in :func:`evaluate.workspace.cache_dir`:
``$QUAD2D_CACHE``, else ``outputs/cache`` in the checkout), one file per start keyed on the start,
eps and everything the expert reads, so reruns of the leaderboard do not solve again; the
leaderboard's box starts are shipped solved (``evaluate/reference_times/expert_tf_*.csv``).
"""

from __future__ import annotations

import argparse
import functools
import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from expert.executor import add_backend_arguments
from policies.diffgc import DiffGC, plan_min_snap
from quad2d_env.config import Quad2DConfig

from .expert_cache import SHIPPED_FOLDER, ExpertTable, item_key, lookup, shipped_names, write_shipped
from .suites import box_starts
from .workspace import cache_dir, require_repository

__all__ = [
    "reference_trajectory",
    "optimal_tf_for_box",
    "expert_tf",
    "relative_start",
    "start_keys",
    "reference_solve",
    "reference_library",
    "write_shipped_box_times",
]


def relative_start(start: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The state ``start`` relative to ``target`` (x, z shifted): what the expert and the policies see."""
    rel = np.array(start, dtype=float)
    rel[:2] -= target
    return rel


def reference_trajectory(name: str, policy, start: np.ndarray, target: np.ndarray):
    """(t_ref, positions_ref) of ``policy`` from ``start`` to ``target``, or None if it has no reference."""
    target = np.asarray(target, dtype=float)
    if isinstance(policy, DiffGC):
        plan = plan_min_snap(relative_start(start, target), policy.config)
        t = np.linspace(0.0, plan.tf, 400)
        return t, plan.position(t) + target
    eps = getattr(policy, "eps", None)
    if eps is None:
        return None
    # The expert flies the paper's drone: a policy's own config, where it has one, is a network's, not a drone's.
    result = reference_solve(relative_start(start, target), float(eps), Quad2DConfig(), cache_dir())
    if not result.success:
        return None
    return result.t, result.x[:, :2] + target


def _optimal_arrival(result, config: Quad2DConfig) -> float:
    """First time the optimal trajectory enters the arrival region (nodes and midpoints)."""
    from .metrics import arrival_time

    t = np.empty(2 * len(result.t) - 1)
    x = np.empty((len(t), 6))
    t[0::2], t[1::2] = result.t, result.t_mid
    x[0::2], x[1::2] = result.x, result.x_mid
    return arrival_time(t, x, (0.0, 0.0), config.arrival_radius, config.arrival_speed)


BOX_TABLE_PREFIX = "expert_tf_"
"""Shipped :func:`expert_tf` tables in ``evaluate/reference_times`` (:mod:`evaluate.expert_cache`): the
leaderboard's box starts (seed 0), both eps, written by ``python -m evaluate.references --write-shipped``."""


REFERENCE_STARTS = ("nearest", "mirror", "neighbour2", "neighbour3", "cold")
"""The starts of every reference solve (:mod:`expert.multistart`), all tried (no early stop): the best we can find."""
REFERENCE_LIBRARY_SIZE = 256
"""Box problems, solved cold, in the warm-start library of the reference solves."""
REFERENCE_LIBRARY_SEED = 90_001
"""The seed of the library's box starts: none of the suites' or the choice's seeds."""
_libraries: dict[str, Any] = {}
"""Reference libraries built or loaded in this process, by key."""


def _library_key(eps: float, config: Quad2DConfig) -> str:
    settings = {"eps": float(eps), "K": 81, "size": REFERENCE_LIBRARY_SIZE, "seed": REFERENCE_LIBRARY_SEED}
    return item_key("reference_library", config, settings, {})


def reference_library(eps: float, config: Quad2DConfig = Quad2DConfig(), cache: Path | None = None):
    """The warm-start library of the reference solves: :data:`REFERENCE_LIBRARY_SIZE` box starts of
    :data:`REFERENCE_LIBRARY_SEED`, solved cold (deterministic), kept in this process and, with ``cache``,
    in ``cache/reference_library/<key>.npz`` (keyed as the expert's answers, :mod:`evaluate.expert_cache`)."""
    from tqdm.auto import tqdm

    from expert.quadrotor_ocp import solve_one
    from expert.warmstart import SolutionLibrary, Trajectory

    key = _library_key(eps, config)
    if key in _libraries:
        return _libraries[key]
    path = None if cache is None else Path(cache) / "reference_library" / f"{key}.npz"
    library = None
    if path is not None and path.is_file():
        try:
            library = SolutionLibrary.load(path)
        except (OSError, ValueError, KeyError) as exc:
            warnings.warn(f"the reference library {path} cannot be read ({exc}): building it again", stacklevel=2)
    if library is None:
        trajectories = []
        starts = box_starts(config, REFERENCE_LIBRARY_SIZE, REFERENCE_LIBRARY_SEED)
        for x0 in tqdm(starts, desc=f"reference library (eps={eps:g})", unit="solve", leave=False):
            r = solve_one(x0, eps, config=config, starts="cold")
            if r.success and r.solution is not None:
                trajectories.append(Trajectory.from_solution(r.solution))
        library = SolutionLibrary(trajectories, eps)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            library.save(path)
    _libraries[key] = library
    return library


def reference_solve(x0: np.ndarray, eps: float, config: Quad2DConfig = Quad2DConfig(), cache: Path | None = None):
    """The expert's best optimum from relative state ``x0``: every start of :data:`REFERENCE_STARTS` from the
    :func:`reference_library`, the cheapest verified solution (an :class:`~expert.quadrotor_ocp.ExpertResult`)."""
    from expert.quadrotor_ocp import solve_one

    library = reference_library(eps, config, cache)
    return solve_one(x0, eps, config=config, library=library, starts=REFERENCE_STARTS, agree=None)


def _solve_rows(
    starts: Sequence[np.ndarray], eps: float, config: Quad2DConfig, cache: Path | None = None
) -> list[dict]:
    rows = []
    for x0 in starts:
        r = reference_solve(x0, eps, config, cache)
        rows.append(
            {"tf": r.tf if r.success else np.nan, "arrival": _optimal_arrival(r, config) if r.success else np.nan}
        )
    return rows


def _install_library(key: str, library: Any) -> None:
    """In a worker process: the reference library built (or loaded) by the parent, under its key."""
    _libraries[key] = library


def _box_table(eps: float, config: Quad2DConfig, cache: Path | None) -> ExpertTable:
    return ExpertTable(
        kind="expert_tf",
        columns=("tf", "arrival"),
        solve=functools.partial(_solve_rows, eps=eps, config=config, cache=cache),
        prepare=functools.partial(reference_library, eps, config, cache),
        install=functools.partial(_install_library, _library_key(eps, config)),
        numbers=("tf", "arrival"),
        desc=f"expert t_f (eps={eps:g})",
    )


def start_keys(starts: np.ndarray, eps: float, config: Quad2DConfig) -> list[str]:
    """The cache key of each relative start's expert solve (:func:`evaluate.expert_cache.item_key`)."""
    from expert.quadrotor_ocp import DEFAULT_TF_BOUNDS

    settings = {
        "eps": float(eps),
        "K": 81,
        "tf_bounds": DEFAULT_TF_BOUNDS,
        "starts": REFERENCE_STARTS,
        "library": _library_key(eps, config),
    }
    return [item_key("expert_tf", config, settings, {"start": np.asarray(x0, float)}) for x0 in starts]


def expert_tf(
    starts: np.ndarray,
    eps: float,
    cache: Path | None | str = "default",
    progress: bool = True,
    config: Quad2DConfig = Quad2DConfig(),
    workers: int = 1,
    shipped: bool = True,
    *,
    backend: str = "local",
    ray_address: str | None = None,
) -> pd.DataFrame:
    """The expert's optimal ``tf`` and ``arrival`` time from each relative start (nan where it failed),
    and each row's ``source`` (the cache file's, a shipped table, or ``solved``).

    Each start is keyed on itself, eps and everything the expert reads (:mod:`evaluate.expert_cache`):
    read from the cache, else from a shipped table holding its key (spot-checked; ``shipped=False``:
    never), else solved in ``workers`` processes (or on Ray: ``backend``, ``ray_address``, as
    :class:`expert.executor.Executor`); all but cache hits are then cached.
    """
    starts = np.asarray(starts, dtype=float)
    if starts.ndim != 2 or starts.shape[1] != 6:
        raise ValueError(f"expert_tf: starts must be an (n, 6) array of relative states, got shape {starts.shape}")
    folder = cache_dir() if cache == "default" else (None if cache is None else Path(cache))
    names = shipped_names(BOX_TABLE_PREFIX) if shipped else []
    keys = start_keys(starts, eps, config)
    table = _box_table(float(eps), config, folder)
    return lookup(table, list(starts), keys, folder, names, workers, progress, backend=backend, ray_address=ray_address)


def write_shipped_box_times(
    n: int = 1000,
    seed: int = 0,
    eps_values: Sequence[float] = (0.2, 0.5),
    workers: int = 1,
    *,
    backend: str = "local",
    ray_address: str | None = None,
) -> list[Path]:
    """Solve the box suite's ``n`` starts of ``seed`` for each eps (never from a shipped table; through the cache,
    whose keys hold the code's version, so a killed run resumes) and write them as the shipped tables."""
    config = Quad2DConfig()
    starts = box_starts(config, n, seed)
    folder = require_repository("python -m evaluate.references --write-shipped") / "evaluate" / SHIPPED_FOLDER
    paths = []
    for eps in eps_values:
        table = expert_tf(
            starts, eps, config=config, workers=workers, shipped=False, backend=backend, ray_address=ray_address
        )
        if not table["tf"].notna().all():
            failed = np.flatnonzero(table["tf"].isna().to_numpy()).tolist()
            raise RuntimeError(f"the expert failed at box starts {failed} (eps {eps:g}): nothing written")
        frame = table.drop(columns="source")
        frame.insert(0, "key", start_keys(starts, eps, config))
        path = folder / f"{BOX_TABLE_PREFIX}eps{eps:g}_box{n}_seed{seed}.csv"
        paths.append(write_shipped(path, frame))
    return paths


def optimal_tf_for_box(
    policies: Mapping[str, Callable],
    n: int,
    seed: int,
    config: Quad2DConfig = Quad2DConfig(),
    workers: int = 1,
    **where: Any,
) -> dict[str, pd.DataFrame]:
    """For each policy with an eps: the expert's t_f and arrival time over the box suite's starts
    (``where``: :func:`expert_tf`'s ``backend`` and ``ray_address``)."""
    starts = box_starts(config, n, seed)
    out = {}
    for name, make in policies.items():
        eps = getattr(make(config), "eps", None)
        if eps is not None:
            out[name] = expert_tf(starts, float(eps), config=config, workers=workers, **where)
    return out


def main(argv: list[str] | None = None) -> list[Path]:
    """``python -m evaluate.references --write-shipped [--n 1000] [--seed 0] [--workers N] [--backend ray]``:
    the shipped box times."""
    parser = argparse.ArgumentParser(prog="python -m evaluate.references", description=main.__doc__)
    parser.add_argument("--write-shipped", action="store_true", required=True, help="solve and write the tables")
    parser.add_argument("--n", type=int, default=1000, help="box starts (the leaderboard's --box-n)")
    parser.add_argument("--seed", type=int, default=0, help="the box starts' seed (the leaderboard's --seed)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="solver processes")
    add_backend_arguments(parser)
    args = parser.parse_args(argv)
    for name, value in (("--n", args.n), ("--workers", args.workers)):
        if value < 1:
            parser.error(f"{name} must be >= 1, got {value}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    paths = write_shipped_box_times(
        args.n, args.seed, workers=args.workers, backend=args.backend, ray_address=args.ray_address
    )
    for path in paths:
        print(path)
    return paths


if __name__ == "__main__":
    main()
