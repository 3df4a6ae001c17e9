"""Batched ``Quad2DWaypoints-v0`` as a Gymnasium ``VectorEnv``: a thin view of
:class:`~quad2d_env.course_episode.CourseEpisodes`, with the conventions of
:class:`~quad2d_env.vector.Quad2DTargetVectorEnv` (same-step autoreset, seeds ``s + i``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from .config import Quad2DConfig
from .course_episode import RANDOM, CourseEpisodes, CourseSpec, waypoint_observation_space
from .episode import seed_list
from .vector import Quad2DTargetVectorEnv, batch_space

__all__ = ["Quad2DWaypointsVectorEnv"]

_INFO_KEYS = (
    "t",
    "gate",
    "passed",
    "gates_passed",
    "completed",
    "course_time",
    "completion_time",
    "arrived",
    "held",
    "hold",
    "failed",
    "waypoint",
    "course",
    "episode_start",
)
_RESET_KEYS = ("t", "waypoint", "course", "episode_start")


class Quad2DWaypointsVectorEnv(Quad2DTargetVectorEnv):
    """``gymnasium.make_vec("Quad2DWaypoints-v0", num_envs=N)``: N drones flying courses in one native batch.

    Takes the single environment's arguments (``course``, ``lookahead``, ``progress_weight``,
    ``gate_bonus``, ``random_options``, ``config``, overrides). Autoreset is same-step: a
    finished drone starts its next episode (with a new course if ``course="random"``) in the
    step that ended the old one, whose last observation is in ``info["final_obs"]``
    (``info["final_observation"]`` on gymnasium 0.29). ``reset(seed=s)`` gives drone i the
    seed ``s + i``, so drone i flies the episodes of a single environment reset with ``s + i``.
    ``reset(options={"course": ...})`` takes one course for all drones or a list of N.
    ``step`` is :class:`~quad2d_env.vector.Quad2DTargetVectorEnv`'s, over the course episodes.
    The info of ``reset`` and ``step`` holds, per drone, what the returned observation belongs
    to (``waypoint``, ``course``, ``episode_start``: :mod:`quad2d_env.course_episode`), which a
    course policy reads (``policy.act(obs, info)``).
    """

    # The course episodes replace the target episodes the base constructor made; the base's
    # episode calls (reset, seed) are overridden here, its step uses only step().
    episodes: CourseEpisodes  # type: ignore[assignment]

    metadata = {"render_modes": [], "autoreset_mode": None}

    def __init__(
        self,
        num_envs: int = 1,
        course: CourseSpec = RANDOM,
        lookahead: int = 1,
        progress_weight: float = 1.0,
        gate_bonus: float = 1.0,
        random_options: Mapping[str, Any] | None = None,
        config: Quad2DConfig | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        # The target environment's constructor sets the config (one episode limit), the action
        # spaces and the gymnasium-version conventions; its episodes are replaced by course episodes.
        super().__init__(num_envs, config, max_episode_steps, render_mode, **overrides)
        self.episodes = CourseEpisodes(
            self.config, num_envs, course, lookahead, progress_weight, gate_bonus, random_options, autoreset=True
        )
        self.single_observation_space = waypoint_observation_space(self.episodes.lookahead)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._masks = {"_" + key: self._ones for key in _INFO_KEYS}

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        courses, states = self.episodes.parse_options(options)
        if seed is not None:
            seeds = seed_list(seed, self.num_envs)
            self.episodes.episodes.seed(seeds)
            self._np_random, _ = gym.utils.seeding.np_random(seeds[0])
        self.episodes.reset(None, courses, states)
        info = {"t": np.zeros(self.num_envs), **self.episodes.observation_info(self._ones.copy())}
        info.update({"_" + key: self._ones for key in _RESET_KEYS})
        return self.episodes.observe(), info
