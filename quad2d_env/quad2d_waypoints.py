"""``Quad2DWaypoints-v0``: fly a planar quadrotor through a course of gates and stop at its end."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from .config import Quad2DConfig, make_config
from .course_episode import RANDOM, CourseEpisodes, CourseSpec, waypoint_observation_space
from .courses import Course
from .episode import action_space
from .quad2d_target import SingleDroneView

if TYPE_CHECKING:
    from .rendering import FrameRenderer

__all__ = ["Quad2DWaypointsEnv", "make_registered"]

_NO_LIMIT = 2**31 - 1


class Quad2DWaypointsEnv(SingleDroneView, gym.Env):
    r"""
    ## Description

    The planar quadrotor of ``Quad2DTarget-v0`` (same physics, delay, motor lag,
    failure rule and :class:`~quad2d_env.config.Quad2DConfig`) flies a course
    (:class:`~quad2d_env.courses.Course`): through each gate in order, then to a stop
    at rest at the last waypoint, held for ``hold_time``. Courses are the named ones
    (``slalom``, ``climb_dive``, ``zigzag``; :data:`~quad2d_env.courses.NAMED_COURSES`),
    a :class:`Course` of your own, or ``"random"``: a new course per episode from
    :func:`~quad2d_env.courses.random_course`'s distribution, drawn from the episode's
    seeded stream. The episode logic is :class:`~quad2d_env.course_episode.CourseEpisodes`,
    the same for this environment (N = 1) and the vector environment.

    ## Action Space

    ``Box(0, 1, (2,), float32)``: the throttles u1 (left) and u2 (right), exactly as in
    ``Quad2DTarget-v0`` (clipped to ``throttle_limits``; NaN or infinity raises ``ValueError``).

    ## Observation Space

    ``Box(-inf, inf, (6 + 2 * lookahead,), float32)``: the state relative to the next
    waypoint (the waypoint in force), then ``lookahead`` waypoint offsets (1 by default).
    ``observation_bias`` applies to entries 0-5 only.

    | Num        | Observation                                        | Unit  |
    |------------|----------------------------------------------------|-------|
    | 0          | x - x_k  (k: the next waypoint)                    | m     |
    | 1          | z - z_k                                            | m     |
    | 2          | v_x                                                | m/s   |
    | 3          | v_z                                                | m/s   |
    | 4          | theta (pitch)                                      | rad   |
    | 5          | q (pitch rate)                                     | rad/s |
    | 6 + 2j     | x_{k+j+1} - x_{k+j}  (j = 0 .. lookahead - 1)       | m     |
    | 7 + 2j     | z_{k+j+1} - z_{k+j}                                | m     |

    Each offset is a waypoint relative to the one before it; offsets past the last
    waypoint are zeros (no further waypoint: stay). So when the next waypoint is the
    final stop, every offset is zero. ``lookahead=0`` gives ``Quad2DTarget-v0``'s
    observation relative to the next waypoint.

    ## Rewards

    The terms of ``Quad2DTarget-v0`` with the next waypoint as the target, plus progress
    and gate bonuses (``eps = power_weight``, d the distance to the waypoint in force
    during the step):

    | Term       | Value per step                                                        |
    |------------|-----------------------------------------------------------------------|
    | time       | ``-(1 - eps) * dt`` unless arrived at the final stop at the end of the step |
    | power      | ``-eps * int(u1^2 + u2^2) dt`` over the step (applied throttles)        |
    | failure    | ``-failure_penalty`` once, on failure                                  |
    | progress   | ``progress_weight * (d_before - d_after)`` (1 per m by default)         |
    | gate       | ``gate_bonus`` for each gate passed in the step, and once when the course is complete (1 by default) |
    | shaping    | ``Quad2DTarget-v0``'s potential-based term toward the waypoint in force (off by default) |

    Progress telescopes within each leg, so over a course it sums to about the course's
    length; with ``progress_weight = gate_bonus = 0`` the return of a completed course is
    ``-J``, the paper's cost of the course time.

    ## Starting State

    The course's ``start`` (named and random courses: at rest, level), the first
    waypoint in force. ``reset(options={"course": c})`` flies course ``c`` (a
    :class:`Course`, a name or ``"random"``) this episode; ``{"state": s}`` starts at the
    absolute state ``s`` instead (refused, as in ``Quad2DTarget-v0``, outside
    ``flight_box`` around the first waypoint or with ``abs(theta) > max_pitch``). With
    ``param_noise`` the physical parameters are redrawn at every reset.

    ## Episode End

    | Condition   | Kind        | When                                                               |
    |-------------|-------------|--------------------------------------------------------------------|
    | gate passed | (continues) | the segment between the positions at the start and end of a step comes within ``radius`` of the next gate: the following waypoint comes into force |
    | completion  | terminated  | every gate passed, then inside the arrival region of the final stop (distance <= ``arrival_radius``, speed <= ``arrival_speed``) for ``hold_time`` since entering it (only if ``terminate_on_arrival``; otherwise hover on until the time limit) |
    | failure     | terminated  | abs(x - x_k) > flight_box[0], abs(z - z_k) > flight_box[1] from the waypoint in force, abs(theta) > max_pitch, or a non-finite state |
    | time limit  | truncated   | ``max_episode_time`` of simulated time has passed (``gymnasium.make(..., max_episode_steps=k)`` sets it: one limit) |

    As in ``Quad2DTarget-v0`` the time limit truncates the step that reaches it, also when that
    step completes or fails the course (terminated and truncated, as gymnasium's ``TimeLimit``
    reports it); every view (single, vector, SB3) reads the same flags.

    ## Info

    ``state`` (absolute, float64), ``target`` (the waypoint in force), ``gate`` (its
    index), ``passed`` (a gate was passed this step), ``gates_passed``, ``completed``,
    ``course_time`` (the first arrival at the final stop) and ``completion_time`` (the hold
    there done), s, None before they happen (defined in :mod:`quad2d_env.course_episode`),
    ``t`` (s), ``arrived``, ``held``, ``hold``
    (the arrival region and hold clock of the final stop; False / 0 before it is in
    force) and ``failed``; and what the returned observation belongs to: ``waypoint`` (the
    index of the waypoint it is relative to), ``course`` (the :class:`Course`) and
    ``episode_start`` (True after ``reset`` only). A course policy reads these
    (``policy.act(obs, info)``), so it needs to be told neither the course nor the index.

    ## Arguments

    ``gymnasium.make("Quad2DWaypoints-v0", course="random", lookahead=1, progress_weight=1.0,
    gate_bonus=1.0, random_options=None, render_mode=None, config=None, **overrides)``:

    | Argument          | Meaning                                                              |
    |-------------------|----------------------------------------------------------------------|
    | course            | a :class:`Course`, a named course, or ``"random"`` (default)          |
    | lookahead         | waypoint offsets observed (>= 0)                                      |
    | progress_weight   | reward per metre of progress toward the waypoint in force (>= 0)     |
    | gate_bonus        | reward per gate passed and for completion (>= 0)                     |
    | random_options    | keywords of :func:`~quad2d_env.courses.random_course` (``num_waypoints``, ``spacing``, ``margin``, ``radius``) |
    | config, overrides | as ``Quad2DTarget-v0``: a ``Quad2DConfig`` and fields of it or of ``QuadParams`` (``hold_time=0.5``, ``delay=0.018``) |

    ``render()`` draws the drone and the waypoint in force (not the other gates).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(
        self,
        course: CourseSpec = RANDOM,
        lookahead: int = 1,
        progress_weight: float = 1.0,
        gate_bonus: float = 1.0,
        random_options: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        config: Quad2DConfig | None = None,
        outer_time_limit: bool = False,
        **overrides: Any,
    ) -> None:
        self.config = make_config(config, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        # Made by gymnasium.make, the TimeLimit wrapper (max_episode_steps) is the one limit.
        self._episodes = CourseEpisodes(
            self.config,
            1,
            course,
            lookahead,
            progress_weight,
            gate_bonus,
            random_options,
            max_steps=_NO_LIMIT if outer_time_limit else None,
        )
        self._sim = self._episodes.sim
        self.action_space = action_space()
        self.observation_space = waypoint_observation_space(self._episodes.lookahead)
        self.metadata = dict(self.metadata, render_fps=round(1.0 / self.config.dt))
        self._renderer: FrameRenderer | None = None
        self._trail: list[tuple[float, float]] = []

    @property
    def course(self) -> Course | None:
        """The course of this episode (None before the first reset)."""
        return self._episodes.courses[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        courses, states = self._episodes.parse_options(options)
        super().reset(seed=seed)
        self._episodes.episodes.rngs[0] = self.np_random
        self._episodes.reset(None, courses, states)
        self._trail = [tuple(self._sim.state0[:2].tolist())]
        if self.render_mode == "human":
            self.render()
        return self._episodes.observe()[0], self._info(None)

    def step(self, action):
        obs, reward, terminated, truncated, info = self._episodes.step(action)
        if self.render_mode is not None:
            self._trail.append(tuple(self._sim.state0[:2].tolist()))
            if self.render_mode == "human":
                self.render()
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), self._info(info)

    def _info(self, info: dict | None) -> dict:
        e = self._episodes
        out: dict[str, Any] = {"state": self._sim.state0.copy(), "target": self._sim.target0.copy()}
        if info is None:  # after reset: nothing has happened yet
            out.update(
                gate=0,
                passed=False,
                gates_passed=0,
                completed=False,
                course_time=None,
                completion_time=None,
                t=0.0,
                arrived=False,
                held=False,
                hold=0.0,
                failed=False,
                waypoint=0,
                course=e.courses[0],
                episode_start=True,
            )
            return out
        for key in ("passed", "completed", "arrived", "held", "failed", "episode_start"):
            out[key] = bool(info[key][0])
        out["gate"], out["gates_passed"] = int(e.gate[0]), int(info["gates_passed"][0])
        out["waypoint"], out["course"] = int(info["waypoint"][0]), e.courses[0]
        out["t"], out["hold"] = float(info["t"][0]), float(info["hold"][0])
        for key in ("course_time", "completion_time"):
            value = info[key][0]
            out[key] = None if np.isnan(value) else float(value)
        return out

    @property
    def t(self) -> float:
        """Simulated time since reset, s."""
        return float(self._sim.steps[0]) * self.config.dt


def make_registered(**kwargs: Any) -> Quad2DWaypointsEnv:
    """``gymnasium.make("Quad2DWaypoints-v0")``'s entry point: the episode limit is gymnasium's
    ``max_episode_steps`` (its ``TimeLimit`` wrapper), so that ``env.spec`` reports the limit in force."""
    if "max_episode_time" in kwargs:
        raise ValueError(
            "gymnasium.make('Quad2DWaypoints-v0') takes the episode limit as max_episode_steps "
            f"(control periods of dt), not max_episode_time={kwargs['max_episode_time']!r}"
        )
    return Quad2DWaypointsEnv(outer_time_limit=True, **kwargs)
