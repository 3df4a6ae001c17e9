"""Batched ``Quad2DWaypoints-v0`` as a Stable-Baselines3 ``VecEnv``: a thin view of
:class:`~quad2d_env.course_episode.CourseEpisodes` with the conventions of
:class:`~quad2d_env.sb3_vec_env.Quad2DTargetSB3VecEnv` (kept apart so gymnasium users need no SB3)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .config import Quad2DConfig
from .course_episode import RANDOM, CourseEpisodes, CourseSpec, waypoint_observation_space
from .sb3_vec_env import Quad2DTargetSB3VecEnv

__all__ = ["Quad2DWaypointsSB3VecEnv"]


class Quad2DWaypointsSB3VecEnv(Quad2DTargetSB3VecEnv):
    """N drones flying courses as an SB3 ``VecEnv``.

    Takes the single environment's course arguments and :class:`Quad2DTargetSB3VecEnv`'s
    (``seed``, ``symmetric_actions``, ``config``, overrides). ``seed(s)`` gives drone i the
    seed ``s + i`` at the next reset, so drone i flies the episodes of a single
    environment reset with ``s + i``; ``set_options({"course": ..., "state": ...})`` (one
    dict) applies at the next reset. ``step_wait``, ``get_attr`` and ``env_method`` are the
    target environment's (``terminal_observation``, ``TimeLimit.truncated``, per-drone views),
    and every drone's info holds what its returned observation belongs to (``waypoint``,
    ``course``, ``episode_start``: :mod:`quad2d_env.course_episode`) and the step's ``gate``,
    ``passed`` and ``gates_passed``; after ``reset()`` the first three are in ``reset_infos``
    (SB3's place for them), and a drone's autoreset puts them there too, as SB3's
    ``DummyVecEnv`` does. A course policy reads either (``policy.act(obs, infos)``).
    """

    # The course episodes replace the target episodes the base constructor made; the base's
    # episode calls (reset, seed) are overridden here, its step_wait uses only step().
    episodes: CourseEpisodes  # type: ignore[assignment]

    def __init__(
        self,
        num_envs: int = 1,
        course: CourseSpec = RANDOM,
        lookahead: int = 1,
        progress_weight: float = 1.0,
        gate_bonus: float = 1.0,
        random_options: Mapping[str, Any] | None = None,
        config: Quad2DConfig | None = None,
        seed: int | None = None,
        symmetric_actions: bool = False,
        **overrides: Any,
    ) -> None:
        # The target VecEnv's constructor sets the config, action space and seeding; its episodes
        # are replaced by course episodes, whose drones the per-drone views then read.
        super().__init__(num_envs, config, seed, symmetric_actions, **overrides)
        self.episodes = CourseEpisodes(
            self.config, num_envs, course, lookahead, progress_weight, gate_bonus, random_options, autoreset=True
        )
        self._views = [self.episodes.episodes.view(i) for i in range(num_envs)]
        self.observation_space = waypoint_observation_space(self.episodes.lookahead)

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """Options for the next reset: one dict (``course``, ``state``) for every drone."""
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(f"set_options takes one dict of reset options, got {type(options).__name__}")
        self._pending_options = options

    def reset(self) -> np.ndarray:
        courses, states = self.episodes.parse_options(self._pending_options)
        if self._pending_seeds is not None:
            self.episodes.episodes.seed(self._pending_seeds)
        self._pending_seeds, self._pending_options = None, None
        self.episodes.reset(None, courses, states)
        self.reset_infos = self._observation_infos(np.ones(self.num_envs, dtype=bool))
        return self.episodes.observe()

    def step_wait(self):
        obs, reward, done, infos = super().step_wait()
        info = self.episodes.info
        for key, kind in (("gate", int), ("passed", bool), ("gates_passed", int)):
            for i, value in enumerate(info[key].tolist()):
                infos[i][key] = kind(value)
        for i, extra in enumerate(self._observation_infos(done)):
            infos[i].update(extra)
            if done[i]:
                self.reset_infos[i] = extra
        return obs, reward, done, infos

    def _observation_infos(self, episode_start: np.ndarray) -> list[dict[str, Any]]:
        """Per drone, what its current observation belongs to (waypoint, course, episode start)."""
        e = self.episodes
        return [
            {"waypoint": k, "course": c, "episode_start": bool(s)}
            for k, c, s in zip(e.gate.tolist(), e.courses, episode_start.tolist())
        ]
