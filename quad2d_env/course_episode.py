"""The episode of ``Quad2DWaypoints-v0``, written once for the single and the vector environment.

:class:`CourseEpisodes` flies N drones through waypoint courses in one
:class:`~quad2d_env.episode.Episodes` batch (the native kernel, the seeding and the
parameter randomisation of ``Quad2DTarget-v0``). The kernel's target of each drone is
its next waypoint, so the kernel computes the observation relative to it, the time,
power, failure and shaping terms of the reward, and the arrival and hold clock that
end the course at the final stop. On top of that this class keeps, per drone, the
course, the index of the next waypoint, the gate-pass check, course completion and
same-step autoreset.

Gate passage: a gate counts as passed in a step when the straight segment between
the drone's positions at the start and the end of that control step comes within the
gate's radius (closest distance <= radius). A fast drone therefore cannot skip a gate
between two steps; the true path between steps leaves that chord by at most
``|a| dt^2 / 8``, under 0.5 mm at the default 10 ms step (|a| < 30 m/s^2). One segment may pass several gates in order (its rest after the closest
approach to one is checked against the next); the final stop is not a gate.

The two times of a course, the one definition every view, suite and table uses:

* ``course_time``: the first arrival at the final stop, s since reset: the end of the
  first control step after which, every gate passed, the drone is inside the stop's
  arrival region (distance <= ``arrival_radius``, speed <= ``arrival_speed``). What the
  course suite and the leaderboard report, and what the multi-phase expert's optimum is
  measured in.
* ``completion_time``: when the course is complete, s since reset: the step in which the
  hold at the final stop (``hold_time`` inside the region since entering it) is done and
  ``completed`` turns True. With ``hold_time = 0`` the two are equal.

Both are nan (None in the single environment's info) until they happen; a drone that
arrives, then leaves the region and fails, keeps its ``course_time`` and never gets a
``completion_time``.

What the observation belongs to goes out in the info of every reset and step, in every
view (:meth:`CourseEpisodes.observation_info`), so that a policy that flies whole
courses reads it rather than guessing it from the observation: ``waypoint``, the index
of the waypoint the returned observation is relative to; ``course``, the
:class:`~quad2d_env.courses.Course` it belongs to; ``episode_start``, whether it is the
first observation of an episode (True after a reset and in a drone's autoreset step, as
SB3's ``episode_start``). They describe the observation returned, so after an autoreset
they are the new episode's, while the step's keys (``gate``, ``passed``, ...) stay the
finished one's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from .config import Quad2DConfig
from .courses import Course, named_course, random_course
from .episode import Episodes, check_actions, parse_reset_options, too_fast

__all__ = [
    "CourseEpisodes",
    "CourseSpec",
    "check_course",
    "resolve_course",
    "segment_passes",
    "waypoint_observation_space",
]

CourseSpec = Course | str
"""What picks a course: a :class:`Course`, a name of :data:`~quad2d_env.courses.NAMED_COURSES`,
or ``"random"`` (a new :func:`~quad2d_env.courses.random_course` for every episode)."""

RANDOM = "random"


def waypoint_observation_space(lookahead: int) -> spaces.Box:
    """One drone's observation: the state relative to the next waypoint and ``lookahead`` offsets."""
    return spaces.Box(-np.inf, np.inf, shape=(6 + 2 * lookahead,), dtype=np.float32)


