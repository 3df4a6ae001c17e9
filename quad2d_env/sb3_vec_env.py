"""Batched ``Quad2DTarget-v0`` as a Stable-Baselines3 ``VecEnv`` (kept apart so gymnasium users need no SB3)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from .config import Quad2DConfig, make_config
from .vector import BatchedTask
from .wrappers import to_throttle

__all__ = ["Quad2DTargetSB3VecEnv"]


class Quad2DTargetSB3VecEnv(VecEnv):
    """N drones as a Stable-Baselines3 ``VecEnv`` (no subprocesses, no per-env Python objects).

    ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``
    follow SB3's conventions, so ``PPO("MlpPolicy", Quad2DTargetSB3VecEnv(64))``
    works as with any ``VecEnv``.
    """

    def __init__(self, num_envs: int = 1, config: Quad2DConfig | None = None, seed: int | None = None,
                 symmetric_actions: bool = False, **overrides: Any) -> None:
        self.config = make_config(config, **overrides)
        self.task = BatchedTask(self.config, num_envs)
        obs_space = spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32)
        # symmetric_actions: SB3's preferred Box(-1, 1), mapped to throttles by (a + 1) / 2.
        self.symmetric_actions = symmetric_actions
        low = -1.0 if symmetric_actions else 0.0
        act_space = spaces.Box(low, 1.0, shape=(2,), dtype=np.float32)
        self.render_mode = None  # read by VecEnv.__init__ through get_attr
        super().__init__(num_envs, obs_space, act_space)
        self._actions: np.ndarray | None = None
        self._seed = seed

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [seed] * self.num_envs

    def reset(self):
        if self._seed is not None:
            self.task.seed(self._seed)
            self._seed = None
        self.task.reset(np.arange(self.num_envs))
        return self.task.sim.obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = to_throttle(actions) if self.symmetric_actions else actions

    def step_wait(self):
        obs, reward, terminated, truncated, final_obs, info = self.task.step(self._actions)
        done = terminated | truncated
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(done):
            infos[i] = {
                "terminal_observation": final_obs[i],
                "TimeLimit.truncated": bool(truncated[i]),
                "arrived": bool(info["arrived"][i]),
                "failed": bool(info["failed"][i]),
                "t": float(info["t"][i]),
            }
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        raise AttributeError(f"Quad2DTargetSB3VecEnv has no per-drone environment objects to call {method_name!r} on")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_images(self):
        raise NotImplementedError("the batched environment does not render; use the single environment")
