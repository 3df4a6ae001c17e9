"""The one interface every controller implements, and the throttle allocation they share.

A policy maps observations (the state relative to the target, as returned by
``Quad2DTarget-v0``) to throttles in [0, 1]:

* ``policy.act(obs)``: ``(6,) -> (2,)`` or ``(n, 6) -> (n, 2)``;
* ``policy.reset(index=None)``: a new episode starts (for all rows, or rows ``index``);
* ``policy.name``: a short label for tables and plots.

``policy(obs)`` is ``policy.act(obs)``, so a policy is also a plain callable.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from quad2d_env.config import QuadParams

__all__ = ["Policy", "FunctionPolicy", "SB3Policy", "allocate_throttles"]


class Policy:
    """Base class: subclasses implement :meth:`act` and, if they keep state, :meth:`reset`."""

    name: str = "policy"

    def act(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset(self, index=None) -> None:
        """Start a new episode; stateless policies ignore it."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class FunctionPolicy(Policy):
    """A stateless policy from a function of the observation."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray], name: str) -> None:
        self.fn = fn
        self.name = name

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.fn(obs), dtype=np.float64)


class SB3Policy(Policy):
    """A Stable-Baselines3 model as a policy.

    Args:
        model: anything with ``predict(obs, deterministic=True)``.
        name: label.
        action_range: the range of the model's actions; (-1, 1) for models trained
            through an action-rescaling wrapper, (0, 1) for the raw environment.
        obs_mean, obs_var, clip_obs, epsilon: the observation statistics of SB3's
            ``VecNormalize`` for models trained behind it (None: raw observations).
    """

    def __init__(self, model, name: str, action_range: tuple[float, float] = (0.0, 1.0),
                 obs_mean: np.ndarray | None = None, obs_var: np.ndarray | None = None,
                 clip_obs: float = 10.0, epsilon: float = 1e-8) -> None:
        self.model = model
        self.name = name
        self.low, self.high = action_range
        # A model trained behind SB3's VecNormalize sees (obs - mean) / sqrt(var + eps), clipped.
        if (obs_mean is None) != (obs_var is None):
            raise ValueError("SB3Policy needs both obs_mean and obs_var, or neither")
        self.obs_mean = None if obs_mean is None else np.asarray(obs_mean, dtype=np.float64).reshape(6)
        self.obs_std = None if obs_var is None else np.sqrt(np.asarray(obs_var, dtype=np.float64).reshape(6) + epsilon)
        self.clip_obs = float(clip_obs)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if self.obs_mean is not None:
            obs = np.clip((obs - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs)
        action, _ = self.model.predict(obs.astype(np.float32), deterministic=True)
        u = (np.asarray(action, dtype=np.float64) - self.low) / (self.high - self.low)
        return np.clip(u, 0.0, 1.0)


def allocate_throttles(thrust: np.ndarray, qdot: np.ndarray, params: QuadParams) -> np.ndarray:
    """Throttles that produce a collective specific thrust and a pitch acceleration.

    Inverts the model: ``thrust = (u1 + u2) dF/m + 2 F_min/m`` (m/s^2) and
    ``qdot = L dF / I_xx (u2 - u1)`` (rad/s^2). When both cannot be met the
    differential (attitude) is kept and the collective saturates, because losing
    attitude control loses everything. Returns ``(..., 2)`` in [0, 1] (float64).
    """
    dF = params.thrust_range
    u_sum = (np.asarray(thrust, dtype=float) - 2.0 * params.thrust_min / params.mass) * params.mass / dF
    u_diff = np.clip(np.asarray(qdot, dtype=float) * params.inertia / (params.arm_length * dF), -1.0, 1.0)
    u_sum = np.clip(u_sum, np.abs(u_diff), 2.0 - np.abs(u_diff))
    u = np.stack([(u_sum - u_diff) / 2.0, (u_sum + u_diff) / 2.0], axis=-1)
    return np.clip(u, 0.0, 1.0)
