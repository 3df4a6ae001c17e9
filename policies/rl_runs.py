"""Loading what ``python -m train.rl`` saves: an SB3 model flown as a :class:`~policies.base.SB3Policy`.

A run folder holds ``model.zip`` (the chosen checkpoint) and ``summary.json``, whose
``algo`` names the algorithm and whose ``obs_norm`` holds the observation scaling the
policy was trained with. A run trained on the course environment (``python -m train.rl
--env waypoints``) says so in its summary (``env`` ``Quad2DWaypoints-v0``, ``lookahead``)
and loads as an :class:`SB3CoursePolicy`, which acts on ``Quad2DWaypoints-v0``
observations (``(6 + 2 * lookahead,)`` or ``(n, 6 + 2 * lookahead)``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .base import Policy, SB3Policy, check_observation
from .ppo_batched import ALGO as BATCHED_ALGO
from .ppo_batched import load_batched_policy

__all__ = ["ALGOS", "COURSE_ENV", "SB3CoursePolicy", "load_rl_policy"]

COURSE_ENV = "Quad2DWaypoints-v0"
"""The ``env`` a course run's summary names (a run without ``env`` is a ``Quad2DTarget-v0`` run)."""


class SB3CoursePolicy(SB3Policy):
    """An SB3 model trained on ``Quad2DWaypoints-v0``: acts on its observations, the state relative
    to the waypoint in force and ``lookahead`` waypoint offsets (``6 + 2 * lookahead`` numbers per row).

    Stateless (the observation holds what it was trained on); it needs no ``set_courses``, and
    ``act(obs, info)`` takes the environment's info as the other course policies do and ignores it. The other
    arguments are :class:`~policies.base.SB3Policy`'s, the statistics of length ``6 + 2 * lookahead``.
    """

    def __init__(
        self,
        model,
        name: str,
        action_range: tuple[float, float] = (-1.0, 1.0),
        obs_mean: np.ndarray | None = None,
        obs_var: np.ndarray | None = None,
        clip_obs: float = 10.0,
        epsilon: float = 1e-8,
        lookahead: int = 1,
    ) -> None:
        super().__init__(model, name, action_range, clip_obs=clip_obs, epsilon=epsilon)
        if isinstance(lookahead, bool) or not isinstance(lookahead, int) or lookahead < 0:
            raise ValueError(f"lookahead must be an integer >= 0, got {lookahead!r}")
        if (obs_mean is None) != (obs_var is None):
            raise ValueError("SB3CoursePolicy needs both obs_mean and obs_var, or neither")
        self.lookahead = lookahead
        self.obs_dim = dim = 6 + 2 * lookahead
        self.obs_mean = None if obs_mean is None else np.asarray(obs_mean, dtype=np.float64).reshape(dim)
        self.obs_std = (
            None if obs_var is None else np.sqrt(np.asarray(obs_var, dtype=np.float64).reshape(dim) + epsilon)
        )

    def act(self, obs: np.ndarray, info: Any = None) -> np.ndarray:
        """Throttles for ``obs`` (``info``, the environment's, is not needed: the observation suffices)."""
        return super().act(obs)

    def _scale_obs(self, obs: np.ndarray) -> np.ndarray:
        obs = check_observation(obs, self.obs_dim)
        if self.obs_mean is not None and self.obs_std is not None:  # both or neither (__init__)
            obs = np.clip((obs - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs)
        return obs


def _algos() -> dict[str, Any]:
    from stable_baselines3 import PPO, SAC

    return {"ppo": PPO, "sac": SAC}


ALGOS = ("ppo", "sac")
"""The algorithms ``train.rl`` trains and this module loads."""


def algo_class(algo: str) -> Any:
    """The stable-baselines3 class of ``algo`` (one of :data:`ALGOS`)."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {sorted(ALGOS)}, got {algo!r}")
    return _algos()[algo]


def load_rl_policy(out: str | Path, name: str | None = None) -> Policy:
    """The deterministic policy saved by ``python -m train.rl --out out``: an :class:`SB3CoursePolicy`
    for a run on the course environment (``--env waypoints``), else an :class:`~policies.base.SB3Policy`;
    a ``python -m train.ppo_batched`` run (summary ``algo`` ``ppo_batched``) loads as a
    :class:`~policies.ppo_batched.BatchedPPOPolicy`.

    Raises ``FileNotFoundError`` for a folder without a finished run and ``ValueError``
    for a summary that names an unknown algorithm.
    """
    out = Path(out)
    summary_file = out / "summary.json"
    if summary_file.is_file() and json.loads(summary_file.read_text()).get("algo") == BATCHED_ALGO:
        return load_batched_policy(out, name or "PPO-batched")
    if not summary_file.is_file() or not (out / "model.zip").is_file():
        raise FileNotFoundError(f"no finished RL run at {out} (expected summary.json and model.zip)")
    summary = json.loads(summary_file.read_text())
    algo = summary.get("algo")
    if algo not in ALGOS:
        raise ValueError(f"{summary_file} names algo {algo!r}; expected one of {sorted(ALGOS)}")
    model = algo_class(algo).load(out / "model.zip", device="cpu")
    norm = summary.get("obs_norm") or {}
    env = summary.get("env")
    if env == COURSE_ENV:
        lookahead = summary.get("lookahead")
        if isinstance(lookahead, bool) or not isinstance(lookahead, int) or lookahead < 0:
            raise ValueError(f"{summary_file} names env {env!r} without a lookahead (an integer >= 0)")
        return SB3CoursePolicy(model, name or f"{algo.upper()}", (-1.0, 1.0), lookahead=lookahead, **norm)
    if env is not None:
        raise ValueError(f"{summary_file} names env {env!r}; expected {COURSE_ENV!r} or none (Quad2DTarget-v0)")
    return SB3Policy(model, name or f"{algo.upper()}", action_range=(-1.0, 1.0), **norm)
