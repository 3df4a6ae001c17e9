"""Which waypoint is in force, and which course, for a policy flying ``Quad2DWaypoints-v0``.

A policy that flies a whole course (a plan through every gate, or a pass velocity
per gate) must know the course and which of its waypoints the observation is
relative to. The environment knows both and says so in the info of every reset and
step (``course``, ``waypoint``, ``episode_start``: :mod:`quad2d_env.course_episode`),
in the single, the vector and the SB3 view. The course-aware policy convention
(:class:`DiffGCCourse`, :class:`WaypointPolicy`; ``reads_info = True``):

* ``policy.act(obs, info)`` with the info the environment returned with ``obs``
  (a dict, a vector env's dict of arrays, or an SB3 ``VecEnv``'s list of dicts): the
  course and the index are taken from it, and the rows whose ``episode_start`` is set
  (or whose course changed) start afresh, so nothing else is needed between episodes::

      env = gymnasium.make("Quad2DWaypoints-v0", course="slalom")
      policy = DiffGCCourse(env.unwrapped.config)
      obs, info = env.reset(seed=0)
      while True:
          obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
          if terminated or truncated:
              break

* ``policy.act(obs)`` without the info (observations alone, as before): the policy
  is constructed with a :class:`~quad2d_env.courses.Course` that every row flies, or
  told one per row with ``set_courses(courses)``, is reset at the start of every
  episode, and infers the index from the observation (below). :func:`course_act` calls
  a policy the way it takes.

:class:`CourseRows` keeps the rows' courses and, without the info, follows the index:
at a row's first observation after a reset it is 0 (the environment starts every course
there). Afterwards the environment only moves it forward, possibly past several gates in
one step; each candidate index k' (not below the last one) puts the drone at
``gates[k'] + obs[:2]``, and the one that lands nearest where the drone was predicted to
be (last position plus last velocity times ``dt``) is in force. Consecutive waypoints
are more than ``2 * radius`` apart while a step moves the drone centimetres, so the
choice is clear; ties (two later waypoints at the same place) go to the earlier one,
the only one the environment can have reached. Either way, where the observation has
lookahead offsets they must match the course's at the index, else ``ValueError``: the
policy was given another course.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from quad2d_env.courses import Course

__all__ = ["CourseRows", "check_course_observation", "course_info", "course_act"]

_INFO_KEYS = ("course", "waypoint")

_OFFSET_TOL = 1e-3  # m: the offsets arrive as float32 (about 1e-6 m at 10 m)


def check_course_observation(obs: np.ndarray) -> tuple[np.ndarray, bool]:
    """``obs`` as a float64 ``(n, 6 + 2 L)`` batch and whether it was one row, or ``ValueError`` saying why not."""
    arr = np.asarray(obs, dtype=float)
    single = arr.ndim == 1
    batch = arr[None] if single else arr
    if batch.ndim != 2 or batch.shape[1] < 6 or batch.shape[1] % 2:
        raise ValueError(
            f"a Quad2DWaypoints-v0 observation must have shape (6 + 2 * lookahead,) or "
            f"(n, 6 + 2 * lookahead), got {np.shape(obs)}"
        )
    if not np.all(np.isfinite(batch)):
        rows = np.flatnonzero(~np.isfinite(batch).all(axis=1))
        raise ValueError(f"observation must be finite, got NaN or inf in row(s) {rows[:10].tolist()}")
    return batch, single


def course_info(info: Any, n: int) -> tuple[list[Course], np.ndarray, np.ndarray]:
    """The rows' courses, waypoint indices and episode starts from an environment's ``info``.

    ``info``: the single environment's dict, a vector environment's dict of per-drone arrays,
    or an SB3 ``VecEnv``'s list of per-drone dicts, for ``n`` observation rows. A missing
    ``episode_start`` counts as False. Raises ``ValueError`` for an info without ``course`` and
    ``waypoint``, of another length, or with an index outside its course.
    """
    if isinstance(info, Sequence) and not isinstance(info, (str, bytes)):
        rows = list(info)
        if not all(isinstance(r, Mapping) and all(k in r for k in _INFO_KEYS) for r in rows):
            raise ValueError(f"each per-drone info needs {list(_INFO_KEYS)} (Quad2DWaypoints-v0's SB3 VecEnv)")
        courses: list = [r["course"] for r in rows]
        waypoint = np.array([r["waypoint"] for r in rows], dtype=np.int64)
        start = np.array([bool(r.get("episode_start", False)) for r in rows])
    elif isinstance(info, Mapping) and all(k in info for k in _INFO_KEYS):
        course = info["course"]
        courses = [course] if isinstance(course, Course) else list(np.asarray(course, dtype=object).ravel())
        waypoint = np.atleast_1d(np.asarray(info["waypoint"])).astype(np.int64, copy=False)
        start = np.broadcast_to(np.asarray(info.get("episode_start", False), dtype=bool), (len(courses),))
    else:
        raise ValueError(
            f"info must be Quad2DWaypoints-v0's (a dict, or a list of dicts, with {list(_INFO_KEYS)}), "
            f"got {type(info).__name__}" + (f" with keys {sorted(info)[:12]}" if isinstance(info, Mapping) else "")
        )
    if len(courses) != n or len(waypoint) != n or len(start) != n:
        raise ValueError(f"the info describes {len(courses)} drone(s) but the observation has {n} row(s)")
    bad = [i for i, c in enumerate(courses) if not isinstance(c, Course)]
    if bad:
        raise ValueError(f"info['course'] of row {bad[0]} is not a Course: {type(courses[bad[0]]).__name__}")
    count = np.array([c.num_waypoints for c in courses])
    out = np.flatnonzero((waypoint < 0) | (waypoint >= count))
    if len(out):
        i = int(out[0])
        raise ValueError(f"info['waypoint'] of row {i} is {waypoint[i]}, outside course {courses[i].name!r}")
    return courses, waypoint, np.array(start, dtype=bool)


def course_act(policy: Any, obs: np.ndarray, info: Any) -> np.ndarray:
    """``policy.act(obs, info)`` for a policy that reads the environment's info (``reads_info``),
    else ``policy.act(obs)``."""
    if getattr(policy, "reads_info", False):
        return policy.act(obs, info)
    return policy.act(obs)


class CourseRows:
    """The course of each row of a batch and the waypoint in force, followed step by step.

    Args:
        course: one course for every row, or None (then :meth:`set_courses` before acting).
        dt: the control period, s (for the position prediction).
    """

    def __init__(self, course: Course | None, dt: float) -> None:
        if course is not None and not isinstance(course, Course):
            raise ValueError(f"course must be a quad2d_env.courses.Course or None, got {type(course).__name__}")
        self.course = course
        self.dt = float(dt)
        self.courses: list[Course] = []
        self.version = 0
        """Counts the changes of :attr:`courses` (a policy's tables per course are rebuilt on one)."""
        self.gate = np.zeros(0, dtype=np.int64)
        self._fresh = np.zeros(0, dtype=bool)
        self._pos = np.zeros((0, 2))
        self._vel = np.zeros((0, 2))

    def set_courses(self, courses: Sequence[Course]) -> None:
        """One course per row (their number fixes the batch size); every row starts afresh."""
        courses = list(courses)
        bad = [i for i, c in enumerate(courses) if not isinstance(c, Course)]
        if bad or not courses:
            raise ValueError(
                f"set_courses needs a non-empty sequence of quad2d_env.courses.Course, "
                f"got {'an empty one' if not courses else type(courses[bad[0]]).__name__}"
            )
        self._build(courses)

    def _build(self, courses: list[Course]) -> None:
        n = len(courses)
        self.courses = courses
        self.version += 1
        m = max(c.num_waypoints for c in courses)
        # Rows padded to the longest course; NaN gates are never candidates.
        self._gates = np.full((n, m, 2), np.nan)
        for i, c in enumerate(courses):
            self._gates[i, : c.num_waypoints] = c.gates
        self._count = np.array([c.num_waypoints for c in courses])
        self._offsets: dict[int, np.ndarray] = {}
        self.gate = np.zeros(n, dtype=np.int64)
        self._fresh = np.ones(n, dtype=bool)
        self._pos, self._vel = np.zeros((n, 2)), np.zeros((n, 2))

    def reset(self, index=None) -> None:
        """Rows ``index`` (all by default) start a new episode at waypoint 0."""
        if index is None:
            self._fresh[:] = True
        else:
            self._fresh[np.arange(len(self._fresh))[index].ravel()] = True

    def _offsets_for(self, lookahead: int) -> np.ndarray:
        """``(n, m, 2 L)``: the observation's offsets at each waypoint in force (zeros past the last)."""
        if lookahead not in self._offsets:
            n, m, _ = self._gates.shape
            out = np.zeros((n, m, 2 * lookahead))
            for i, c in enumerate(self.courses):
                for k in range(c.num_waypoints):
                    d = np.diff(c.gates[k : k + 1 + lookahead], axis=0).ravel()
                    out[i, k, : len(d)] = d
            self._offsets[lookahead] = out
        return self._offsets[lookahead]

    def locate(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The waypoint in force per row and the absolute positions, from a checked batch ``(n, 6 + 2 L)``.

        Returns ``(gate, position)``: int ``(n,)`` and ``(n, 2)`` m. Advances the rows' state,
        so call it once per control step.
        """
        n = len(batch)
        if len(self.courses) != n:
            if self.course is None or (self.courses and not all(c is self.course for c in self.courses)):
                raise ValueError(
                    f"this policy knows {len(self.courses)} course(s) but got {n} observation rows; "
                    "construct it with a Course or call set_courses with one per row"
                )
            self._build([self.course] * n)
        rel = batch[:, :2]
        candidates = self._gates + rel[:, None, :]  # (n, m, 2): where each index would put the drone
        predicted = self._pos + self._vel * self.dt
        dist = np.linalg.norm(candidates - predicted[:, None, :], axis=2)
        k = np.arange(dist.shape[1])
        dist[(k[None] < self.gate[:, None]) | np.isnan(dist)] = np.inf
        gate = np.where(self._fresh, 0, np.argmin(dist, axis=1))
        return self._arrive(batch, gate, candidates[np.arange(n), gate])

    def follow(self, batch: np.ndarray, info: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The waypoint in force per row, the absolute positions and the rows that start afresh,
        from a checked batch and the environment's ``info`` (:func:`course_info`).

        Returns ``(gate, position, started)``: int ``(n,)``, ``(n, 2)`` m and bool ``(n,)``, the rows
        whose ``episode_start`` is set or whose course is another object than at the last call.
        """
        n = len(batch)
        courses, gate, started = course_info(info, n)
        same = len(self.courses) == n
        changed = np.array([not (same and c is k) for c, k in zip(courses, self.courses if same else courses)])
        if changed.any():
            self._build(courses)
        rows = np.arange(n)
        gate, position = self._arrive(batch, gate, self._gates[rows, gate] + batch[:, :2])
        return gate, position, started | changed

    def _arrive(self, batch: np.ndarray, gate: np.ndarray, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Check the observation's offsets against the courses' at ``gate`` and take the rows' new state."""
        n = len(batch)
        lookahead = (batch.shape[1] - 6) // 2
        if lookahead:
            expected = self._offsets_for(lookahead)[np.arange(n), gate]
            wrong = np.flatnonzero(
                np.any(np.abs(batch[:, 6:] - expected) > _OFFSET_TOL * (1 + np.abs(expected)), axis=1)
            )
            if len(wrong):
                i = int(wrong[0])
                raise ValueError(
                    f"row {i}: the observation's waypoint offsets {batch[i, 6:].round(3).tolist()} "
                    f"are not those of course {self.courses[i].name!r} at waypoint {int(gate[i])} "
                    f"({expected[i].round(3).tolist()}); is the policy flying the env's course?"
                )
        self.gate = gate
        self._fresh[:] = False
        self._pos = position
        self._vel = batch[:, 2:4].copy()
        return gate, self._pos.copy()
