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

from pathlib import Path
from typing import Callable, Mapping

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


def expert_tf(starts: np.ndarray, eps: float, cache: Path | None | str = "default", progress: bool = True,
              config: Quad2DConfig = Quad2DConfig()) -> pd.DataFrame:
    """The expert's optimal ``tf`` and ``arrival`` time from each relative start (nan where it failed).

    Cached on disk, keyed by the starts, eps and the arrival criterion.
    """
    from tqdm.auto import tqdm

    from expert.quadrotor_ocp import solve_one

    starts = np.asarray(starts, dtype=float)
    cache = cache_dir() if cache == "default" else cache
    key = pd.util.hash_array(np.round(np.append(starts.ravel(), [config.arrival_radius, config.arrival_speed]),
                                      12)).sum() % (2**61)
    path = None if cache is None else cache / f"expert_tf_eps{eps:g}_n{len(starts)}_{key:x}.csv"
    if path is not None and path.is_file():
        return pd.read_csv(path)
    rows = []
    for x0 in tqdm(starts, desc=f"expert t_f (eps={eps:g})", disable=not progress, unit="solve"):
        r = solve_one(x0, eps, config=config)
        rows.append({"tf": r.tf if r.success else np.nan,
                     "arrival": _optimal_arrival(r, config) if r.success else np.nan})
    table = pd.DataFrame(rows)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        table.to_csv(path, index=False)
    return table


def optimal_tf_for_box(policies: Mapping[str, Callable], n: int, seed: int,
                       config: Quad2DConfig = Quad2DConfig()) -> dict[str, pd.DataFrame]:
    """For each policy with an eps: the expert's t_f and arrival time over the box suite's starts."""
    starts = box_starts(config, n, seed)
    out = {}
    for name, make in policies.items():
        eps = getattr(make(config), "eps", None)
        if eps is not None:
            out[name] = expert_tf(starts, float(eps), config=config)
    return out
