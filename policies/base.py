"""The one interface every controller implements, and the throttle allocation they share.

A policy maps observations (the state relative to the target, as returned by
``Quad2DTarget-v0``) to throttles in [0, 1]:

* ``policy.act(obs)``: ``(6,) -> (2,)`` or ``(n, 6) -> (n, 2)``;
* ``policy.reset(index=None)``: a new episode starts (for all rows, or rows ``index``);
* ``policy.name``: a short label for tables and plots.

``policy(obs)`` is ``policy.act(obs)``, so a policy is also a plain callable.
:func:`check_observation` is the input check the network policies share: a NaN,
an inf or a wrong shape is a ``ValueError``, never NaN throttles.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from quad2d_env.config import QuadParams

__all__ = ["Policy", "FunctionPolicy", "SB3Policy", "allocate_throttles", "check_observation"]


def check_observation(obs, inputs: int = 6) -> np.ndarray:
    """``obs`` as a float64 array of shape ``(inputs,)`` or ``(n, inputs)``, or ``ValueError`` saying why not.

    A network would turn a NaN into NaN throttles and broadcast a wrong shape
    into some other answer, so neither reaches it.
    """
    expected = f"an array of shape ({inputs},) or (n, {inputs})"
    arr = None if obs is None else np.asarray(obs)
    if arr is None or arr.dtype.kind not in "biuf":
        what = "None" if arr is None else f"dtype {arr.dtype}"
        raise ValueError(f"observation must be {expected} of real numbers, got {what}")
    if arr.ndim not in (1, 2) or arr.shape[-1] != inputs:
        raise ValueError(f"observation must be {expected}, got shape {arr.shape}")
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        rows = np.flatnonzero(~np.isfinite(arr.reshape(-1, inputs)).all(axis=1))
        raise ValueError(f"observation must be finite, got NaN or inf in row(s) {rows[:10].tolist()}")
    return arr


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

    def __init__(
        self,
        model,
        name: str,
        action_range: tuple[float, float] = (0.0, 1.0),
        obs_mean: np.ndarray | None = None,
        obs_var: np.ndarray | None = None,
        clip_obs: float = 10.0,
        epsilon: float = 1e-8,
    ) -> None:
        self.model = model
        self.name = name
        self.low, self.high = action_range
        # A model trained behind SB3's VecNormalize sees (obs - mean) / sqrt(var + eps), clipped.
        if (obs_mean is None) != (obs_var is None):
            raise ValueError("SB3Policy needs both obs_mean and obs_var, or neither")
        self.obs_mean = None if obs_mean is None else np.asarray(obs_mean, dtype=np.float64).reshape(6)
        self.obs_std = None if obs_var is None else np.sqrt(np.asarray(obs_var, dtype=np.float64).reshape(6) + epsilon)
        self.clip_obs = float(clip_obs)

    def _scale_obs(self, obs: np.ndarray) -> np.ndarray:
        obs = check_observation(obs)
        if self.obs_mean is not None and self.obs_std is not None:  # both or neither (__init__)
            obs = np.clip((obs - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs)
        return obs

    def _throttles(self, action: np.ndarray) -> np.ndarray:
        u = (np.asarray(action, dtype=np.float64) - self.low) / (self.high - self.low)
        return np.clip(u, 0.0, 1.0)

    def act(self, obs: np.ndarray) -> np.ndarray:
        action, _ = self.model.predict(self._scale_obs(obs).astype(np.float32), deterministic=True)
        return self._throttles(action)

    def float64(self) -> Policy | None:
        """This policy with its network evaluated in float64 (a copy), or None for a model it cannot read.

        SB3 computes in float32, whose rounding (about 1e-7 of a throttle) a
        finite-difference Jacobian divides by its step; a linearisation (the delay
        margin, :mod:`evaluate.stability`) needs the smooth function, and the same
        number on every machine. Reads the deterministic action of an
        ``ActorCriticPolicy`` (PPO, A2C: the Gaussian's mean) and of SAC's actor
        (tanh of the mean), then clips or rescales it to the action space as
        ``predict(deterministic=True)`` does.
        """
        import copy

        import torch

        policy = getattr(self.model, "policy", None)
        if policy is None:
            return None
        net = copy.deepcopy(policy).to("cpu").double().eval()
        space = net.action_space
        low, high = (torch.as_tensor(np.asarray(b, dtype=np.float64)) for b in (space.low, space.high))
        if hasattr(net, "mlp_extractor") and hasattr(net, "action_net"):  # ActorCriticPolicy

            def mean(x: torch.Tensor) -> torch.Tensor:
                return net.action_net(net.mlp_extractor.forward_actor(net.pi_features_extractor(x)))

            squash = bool(getattr(net, "squash_output", False))
        elif hasattr(getattr(net, "actor", None), "mu"):  # SAC

            def mean(x: torch.Tensor) -> torch.Tensor:
                actor = net.actor
                return torch.tanh(actor.mu(actor.latent_pi(actor.features_extractor(x))))

            squash = True
        else:
            return None

        @torch.no_grad()
        def act(obs: np.ndarray) -> np.ndarray:
            x = torch.from_numpy(np.atleast_2d(self._scale_obs(obs)))
            a = mean(x)
            # predict(): a squashed action in [-1, 1] is rescaled to the space, any other clipped to it
            a = low + 0.5 * (a + 1.0) * (high - low) if squash else torch.clamp(a, low, high)
            a_np = a.numpy()
            return self._throttles(a_np[0] if np.ndim(obs) == 1 else a_np)

        return FunctionPolicy(act, f"{self.name} (float64)")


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
