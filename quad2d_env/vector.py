"""Batched ``Quad2DTarget-v0`` as a Gymnasium ``VectorEnv`` (the SB3 ``VecEnv`` is in ``sb3_vec_env.py``).

Both are thin shells over :class:`BatchedTask`, which runs N drones in one
:class:`~quad2d_env.simulator.Simulator` (the same native step as the single
environment) and resets finished drones in the same step ("same-step"
autoreset, as SB3 does): the observation returned for a finished drone is
already that of its next episode, and the last observation of the finished
episode is in the info.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .config import Quad2DConfig, make_config
from .simulator import ARRIVED, FAILED, Simulator

__all__ = ["BatchedTask", "Quad2DTargetVectorEnv"]

GYMNASIUM_1 = int(gym.__version__.split(".")[0]) >= 1
if GYMNASIUM_1:
    from gymnasium.vector import VectorEnv as _GymVectorEnv
    from gymnasium.vector.utils import batch_space
else:  # gymnasium 0.29: make_vec builds gymnasium.experimental.vector environments
    from gymnasium.experimental.vector import VectorEnv as _GymVectorEnv
    from gymnasium.vector.utils import batch_space

_FINAL_OBS_KEY = "final_obs" if GYMNASIUM_1 else "final_observation"


def _config_with_limit(config: Quad2DConfig | None, max_episode_steps: int | None, overrides: dict) -> Quad2DConfig:
    cfg = make_config(config, **overrides)
    if max_episode_steps is not None:
        cfg = make_config(cfg, max_episode_time=max_episode_steps * cfg.dt)
    return cfg


class BatchedTask:
    """N episodes of the task, stepped together, with same-step autoreset.

    The episode logic (initial-state sampling, parameter randomisation, arrival,
    failure, truncation) is the single environment's, vectorised.
    """

    def __init__(self, config: Quad2DConfig, num_envs: int) -> None:
        self.config = config
        self.sim = Simulator(config, num_envs)
        self.num_envs = num_envs
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.arrival_time = np.full(num_envs, np.nan)
        self.rng = np.random.default_rng()
        self._box = np.asarray(config.initial_box)
        self._target = np.asarray(config.target, dtype=float)

    def seed(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, idx: np.ndarray, states: np.ndarray | None = None, targets: np.ndarray | None = None) -> None:
        """Start new episodes for drones ``idx`` (random states unless given)."""
        k = len(idx)
        if k == 0:
            return
        targets = np.broadcast_to(self._target, (k, 2)) if targets is None else np.asarray(targets, float)
        if states is None:
            states = self.rng.uniform(self._box[:, 0], self._box[:, 1], size=(k, 6))
            states[:, :2] += targets
        params = [self.config.sample_params(self.rng) for _ in range(k)] if self.config.param_noise else None
        self.sim.reset(idx, states, targets, params)
        self.steps[idx] = 0
        self.arrival_time[idx] = np.nan

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """One control period for every drone.

        Returns (obs, reward, terminated, truncated, final_obs, info) where
        ``final_obs`` holds the last observation of the episodes that ended
        (rows of the other drones are zero) and ``info`` per-drone arrays of the
        step just taken (before any reset), with ``final_state`` (absolute) when
        an episode ended.
        """
        self.sim.step(actions)
        self.steps += 1
        flags = self.sim.flags
        arrived = (flags & ARRIVED) != 0
        failed = (flags & FAILED) != 0
        t = self.steps * self.config.dt
        new_arrival = arrived & np.isnan(self.arrival_time)
        self.arrival_time[new_arrival] = t[new_arrival]
        terminated = failed | arrived if self.config.terminate_on_arrival else failed.copy()
        truncated = ~terminated & (self.steps >= self.config.max_episode_steps)
        done = terminated | truncated
        info = {"t": t, "arrived": arrived, "failed": failed, "arrival_time": self.arrival_time.copy()}
        obs = self.sim.obs.copy()
        reward = self.sim.reward.copy()
        final_obs = np.zeros_like(obs)
        idx = np.flatnonzero(done)
        if len(idx):
            final_obs[idx] = obs[idx]
            final_state = np.zeros((self.num_envs, 6))
            final_state[idx] = self.sim.states_of(idx)  # absolute, before the reset
            info["final_state"] = final_state
            self.reset(idx)
            obs[idx] = self.sim.obs[idx]
        return obs, reward, terminated, truncated, final_obs, info


class Quad2DTargetVectorEnv(_GymVectorEnv):
    """``gymnasium.make_vec("Quad2DTarget-v0", num_envs=N)``: N drones in one native batch.

    Accepts the same ``config`` and keyword overrides as the single environment.
    Autoreset is same-step: finished drones start a new episode in the step that
    ended the old one, whose last observation is in ``info["final_obs"]``
    (``info["final_observation"]`` on gymnasium 0.29) with mask ``"_final_obs"``.
    """

    metadata = {"render_modes": [], "autoreset_mode": None}

    def __init__(self, num_envs: int = 1, config: Quad2DConfig | None = None,
                 max_episode_steps: int | None = None, render_mode: str | None = None, **overrides: Any) -> None:
        if render_mode is not None:
            raise ValueError("the batched Quad2DTarget-v0 does not render; use the single environment")
        self.config = _config_with_limit(config, max_episode_steps, overrides)
        self.task = BatchedTask(self.config, num_envs)
        self.num_envs = num_envs
        self.single_observation_space = spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32)
        self.single_action_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = None
        self.closed = False
        if GYMNASIUM_1:
            from gymnasium.vector import AutoresetMode

            self.metadata = dict(self.metadata, autoreset_mode=AutoresetMode.SAME_STEP)
        else:
            self.is_vector_env = True

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        if seed is not None and not isinstance(seed, (int, np.integer)):
            seed = int(np.random.SeedSequence(list(seed)).generate_state(1)[0])
        if seed is not None:
            self.task.seed(seed)
            self._np_random = self.task.rng
        options = {} if options is None else dict(options)
        unknown = set(options) - {"state", "target"}
        if unknown:
            raise ValueError(f"reset options may hold 'state' and 'target' (arrays of shape (num_envs, 6) and (num_envs, 2)), got {sorted(unknown)}")
        states = options.get("state")
        targets = options.get("target")
        n = self.num_envs
        if states is not None:
            states = np.asarray(states, dtype=float)
            if states.shape != (n, 6):
                raise ValueError(f"reset option 'state' must have shape ({n}, 6), got {states.shape}")
        if targets is not None:
            targets = np.broadcast_to(np.asarray(targets, dtype=float), (n, 2))
            if states is None:
                raise ValueError("reset option 'target' needs 'state' too in the vector environment")
        self.task.reset(np.arange(n), states, targets)
        return self.task.sim.obs.copy(), {"t": np.zeros(n)}

    def step(self, actions):
        obs, reward, terminated, truncated, final_obs, info = self.task.step(actions)
        done = terminated | truncated
        if done.any():
            info[_FINAL_OBS_KEY] = final_obs
            info["_" + _FINAL_OBS_KEY] = done
        for key in list(info):
            if not key.startswith("_") and "_" + key not in info:
                info["_" + key] = np.ones(self.num_envs, dtype=bool)
        return obs, reward, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        pass