def segment_passes(
    p0: np.ndarray, p1: np.ndarray, centre: np.ndarray, radius: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Whether segments ``p0 -> p1`` (``(k, 2)``) come within ``radius`` of ``centre`` (``(k, 2)``).

    Returns ``(hit, s)``: ``hit`` (bool, ``(k,)``) and ``s`` in [0, 1], where along each
    segment (``p0 + s (p1 - p0)``) it is closest to its centre.
    """
    d = p1 - p0
    w = centre - p0
    dd = np.einsum("ij,ij->i", d, d)
    s = np.clip(np.einsum("ij,ij->i", w, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    gap = w - s[:, None] * d
    return np.einsum("ij,ij->i", gap, gap) <= np.square(radius), s


def check_course(course: Course, config: Quad2DConfig) -> Course:
    """``course`` if the environment can fly it with ``config``, else ``ValueError`` naming the problem.

    The kernel fails a drone further than ``flight_box`` from its next waypoint, so the
    start must lie within it of the first waypoint and each waypoint within it of the one
    before; the start's pitch must be within ``max_pitch`` and its rates within
    ``config.max_start_rates``.
    """
    if not isinstance(course, Course):
        raise ValueError(f"a course must be a quad2d_env.courses.Course, got {type(course).__name__}")
    box = np.asarray(config.flight_box)
    points = np.vstack([course.start[:2], course.gates])
    legs = np.abs(np.diff(points, axis=0))
    bad = np.flatnonzero(np.any(legs > box, axis=1))
    if len(bad):
        k = int(bad[0])
        what = "the start" if k == 0 else f"waypoint {k - 1}"
        raise ValueError(
            f"course {course.name!r}: waypoint {k} is further than flight_box={config.flight_box} "
            f"from {what} (|dx|, |dz| = {legs[k].round(3).tolist()}); the drone would fail there"
        )
    if abs(course.start[4]) > config.max_pitch:
        raise ValueError(
            f"course {course.name!r}: start pitch {course.start[4]:g} rad exceeds max_pitch={config.max_pitch:g} rad"
        )
    fast = too_fast(course.start[None], config)
    if fast is not None:  # 1e200 m/s made an infinite observation
        raise ValueError(f"course {course.name!r}: start is not physical: {fast}")
    return course


def resolve_course(spec: Any, config: Quad2DConfig) -> CourseSpec:
    """``spec`` checked: a flyable :class:`Course` (a name becomes its named course) or ``"random"``."""
    if isinstance(spec, str):
        return RANDOM if spec == RANDOM else check_course(named_course(spec), config)
    if isinstance(spec, Course):
        return check_course(spec, config)
    raise ValueError(f"course must be a Course, a named course or 'random', got {spec!r}")


class CourseEpisodes:
    """N drones, each flying a waypoint course: the one owner of the course episode.

    Args:
        config: the environment configuration (physics, failure, arrival, hold, reward terms).
        num_envs: number of drones.
        course: a :data:`CourseSpec`, used for every episode unless a reset names another.
        lookahead: waypoint offsets in the observation (>= 0).
        progress_weight: reward per metre of progress toward the waypoint in force (>= 0).
        gate_bonus: reward for each gate passed and for completing the course (>= 0).
        random_options: keywords of :func:`~quad2d_env.courses.random_course` for ``"random"``
            courses (``config`` is always the environment's).
        autoreset: reset finished drones in the step that ended their episode.
        max_steps: the step limit, ``config.max_episode_steps`` by default.
    """

    def __init__(
        self,
        config: Quad2DConfig,
        num_envs: int,
        course: CourseSpec = RANDOM,
        lookahead: int = 1,
        progress_weight: float = 1.0,
        gate_bonus: float = 1.0,
        random_options: Mapping[str, Any] | None = None,
        autoreset: bool = False,
        max_steps: int | None = None,
    ) -> None:
        if isinstance(lookahead, bool) or not isinstance(lookahead, (int, np.integer)) or lookahead < 0:
            raise ValueError(f"lookahead must be an integer >= 0 (waypoint offsets observed), got {lookahead!r}")
        for name, value in (("progress_weight", progress_weight), ("gate_bonus", gate_bonus)):
            if not (isinstance(value, (int, float, np.floating, np.integer)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self.config = config
        self.course = resolve_course(course, config)
        self.random_options = dict(random_options or {})
        if "config" in self.random_options:
            raise ValueError("random_options may not hold 'config': random courses use the environment's config")
        random_course(0, config=config, **self.random_options)  # refuse bad options now, not at a reset
        self.lookahead = int(lookahead)
        self.progress_weight = float(progress_weight)
        self.gate_bonus = float(gate_bonus)
        self.autoreset = autoreset
        self.episodes = Episodes(config, num_envs, autoreset=False, max_steps=max_steps)
        self.sim = self.episodes.sim
        self.num_envs = n = self.sim.num_envs
        self.max_steps = config.max_episode_steps if max_steps is None else int(max_steps)
        self.obs_dim = 6 + 2 * self.lookahead
        # The kernel's time cost stops on arrival; the course only arrives at its final stop.
        self._time_cost = (1.0 - config.power_weight) * config.dt
        self.courses: list[Course | None] = [None] * n
        self.gate = np.zeros(n, dtype=np.int64)
        """Index of the next waypoint (the one in force) per drone."""
        self.gates_passed = np.zeros(n, dtype=np.int64)
        self.completed = np.zeros(n, dtype=bool)
        self.course_time = np.full(n, np.nan)
        """First arrival at the final stop per drone, s (module docstring), nan before."""
        self.completion_time = np.full(n, np.nan)
        """When the drone completed its course (the hold at the stop done), s, nan before."""
        self._course_row = np.empty(n, dtype=object)  # self.courses as the info's object array
        self.info: dict[str, np.ndarray] = {}
        """The info of the last :meth:`step` (the SB3 view reads it)."""
        self._target = np.zeros((n, 2))
        self._radius = np.zeros(n)
        self._last = np.zeros(n, dtype=bool)
        self._ahead = np.zeros((n, 2 * self.lookahead), dtype=np.float32)
        self._pos = np.zeros((n, 2))
        self._all = np.arange(n)
        self._action_shapes = ((n, 2), (2,)) if n == 1 else ((n, 2),)

    # -- reset ---------------------------------------------------------------
    def parse_options(self, options: Mapping | None) -> tuple[list[CourseSpec] | None, Any]:
        """The reset options: ``course`` (a :data:`CourseSpec`, or one per drone) and ``state``
        (absolute start states, ``(6,)`` or ``(n, 6)``, instead of the course's start)."""
        options = {} if options is None else dict(options)
        unknown = set(options) - {"course", "state"}
        if unknown:
            raise ValueError(f"reset options may hold 'course' and 'state', got unknown {sorted(unknown)}")
        courses = None
        if "course" in options:
            spec = options["course"]
            many = isinstance(spec, (list, tuple))
            if many and len(spec) != self.num_envs:
                raise ValueError(
                    f"reset option 'course' must be one course or {self.num_envs} (one per drone), got {len(spec)}"
                )
            courses = [resolve_course(s, self.config) for s in (spec if many else [spec] * self.num_envs)]
        return courses, options.get("state")

    def reset(
        self, idx: np.ndarray | None = None, courses: Sequence[CourseSpec] | None = None, states: Any = None
    ) -> None:
        """Start new course episodes for drones ``idx`` (all by default).

        ``courses``: one checked spec per drone of ``idx`` (default: the constructor's);
        ``"random"`` draws a course from the drone's episode stream. ``states``: absolute
        start states (default: the courses' starts), refused as ``Quad2DTarget-v0`` refuses
        them, with the first waypoint as the target.
        """
        idx = self._all if idx is None else np.asarray(idx)
        if len(idx) == 0:
            return
        specs = [self.course] * len(idx) if courses is None else courses
        drawn = [
            random_course(self.episodes.rngs[i], config=self.config, **self.random_options)
            if isinstance(spec, str)
            else spec
            for i, spec in zip(idx.tolist(), specs)
        ]
        firsts = np.array([c.gates[0] for c in drawn])
        if states is None:
            starts = np.array([c.start for c in drawn])
        else:
            checked, _ = parse_reset_options({"state": states, "target": firsts}, self.config, len(idx))
            assert checked is not None  # a 'state' option comes back checked, never None
            starts = checked
        self.episodes.reset(idx, starts, firsts)
        for i, c in zip(idx.tolist(), drawn):
            self.courses[i] = c
            self._course_row[i] = c
            self._radius[i] = c.radius
        self.gates_passed[idx] = 0
        self.completed[idx] = False
        self.course_time[idx] = np.nan
        self.completion_time[idx] = np.nan
        self._pos[idx] = starts[:, :2]
        self._set_gate(idx, np.zeros(len(idx), dtype=np.int64))

    def _set_gate(self, idx: np.ndarray, gate: np.ndarray) -> None:
        """Make waypoint ``gate[j]`` the one in force for drone ``idx[j]`` (the caller moves the kernel's target
        with Simulator.set_targets), with its lookahead offsets: each later waypoint relative to the one before it,
        zeros past the last."""
        self.gate[idx] = gate
        for i, k in zip(np.atleast_1d(idx).tolist(), np.atleast_1d(gate).tolist()):
            g = self.courses[i].gates
            self._target[i] = g[k]
            self._last[i] = k == len(g) - 1
            offsets = np.diff(g[k : k + 1 + self.lookahead], axis=0).ravel()
            self._ahead[i] = 0.0
            self._ahead[i, : len(offsets)] = offsets

    def observation_info(self, episode_start: np.ndarray) -> dict[str, np.ndarray]:
        """What the current observations belong to, per drone (see the module docstring): ``waypoint``
        (int), ``course`` (an object array of :class:`Course`) and ``episode_start`` (bool, given)."""
        return {"waypoint": self.gate.copy(), "course": self._course_row.copy(), "episode_start": episode_start}

    # -- stepping --------------------------------------------------------------
    def observe(self) -> np.ndarray:
        """Observations of every drone, ``(n, 6 + 2 * lookahead)`` float32 (a fresh array)."""
        return np.concatenate([self.sim.obs, self._ahead], axis=1)

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """One control period for every drone.

        Returns (obs, reward, terminated, truncated, info); ``info`` holds per-drone arrays
        of the step just taken, before any autoreset: ``t``, ``gate`` (next waypoint after
        the step), ``passed`` (a gate was passed), ``gates_passed``, ``completed``,
        ``course_time`` and ``completion_time`` (the module docstring's; nan before they
        happen), ``arrived``, ``held`` and ``hold`` (the
        kernel's arrival and hold clock at the final stop; False / 0 before it) and
        ``failed``; then :meth:`observation_info`'s keys, of the observations returned (after
        any autoreset). With autoreset, ``final_obs`` and ``final_state`` hold the last
        observation and absolute state of the episodes that ended (zero rows elsewhere)
        and ``done`` their mask.
        """
        sim = self.sim
        if not (
            type(actions) is np.ndarray
            and actions.shape in self._action_shapes
            and (actions.dtype == np.float32 or actions.dtype == np.float64)
            and actions.flags.c_contiguous
        ):
            actions = check_actions(actions, self.num_envs)
        p0, target, last = self._pos, self._target.copy(), self._last.copy()
        sim.step(actions)
        p1 = sim.states[:, :2]
        failed = sim.failed.copy()
        arrived = sim.arrived & last
        held = sim.held & last
        reward = sim.reward.copy()
        reward[sim.arrived & ~last] -= self._time_cost
        reward += self.progress_weight * (np.linalg.norm(p0 - target, axis=1) - np.linalg.norm(p1 - target, axis=1))
        passed = self._pass_gates(p0, p1, ~last & ~failed)
        arriving = arrived & np.isnan(self.course_time)
        self.course_time[arriving] = sim.t[arriving]
        completing = held & ~self.completed
        self.completed |= completing
        self.completion_time[completing] = sim.t[completing]
        reward += self.gate_bonus * (passed + completing)
        self._pos = p1
        terminated = failed | (held & self.config.terminate_on_arrival)
        truncated = sim.truncated.copy()  # the kernel's step limit: the flag every view reports
        obs = self.observe()
        info = {
            "t": sim.t.copy(),
            "gate": self.gate.copy(),
            "passed": passed > 0,
            "gates_passed": self.gates_passed.copy(),
            "completed": self.completed.copy(),
            "course_time": self.course_time.copy(),
            "completion_time": self.completion_time.copy(),
            "arrived": arrived,
            "held": held,
            "hold": np.where(last, sim.hold, 0.0),
            "failed": failed,
        }
        if self.autoreset:
            done = terminated | truncated
            if done.any():
                idx = np.flatnonzero(done)
                final_obs = np.zeros_like(obs)
                final_obs[idx] = obs[idx]
                final_state = np.zeros((self.num_envs, 6))
                final_state[idx] = sim.states_of(idx)
                info["final_obs"], info["final_state"] = final_obs, final_state
                self.reset(idx)
                obs[idx] = self.observe()[idx]
            info["done"] = done
            info.update(self.observation_info(done.copy()))
        else:
            info.update(self.observation_info(np.zeros(self.num_envs, dtype=bool)))
        self.info = info
        return obs, reward, terminated, truncated, info

    def _pass_gates(self, p0: np.ndarray, p1: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Advance past every gate the step's segment passed (see the module docstring); the count per drone."""
        count = np.zeros(self.num_envs, dtype=np.int64)
        idx = np.flatnonzero(active)
        start = p0[idx]
        moved: list[np.ndarray] = []
        while len(idx):
            hit, s = segment_passes(start, p1[idx], self._target[idx], self._radius[idx])
            idx, start, s = idx[hit], start[hit], s[hit]
            if not len(idx):
                break
            count[idx] += 1
            self._set_gate(idx, self.gate[idx] + 1)
            moved.append(idx)
            # The rest of the segment, from the closest approach on, may pass the next gate too.
            start = start + s[:, None] * (p1[idx] - start)
            keep = ~self._last[idx]
            idx, start = idx[keep], start[keep]
        if moved:
            changed = np.unique(np.concatenate(moved))
            self.gates_passed[changed] += count[changed]
            self.sim.set_targets(changed, self._target[changed])
        return count
