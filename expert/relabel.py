"""Optimal controls for many independent states, solved in parallel exactly as a dataset start is.

Used wherever a state that is not a dataset start needs the expert's answer: the
label-consistency benchmark (states on stored trajectories) and the G&CNet's DAgger
(states the network visits in closed loop). Each state is solved with the dataset's
eps, K, time bounds and tolerances, warm-started from its ``library.npz``; a state
the expert cannot solve is recorded with its cause, never given a label.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from .dataset import DatasetSpec
from .executor import Executor

__all__ = ["solve_states", "RELABEL_COLUMNS"]

RELABEL_COLUMNS = ["solved", "cause", "fresh_u1", "fresh_u2", "fresh_tf", "fresh_cost"]
"""One row per state: accepted or not, why not, u(0) (clipped to [0, 1]), t_f and cost of the solve."""

_WORKER: dict = {}


def _init_worker(spec_json: dict, library: str | dict[str, Any] | None) -> None:
    """A process's setup: the spec and the library, from its file (``str``) or its arrays (Ray: no shared disk)."""
    from .warmstart import SolutionLibrary

    _WORKER["spec"] = DatasetSpec.from_json(spec_json)
    if library is None:
        _WORKER["library"] = None
    else:
        _WORKER["library"] = (
            SolutionLibrary.load(library) if isinstance(library, str) else SolutionLibrary.from_arrays(library)
        )


def _solve(state: np.ndarray) -> dict:
    from .quadrotor_ocp import solve_one

    spec = _WORKER["spec"]
    fail = {"solved": False, "fresh_u1": np.nan, "fresh_u2": np.nan, "fresh_tf": np.nan, "fresh_cost": np.nan}
    if not np.all(np.isfinite(state)):
        return {**fail, "cause": "invalid_input: non-finite state"}
    try:
        r = solve_one(
            state,
            spec.eps,
            spec.K,
            config=spec.config(),
            library=_WORKER["library"],
            tf_bounds=spec.tf_bounds,
            tolerance=spec.tolerance,
        )
    except Exception as exc:  # one bad state is recorded, never ends the run
        return {**fail, "cause": f"exception: {type(exc).__name__}: {exc}"}
    if not r.success:
        return {**fail, "cause": str(r.cause)}
    u0 = np.clip(r.u[0], 0.0, 1.0)  # IPOPT may relax the bounds by ~1e-8
    return {
        "solved": True,
        "cause": "",
        "fresh_u1": float(u0[0]),
        "fresh_u2": float(u0[1]),
        "fresh_tf": float(r.tf),
        "fresh_cost": float(r.cost),
    }


def _solve_block(states: np.ndarray) -> list[dict]:
    return [_solve(s) for s in states]


def solve_states(
    states: np.ndarray,
    spec: DatasetSpec,
    library: str | Path | None = None,
    workers: int = 1,
    progress: bool = True,
    backend: str = "local",
    ray_address: str | None = None,
) -> pd.DataFrame:
    """The expert's solve from each relative state ``(n, 6)``: a row per state, in order (:data:`RELABEL_COLUMNS`).

    The states are solved in blocks on an :class:`~expert.executor.Executor`: here (``workers=1``, or
    fewer than two states per worker), in ``workers`` spawned processes, or on Ray (``backend``,
    ``ray_address``), which gets the library's arrays instead of its path."""
    states = np.atleast_2d(np.asarray(states, dtype=float))
    if states.ndim != 2 or states.shape[1] != 6:
        raise ValueError(f"states must be (n, 6) relative states, got shape {states.shape}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if spec.has_final_velocity or spec.free_attitude:
        # A relabel would need each visited state's desired final velocity; solving to rest would mislabel it.
        raise ValueError(
            "relabelling supports datasets that end at rest only; this spec has a final "
            f"velocity or free attitude (final_speed={spec.final_speed}, "
            f"free_attitude={spec.free_attitude})"
        )
    if library is not None and not Path(library).is_file():
        raise FileNotFoundError(f"no warm-start library at {library}")
    here = backend == "local" and (workers == 1 or len(states) < 2 * workers)
    source: str | dict[str, Any] | None = None if library is None else str(library)
    if library is not None and backend == "ray":
        from .warmstart import SolutionLibrary

        source = SolutionLibrary.load(library).to_arrays()
    size = 1 if here else 8  # here: a progress step per solve; else blocks of 8, as a pool's chunks
    blocks = [states[i : i + size] for i in range(0, len(states), size)]
    bar = tqdm(total=len(states), desc="expert solves", unit="solve", disable=not progress)
    with Executor(backend, 1 if here else workers, ray_address, _init_worker, (spec.to_json(), source)) as ex:
        parts = ex.map(_solve_block, [(block,) for block in blocks], lambda part: bar.update(len(part)))
    bar.close()
    rows = [row for part in parts for row in part]
    return pd.DataFrame(rows, columns=RELABEL_COLUMNS).astype({"solved": bool, "cause": str})
