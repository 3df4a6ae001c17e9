"""Batched ``Quad2DTarget-v0`` as a Gymnasium ``VectorEnv`` (the SB3 ``VecEnv`` is in ``sb3_vec_env.py``).

Both are thin views of :class:`~quad2d_env.episode.Episodes`, which runs N
drones in one :class:`~quad2d_env.simulator.Simulator` (the same native step
and episode clocks as the single environment) and resets finished drones in
the same step ("same-step" autoreset, as SB3 does): the observation returned
for a finished drone is already that of its next episode, and the last
observation of the finished episode is in the info.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from .config import Quad2DConfig, make_config
from .episode import Episodes, action_space, observation_space, parse_reset_options, seed_list

__all__ = ["Quad2DTargetVectorEnv", "config_with_limit"]

GYMNASIUM_1 = int(gym.__version__.split(".")[0]) >= 1
if GYMNASIUM_1:
    from gymnasium.vector import AutoresetMode
    from gymnasium.vector import VectorEnv as _GymVectorEnv
    from gymnasium.vector.utils import batch_space
else:  # gymnasium 0.29: make_vec builds gymnasium.experimental.vector environments
    from gymnasium.experimental.vector import VectorEnv as _GymVectorEnv  # type: ignore[no-redef]  # 0.29's class
    from gymnasium.vector.utils import batch_space

_FINAL_OBS_KEY = "final_obs" if GYMNASIUM_1 else "final_observation"


def config_with_limit(config: Quad2DConfig | None, max_episode_steps: int | None, overrides: dict) -> Quad2DConfig:
    """The config, with gymnasium's ``max_episode_steps`` as its one episode limit."""
    cfg = make_config(config, **overrides)
    if max_episode_steps is None:
        return cfg
    if not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
    limit = make_config(cfg, max_episode_time=int(max_episode_steps) * cfg.dt)
    if "max_episode_time" in overrides and limit.max_episode_steps != cfg.max_episode_steps:
        raise ValueError(
            f"max_episode_time={overrides['max_episode_time']!r} s contradicts "
            f"max_episode_steps={max_episode_steps} (gymnasium's limit, registered default 2000); "
            "pass max_episode_steps alone"
        )
    return limit


class Quad2DTargetVectorEnv(_GymVectorEnv):
    """``gymnasium.make_vec("Quad2DTarget-v0", num_envs=N)``: N drones in one native batch.

    Accepts the same ``config`` and keyword overrides as the single environment.
    Autoreset is same-step: finished drones start a new episode in the step that
    ended the old one, whose last observation is in ``info["final_obs"]``
    (``info["final_observation"]`` on gymnasium 0.29) with mask ``"_final_obs"``.
    ``reset(seed=s)`` gives environment i the seed ``s + i``; a list gives
    environment i ``seed[i]``.
    """

    metadata = {"render_modes": [], "autoreset_mode": None}

    def __init__(
        self,
        num_envs: int = 1,
        config: Quad2DConfig | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError("the batched Quad2DTarget-v0 does not render; use the single environment")
        self.config = config_with_limit(config, max_episode_steps, overrides)
        self.episodes = Episodes(self.config, num_envs, autoreset=True)
        self.num_envs = num_envs
        self.single_observation_space = observation_space()
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = None
        self.closed = False
        self._ones = np.ones(num_envs, dtype=bool)
        self._ones.flags.writeable = False
        self._masks = {"_" + key: self._ones for key in ("t", "arrived", "failed", "held", "arrival_time", "hold")}
        if GYMNASIUM_1:
            self.metadata = dict(self.metadata, autoreset_mode=AutoresetMode.SAME_STEP)
        else:
            self.is_vector_env = True

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        states, targets = parse_reset_options(options, self.config, self.num_envs)
        if seed is not None:
            seeds = seed_list(seed, self.num_envs)
            self.episodes.seed(seeds)
            self._np_random, _ = gym.utils.seeding.np_random(seeds[0])
        self.episodes.reset(None, states, targets)
        return self.episodes.sim.obs.copy(), {"t": np.zeros(self.num_envs), "_t": self._ones}

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.episodes.step(actions)
        done = info.pop("done")
        final_obs = info.pop("final_obs", None)
        if final_obs is not None:
            info[_FINAL_OBS_KEY] = final_obs
            info["_" + _FINAL_OBS_KEY] = done
            info["_final_state"] = done
        # Every per-drone entry is present for every drone: one shared all-True mask (read-only).
        info.update(self._masks)
        return obs, reward, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        pass
