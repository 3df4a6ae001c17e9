"""Flying a batched PPO policy as the suites fly it: checkpoint selection on validation starts, and the gap.

Checkpoints are compared on :data:`VALIDATION_N` starts of the paper's box drawn with
:data:`VALIDATION_SEED` (not the leaderboard's seed 0), at every delay of :data:`SELECTION_DELAYS`,
each flight arrive-and-hold (the suites' 2 s hold, 20 s + 2 s). Best: among the checkpoints
that hold at least :data:`HELD_TARGET` of the flights at every delay, the lowest median arrival
time at delay 0; if none does, the highest held rate at the worst delay, then the lowest median.
The summary reports the chosen policy on the leaderboard's box starts (seed 0) with its median
gap to the expert's optimal arrival at the policy's eps (the shipped table), which no choice reads.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import pandas as pd

from evaluate.rollout import fly_batch
from evaluate.suites import HOLD, box_starts, with_hold
from policies.ppo_batched import BatchedPPOPolicy
from quad2d_env.config import Quad2DConfig

__all__ = ["VALIDATION_SEED", "VALIDATION_N", "SELECTION_DELAYS", "HELD_TARGET", "fly_box", "score", "best", "gap"]

VALIDATION_SEED = 12345
"""Box starts for choosing among checkpoints (``train.rl`` uses the same): not the leaderboard's 0."""
VALIDATION_N = 200
SELECTION_DELAYS = (0.0, 0.018)
"""The delays a policy must hold at (the issue's target: >= 99 % held at 0 and 18 ms)."""
HELD_TARGET = 0.99


def fly_box(policy: BatchedPPOPolicy, starts: np.ndarray, delay: float) -> dict[str, float]:
    """Held rate and median first-arrival time (held flights) from ``starts``, arrive-and-hold at ``delay``."""
    config = with_hold(dataclasses.replace(Quad2DConfig(), delay=float(delay)), HOLD)
    flights = fly_batch(policy, config, starts, np.zeros((len(starts), 2)))
    ok = flights.success
    return {
        "held_rate": float(ok.mean()),
        "median_arrival_s": float(np.median(flights.arrival_time[ok])) if ok.any() else float("nan"),
        "arrival_times": flights.arrival_time.tolist(),
        "held": ok.tolist(),
    }


def score(policy: BatchedPPOPolicy, n: int = VALIDATION_N, delays: Sequence[float] = SELECTION_DELAYS) -> dict:
    """One row of the selection table: held rate and median arrival at each validation delay."""
    starts = box_starts(Quad2DConfig(), n, VALIDATION_SEED)
    row: dict[str, float] = {}
    for delay in delays:
        flown = fly_box(policy, starts, delay)
        ms = round(delay * 1000)
        row[f"held_{ms}ms"] = flown["held_rate"]
        row[f"median_arrival_{ms}ms_s"] = flown["median_arrival_s"]
    return row


def _key(row: pd.Series, delays: Sequence[float]) -> tuple[float, ...]:
    held = min(float(row[f"held_{round(d * 1000)}ms"]) for d in delays)
    median = float(row[f"median_arrival_{round(delays[0] * 1000)}ms_s"])
    median = median if np.isfinite(median) else np.inf
    return (1.0, -median) if held >= HELD_TARGET else (0.0, held, -median)


def best(table: pd.DataFrame, delays: Sequence[float] = SELECTION_DELAYS) -> int:
    """The index of the best row of a selection table (see the module docstring); ties: the earliest."""
    keys = [_key(row, delays) for _, row in table.iterrows()]
    return max(range(len(keys)), key=lambda i: (keys[i], -i))


def gap(policy: BatchedPPOPolicy, n: int, delays: Sequence[float] = SELECTION_DELAYS) -> dict:
    """The chosen policy on the leaderboard's first ``n`` box starts (seed 0): held rate, median arrival and
    median gap to the expert's optimal arrival at the policy's eps, per delay (the report, never a choice)."""
    from evaluate.references import expert_tf

    starts = box_starts(Quad2DConfig(), n, 0)
    optimal = None
    if policy.eps is not None:
        optimal = expert_tf(starts, policy.eps, progress=False)["arrival"].to_numpy(float)
    out: dict[str, float | int] = {"report_starts": n, "report_seed": 0}
    for delay in delays:
        flown = fly_box(policy, starts, delay)
        ms = round(delay * 1000)
        out[f"held_{ms}ms"] = flown["held_rate"]
        out[f"median_arrival_{ms}ms_s"] = flown["median_arrival_s"]
        if optimal is not None:
            held = np.asarray(flown["held"], bool)
            t = np.asarray(flown["arrival_times"], float)
            g = t[held] / optimal[held] - 1.0
            out[f"median_gap_{ms}ms"] = float(np.nanmedian(g)) if held.any() else float("nan")
    if optimal is not None:
        out["median_optimal_arrival_s"] = float(np.nanmedian(optimal))
    return out
