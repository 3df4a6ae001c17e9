"""Closed-loop flights of a policy in ``Quad2DTarget-v0``, recorded as pandas tables."""

from __future__ import annotations

from typing import Callable

import gymnasium as gym
import numpy as np
import pandas as pd

from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES

__all__ = ["fly"]


def fly(env: gym.Env, policy: Callable[[np.ndarray], np.ndarray], seed: int | None = None,
        options: dict | None = None) -> pd.DataFrame:
    """Run one episode; one row per time step (the last row has no action).

    Columns: ``t``, the absolute state ``x z vx vz theta q``, the action issued
    at that time ``u1 u2``, the reward received for it, and ``arrived`` /
    ``failed`` / ``terminated`` / ``truncated`` after it.
    """
    obs, info = env.reset(seed=seed, options=options)
    if hasattr(policy, "reset"):
        policy.reset()
    rows = []
    while True:
        action = np.asarray(policy(obs), dtype=np.float32)
        row = {"t": info["t"], **dict(zip(STATE_NAMES, info["state"])), **dict(zip(CONTROL_NAMES, action))}
        obs, reward, terminated, truncated, info = env.step(action)
        row.update(reward=reward, arrived=info["arrived"], failed=info["failed"],
                   terminated=terminated, truncated=truncated)
        rows.append(row)
        if terminated or truncated:
            break
    rows.append({"t": info["t"], **dict(zip(STATE_NAMES, info["state"]))})
    frame = pd.DataFrame(rows)
    frame.attrs["target"] = tuple(float(v) for v in info["target"])
    return frame
