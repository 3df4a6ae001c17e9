"""The measures every policy is scored by, as pure functions of recorded flights.

Definitions (the same for every policy):

* **arrival time**: the first sample time at which the distance to the target
  is at most ``radius`` and the speed at most ``speed`` (by default the
  environment's ``arrival_radius`` = 0.1 m and ``arrival_speed`` = 0.1 m/s);
  ``nan`` if that never happens.
* **success**: arrived, without failing, within the time limit.
* **tracking error** (paper, eq. of the mean tracking error): the mean over
  samples up to arrival of ``|p - p_ref|``, the distance between the flown
  position and the reference position at the same time since the start; after
  the reference's own end the reference is the target.
* **control effort**: ``int (u1^2 + u2^2) dt`` up to arrival.
* **optimality gap**: ``(t_arrival - t*) / t*`` where ``t*`` is the arrival time
  of the expert's optimal trajectory from the same start under the same
  criterion (``gap_tf`` in the tables uses its final time t_f instead).
* **sigma** (paper): ``(t_DiffG&C - t_policy) / t_DiffG&C``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["arrival_index", "arrival_time", "tracking_error", "control_effort", "optimality_gap", "sigma"]


def arrival_index(states: np.ndarray, target, radius: float = 0.1, speed: float = 0.1) -> int | None:
    """Index of the first sample inside the arrival region, or None."""
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[1] != 6:
        raise ValueError(f"states must have shape (T, 6), got {states.shape}")
    dist = np.hypot(states[:, 0] - target[0], states[:, 1] - target[1])
    vel = np.hypot(states[:, 2], states[:, 3])
    inside = np.flatnonzero((dist <= radius) & (vel <= speed))
    return int(inside[0]) if len(inside) else None


def arrival_time(t: np.ndarray, states: np.ndarray, target, radius: float = 0.1, speed: float = 0.1) -> float:
    """First time inside the arrival region (``nan`` if never)."""
    k = arrival_index(states, target, radius, speed)
    return float(np.asarray(t)[k]) if k is not None else float("nan")


def tracking_error(
    t: np.ndarray,
    positions: np.ndarray,
    t_ref: np.ndarray,
    ref_positions: np.ndarray,
    target,
    until: float | None = None,
) -> float:
    """Mean distance between flown and reference positions over samples with ``t <= until``.

    The reference is interpolated linearly in time and held at the target after its end.
    """
    t = np.asarray(t, dtype=float)
    positions = np.asarray(positions, dtype=float)
    t_ref = np.asarray(t_ref, dtype=float)
    ref_positions = np.asarray(ref_positions, dtype=float)
    if positions.shape != (len(t), 2) or ref_positions.shape != (len(t_ref), 2):
        raise ValueError("positions must be (T, 2) and ref_positions (T_ref, 2), matching their time arrays")
    keep = t <= (until if until is not None and np.isfinite(until) else t[-1])
    ref = np.stack([np.interp(t[keep], t_ref, ref_positions[:, k], right=target[k]) for k in range(2)], axis=1)
    return float(np.mean(np.linalg.norm(positions[keep] - ref, axis=1)))


def control_effort(t: np.ndarray, controls: np.ndarray, until: float | None = None) -> float:
    """``int (u1^2 + u2^2) dt`` of zero-order-hold controls, ``controls[k]`` held over ``[t[k], t[k+1])``."""
    t = np.asarray(t, dtype=float)
    controls = np.asarray(controls, dtype=float)
    if controls.shape != (len(t) - 1, 2):
        raise ValueError(f"controls must have shape (len(t) - 1, 2) = ({len(t) - 1}, 2), got {controls.shape}")
    dt = np.diff(t)
    if until is not None and np.isfinite(until):
        dt = np.clip(np.minimum(t[1:], until) - t[:-1], 0.0, None)
    return float(np.sum((controls**2).sum(axis=1) * dt))


def optimality_gap(t_arrival: np.ndarray | float, tf_optimal: np.ndarray | float) -> np.ndarray | float:
    """Relative excess of the arrival time over the optimal final time."""
    return (np.asarray(t_arrival, dtype=float) - tf_optimal) / np.asarray(tf_optimal, dtype=float)


def sigma(t_diffgc: np.ndarray | float, t_policy: np.ndarray | float) -> np.ndarray | float:
    """The paper's index: > 0 where the policy is faster than DiffG&C."""
    return (np.asarray(t_diffgc, dtype=float) - t_policy) / np.asarray(t_diffgc, dtype=float)
