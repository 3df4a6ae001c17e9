"""Batched ``Quad2DTarget-v0`` as a Stable-Baselines3 ``VecEnv`` (kept apart so gymnasium users need no SB3)."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from .config import Quad2DConfig, make_config
from .episode import Episodes, action_space, observation_space, parse_reset_options, seed_list
from .wrappers import to_throttle

__all__ = ["Quad2DTargetSB3VecEnv"]


class Quad2DTargetSB3VecEnv(VecEnv):
    """N drones as a Stable-Baselines3 ``VecEnv`` (no subprocesses, no per-env Python objects).

    A thin view of :class:`~quad2d_env.episode.Episodes`. SB3's conventions:
    ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``;
    ``seed(s)`` gives environment i the seed ``s + i`` at the next reset;
    ``set_options({"state": ..., "target": ...})`` is used at the next reset;
    ``get_attr`` / ``env_method`` reach each drone's :class:`~quad2d_env.episode.DroneView`
    (``state``, ``target``, ``params``, ``t``, ``pending_commands()``), falling back to
    this object's own attributes.
    """

    def __init__(
        self,
        num_envs: int = 1,
        config: Quad2DConfig | None = None,
        seed: int | None = None,
        symmetric_actions: bool = False,
        **overrides: Any,
    ) -> None:
        self.config = make_config(config, **overrides)
        self.episodes = Episodes(self.config, num_envs, autoreset=True)
        # symmetric_actions: SB3's preferred Box(-1, 1), mapped to throttles by (a + 1) / 2.
        self.symmetric_actions = symmetric_actions
        self.render_mode = None  # read by VecEnv.__init__ through get_attr
        self._views = [self.episodes.view(i) for i in range(num_envs)]
        super().__init__(num_envs, observation_space(), action_space(symmetric_actions))
        self._actions: np.ndarray | None = None
        self._pending_seeds = seed_list(seed, num_envs) if seed is not None else None
        self._pending_options: dict | None = None

    def seed(self, seed: int | None = None):
        self._pending_seeds = seed_list(seed, self.num_envs) if seed is not None else None
        return self._pending_seeds or [None] * self.num_envs

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """Options for the next reset: one dict for every drone (per-drone arrays allowed)."""
        if isinstance(options, list):
            if len(options) != self.num_envs:
                raise ValueError(f"set_options takes one dict or {self.num_envs} dicts, got {len(options)}")
            keys = {k for o in options for k in (o or {})}
            options = {k: np.stack([np.asarray(o[k], float) for o in options]) for k in keys} if keys else None
        self._pending_options = options

    def reset(self):
        states, targets = parse_reset_options(self._pending_options, self.config, self.num_envs)
        if self._pending_seeds is not None:
            self.episodes.seed(self._pending_seeds)
        self._pending_seeds, self._pending_options = None, None
        self.episodes.reset(None, states, targets)
        return self.episodes.sim.obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = to_throttle(actions) if self.symmetric_actions else actions

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.episodes.step(self._actions)
        done = info["done"]
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(done):
            infos[i] = {
                "terminal_observation": info["final_obs"][i],
                # SB3 bootstraps from the terminal observation when this is set: not past a terminal
                # state, so False when the step that hit the limit also terminated (as SB3's own
                # DummyVecEnv sets it).
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                "arrived": bool(info["arrived"][i]),
                "failed": bool(info["failed"][i]),
                "held": bool(info["held"][i]),
                "t": float(info["t"][i]),
            }
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list:
        out = []
        for i in self._indices(indices):
            view = self._views[i]
            out.append(getattr(view, attr_name) if hasattr(view, attr_name) else getattr(self, attr_name))
        return out

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        out = []
        for i in self._indices(indices):
            method = getattr(self._views[i], method_name, None)
            if method is None or not callable(method):
                raise AttributeError(
                    f"drone {i} of Quad2DTargetSB3VecEnv has no method {method_name!r}; "
                    "per-drone methods: pending_commands"
                )
            out.append(method(*args, **kwargs))
        return out

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return list(indices)

    def get_images(self):
        raise NotImplementedError("the batched environment does not render; use the single environment")
