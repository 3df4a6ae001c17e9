"""Reference trajectories and optimal final times from the policies' own teachers.

* DiffG&C's reference is its minimum-snap polynomial from the same start.
* A G&CNet's reference is the expert's optimal trajectory from the same start
  under the cost it was trained on (its eps), as in the paper's tracking error.
* The optimality gap of a policy with an eps compares against the expert's t_f.

Expert solves are cached as CSV in :func:`evaluate.workspace.cache_dir` (``$QUAD2D_CACHE``,
else ``outputs/cache`` in the checkout), keyed by the starts and eps, so reruns of the
leaderboard do not solve again.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from policies.diffgc import DiffGC, plan_min_snap
from quad2d_env.config import Quad2DConfig

from .suites import box_starts
from .workspace import cache_dir

__all__ = ["reference_trajectory", "optimal_tf_for_box", "expert_tf", "relative_start"]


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
    from expert.quadrotor_ocp import solve_one

    result = solve_one(relative_start(start, target), float(eps))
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


SHIPPED = "reference_times"
"""The package folder of shipped :func:`expert_tf` tables (the leaderboard's box starts, seed 0, both eps),
named as in the cache; each is spot-checked against the expert before use (:data:`SPOT_CHECKS`)."""
SPOT_CHECKS = 3
"""Starts of a shipped table solved again on first use; a mismatch means the expert changed: all are solved."""


def _key(starts: np.ndarray, config: Quad2DConfig) -> int:
    values = np.append(starts.ravel(), [config.arrival_radius, config.arrival_speed])
    return int(pd.util.hash_array(np.round(values, 12)).sum() % (2**61))


def _solve_rows(starts: np.ndarray, eps: float, config: Quad2DConfig) -> list[dict]:
    from expert.quadrotor_ocp import solve_one

    rows = []
    for x0 in starts:
        r = solve_one(x0, eps, config=config)
        rows.append(
            {"tf": r.tf if r.success else np.nan, "arrival": _optimal_arrival(r, config) if r.success else np.nan}
        )
    return rows


def _solve(starts: np.ndarray, eps: float, config: Quad2DConfig, progress: bool, workers: int) -> pd.DataFrame:
    """Solve every start, in ``workers`` processes (chunks of starts; each solve is independent)."""
    from tqdm.auto import tqdm

    bar = tqdm(total=len(starts), desc=f"expert t_f (eps={eps:g})", disable=not progress, unit="solve")
    size = max(1, min(10, -(-len(starts) // (4 * max(workers, 1)))))  # several chunks per worker, at most 10 starts
    chunks = [starts[i : i + size] for i in range(0, len(starts), size)]
    rows: list[dict] = []
    if workers <= 1 or len(chunks) <= 1:
        for chunk in chunks:
            rows += _solve_rows(chunk, eps, config)
            bar.update(len(chunk))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(chunks)), mp_context=mp.get_context("fork")) as pool:
            for chunk_rows in pool.map(_solve_rows, chunks, [eps] * len(chunks), [config] * len(chunks)):
                rows += chunk_rows
                bar.update(len(chunk_rows))
    bar.close()
    return pd.DataFrame(rows, columns=["tf", "arrival"])


def _shipped(name: str, starts: np.ndarray, eps: float, config: Quad2DConfig) -> pd.DataFrame | None:
    """The shipped table ``name`` if there is one and its spot checks match the expert, else None."""
    import warnings
    from importlib import resources

    entry = resources.files("evaluate").joinpath(SHIPPED, name)
    if not entry.is_file():
        return None
    with entry.open("r") as fh:
        table = pd.read_csv(fh)
    picks = np.unique(np.linspace(0, len(starts) - 1, SPOT_CHECKS).round().astype(int))
    fresh = pd.DataFrame(_solve_rows(starts[picks], eps, config))
    if len(table) != len(starts) or not np.allclose(
        fresh.to_numpy(float), table.iloc[picks].to_numpy(float), rtol=1e-6, atol=1e-6, equal_nan=True
    ):
        warnings.warn(
            f"the shipped expert times {name} do not match the expert at starts {picks.tolist()}: solving them all",
            stacklevel=3,
        )
        return None
    return table


def expert_tf(
    starts: np.ndarray,
    eps: float,
    cache: Path | None | str = "default",
    progress: bool = True,
    config: Quad2DConfig = Quad2DConfig(),
    workers: int = 1,
) -> pd.DataFrame:
    """The expert's optimal ``tf`` and ``arrival`` time from each relative start (nan where it failed).

    Cached on disk, keyed by the starts, eps and the arrival criterion. On a cache miss the
    shipped table of the same key (``evaluate/reference_times``, spot-checked against the
    expert) is used if there is one; else every start is solved, in ``workers`` processes.
    """
    starts = np.asarray(starts, dtype=float)
    cache = cache_dir() if cache == "default" else cache
    name = f"expert_tf_eps{eps:g}_n{len(starts)}_{_key(starts, config):x}.csv"
    path = None if cache is None else Path(cache) / name
    if path is not None and path.is_file():
        return pd.read_csv(path)
    table = _shipped(name, starts, eps, config)
    if table is None:
        table = _solve(starts, eps, config, progress, workers)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        table.to_csv(path, index=False)
    return table


def optimal_tf_for_box(
    policies: Mapping[str, Callable], n: int, seed: int, config: Quad2DConfig = Quad2DConfig(), workers: int = 1
) -> dict[str, pd.DataFrame]:
    """For each policy with an eps: the expert's t_f and arrival time over the box suite's starts."""
    starts = box_starts(config, n, seed)
    out = {}
    for name, make in policies.items():
        eps = getattr(make(config), "eps", None)
        if eps is not None:
            out[name] = expert_tf(starts, float(eps), config=config, workers=workers)
    return out
