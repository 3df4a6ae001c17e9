"""The "course" suite (issue 24): policies flying ``Quad2DWaypoints-v0`` courses, against the optimum and DiffG&C.

For each policy factory ``make(config) -> policy`` and each delay (0 and 18 ms by
default), every course is flown once, all courses of a (policy, delay) together in
one :class:`~quad2d_env.course_episode.CourseEpisodes` batch: the named courses
(:data:`~quad2d_env.courses.NAMED_COURSES`) and ``n_random`` random ones,
``random_course(seed + i)`` for ``i < n_random`` (deterministic per seed). A policy
that flies whole courses has ``set_courses`` and is told each drone's course after
``reset()`` (:mod:`policies.course_tracking`); any other policy just gets the
observations.

Per row (policy, delay, course):

* ``completed``: every gate passed in order, then held at the final stop for ``hold``
  seconds (:data:`~evaluate.suites.HOLD`, 2 s, as every suite) without failing;
* ``course_time``: the first arrival at the final stop (all gates passed; the
  config's ``arrival_radius`` and ``arrival_speed``), completed courses only, s;
* ``optimal_time``: the multi-phase expert's first arrival in the same region along
  its optimal trajectory (:func:`expert.course_ocp.solve_course_of`, gates within their
  radius, the policy's ``eps`` or the suite's ``eps``), and ``optimal_total`` its time
  to rest; ``gap = course_time / optimal_time - 1``;
* ``stop_to_stop_time``: the expert's legs flown stop-to-stop, summed;
* ``diffgc_time`` and ``faster_than_diffgc``: DiffG&C through waypoints
  (:class:`~policies.diffgc_course.DiffGCCourse`, its default per-segment allocation)
  on the same course and delay; a
  policy is faster where it completed and DiffG&C did not, or both did and it
  arrived first. DiffG&C is flown once per delay whether or not it is in ``policies``.

The expert's times are cached as one CSV per course in
:func:`evaluate.workspace.cache_dir` (``course_optimum/``), keyed by the course, eps,
K and the arrival criterion, as :mod:`evaluate.references` caches the single-target
times: a new random course costs one solve (seconds), a rerun none.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from policies.diffgc_course import DiffGCCourse
from quad2d_env.config import Quad2DConfig
from quad2d_env.course_episode import CourseEpisodes
from quad2d_env.courses import NAMED_COURSES, Course, random_course

from .suites import HOLD, with_hold
from .workspace import cache_dir

__all__ = [
    "COURSE_DELAYS",
    "COURSE_EPS",
    "COURSE_TIME_LIMIT",
    "course_suite",
    "course_summary",
    "suite_courses",
    "fly_courses",
    "course_optimum",
]

COURSE_DELAYS = (0.0, 0.018)
"""The suite's actuation delays, s."""
COURSE_EPS = 0.2
"""The expert's power weight for policies that state none (DiffG&C): the shipped G&CNets' lowest."""
COURSE_TIME_LIMIT = 90.0
"""Simulated seconds per course before the hold (the default 20 s is short for DiffG&C on long courses)."""
DIFFGC = "DiffG&C"


CoursePolicyFactory = Callable[[Quad2DConfig], object]
"""A config to a course-flying policy: ``act(obs)`` on ``Quad2DWaypoints-v0`` observations, with
``set_courses(courses)`` and ``reset(index)`` where it has them (see :func:`fly_courses`)."""


def suite_courses(n_random: int, seed: int, config: Quad2DConfig = Quad2DConfig(), named: bool = True) -> list[Course]:
    """The named courses (unless ``named=False``), then ``random_course(seed + i)`` for ``i < n_random``."""
    if isinstance(n_random, bool) or not isinstance(n_random, (int, np.integer)) or n_random < 0:
        raise ValueError(f"n_random must be an integer >= 0, got {n_random!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return list(NAMED_COURSES.values() if named else []) + [
        random_course(int(seed) + i, config=config) for i in range(n_random)
    ]


def _flight_config(config: Quad2DConfig, delay: float, hold: float, time_limit: float) -> Quad2DConfig:
    base = dataclasses.replace(config, delay=float(delay), max_episode_time=max(config.max_episode_time, time_limit))
    return with_hold(base, hold)


def fly_courses(policy, config: Quad2DConfig, courses: Sequence[Course]) -> pd.DataFrame:
    """Fly ``policy`` once over every course in one batch; one row per course.

    Columns: ``course``, ``completed``, ``gates_passed``, ``failed``, ``course_time``
    (first arrival at the final stop, nan unless completed) and ``end_time``.
    A finished drone's later observations are its last one, frozen (the policy's rows
    stay finite; their actions are not used).
    """
    courses = list(courses)
    n = len(courses)
    episodes = CourseEpisodes(config, n, courses[0])
    episodes.reset(None, courses)
    if hasattr(policy, "reset"):
        policy.reset()
    if hasattr(policy, "set_courses"):
        policy.set_courses(courses)
    obs = episodes.observe()
    live = np.ones(n, dtype=bool)
    arrival = np.full(n, np.nan)
    completed = np.zeros(n, dtype=bool)
    failed = np.zeros(n, dtype=bool)
    gates = np.zeros(n, dtype=np.int64)
    end = np.full(n, np.nan)
    for _ in range(episodes.max_steps):
        action = np.asarray(policy.act(obs), dtype=np.float64).reshape(n, 2)
        new_obs, _, terminated, truncated, info = episodes.step(action)
        first = live & info["arrived"] & np.isnan(arrival)
        arrival[first] = info["t"][first]
        finished = live & (terminated | truncated)
        completed[finished] = info["completed"][finished] & ~info["failed"][finished]
        failed[finished] = info["failed"][finished]
        gates[finished] = info["gates_passed"][finished]
        end[finished] = info["t"][finished]
        live &= ~finished
        obs = np.where(live[:, None], new_obs, obs)
        if not live.any():
            break
    return pd.DataFrame(
        {
            "course": [c.name for c in courses],
            "completed": completed,
            "gates_passed": gates,
            "failed": failed,
            "course_time": np.where(completed, arrival, np.nan),
            "end_time": end,
        }
    )


def _course_key(course: Course, eps: float, K: int, config: Quad2DConfig) -> int:
    values = np.concatenate(
        [course.start, course.gates.ravel(), [course.radius, eps, K, config.arrival_radius, config.arrival_speed]]
    )
    return int(pd.util.hash_array(np.round(values, 12)).sum() % (2**61))


def _optimal_arrival(solution, config: Quad2DConfig) -> float:
    """First time the optimal course enters the final stop's arrival region (nodes and midpoints of the last phase)."""
    from .metrics import arrival_time

    last = solution.trajectory.phases[-1]
    t = np.empty(2 * len(last.t) - 1)
    x = np.empty((len(t), 6))
    t[0::2], t[1::2] = last.t, 0.5 * (last.t[:-1] + last.t[1:])
    x[0::2], x[1::2] = last.x, last.x_mid
    offset = float(solution.trajectory.starts[-1])
    return offset + arrival_time(t, x, solution.waypoints[-1], config.arrival_radius, config.arrival_speed)


def course_optimum(
    courses: Sequence[Course],
    eps: float,
    K: int = 81,
    config: Quad2DConfig = Quad2DConfig(),
    cache: Path | str | None = "default",
    progress: bool = False,
) -> pd.DataFrame:
    """The multi-phase expert per course: ``course``, ``optimal_time`` (first arrival), ``optimal_total`` (at rest),
    ``stop_to_stop_time`` (nan where it failed) and ``solved``. Cached per course (see the module docstring)."""
    from tqdm.auto import tqdm

    from expert.course_ocp import solve_course_of

    folder = None if cache is None else (cache_dir() if cache == "default" else Path(cache)) / "course_optimum"
    rows = []
    for course in tqdm(courses, desc=f"course optimum (eps={eps:g})", disable=not progress, unit="course"):
        path = (
            None
            if folder is None
            else folder / f"{course.name}_eps{eps:g}_K{K}_{_course_key(course, eps, K, config):x}.csv"
        )
        if path is not None and path.is_file():
            rows.append(pd.read_csv(path).iloc[0].to_dict())
            continue
        s = solve_course_of(course, eps, K, config=config)
        row = {
            "course": course.name,
            "solved": bool(s.success),
            "optimal_time": _optimal_arrival(s, config) if s.success else math.nan,
            "optimal_total": s.total_time,
            "stop_to_stop_time": s.stop_to_stop_time,
        }
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            pd.DataFrame([row]).to_csv(path, index=False)
        rows.append(row)
    table = pd.DataFrame(rows, columns=["course", "solved", "optimal_time", "optimal_total", "stop_to_stop_time"])
    table["solved"] = table["solved"].astype(bool)
    table["course"] = [c.name for c in courses]  # a cached file keeps the name it was written with
    return table


def course_suite(
    policies: Mapping[str, CoursePolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    n_random: int = 200,
    seed: int = 0,
    delays: Sequence[float] = COURSE_DELAYS,
    *,
    hold: float = HOLD,
    time_limit: float = COURSE_TIME_LIMIT,
    eps: float = COURSE_EPS,
    K: int = 81,
    cache: Path | str | None = "default",
    progress: bool = False,
    named: bool = True,
) -> pd.DataFrame:
    """One row per (policy, delay, course); columns in the module docstring, plus ``policy``, ``delay``,
    ``kind`` (``named`` or ``random``) and ``eps`` (the expert's weight used for the gap).

    ``K``: the expert's nodes per phase; ``cache``: the expert cache folder ("default":
    :func:`~evaluate.workspace.cache_dir`, None: no cache); ``named=False`` flies the random
    courses only. A policy named ``"DiffG&C"`` in ``policies`` is the comparison (give it a
    course-flying factory such as ``DiffGCCourse``); otherwise :class:`DiffGCCourse` is.
    """
    if not policies:
        raise ValueError("course_suite needs at least one policy factory")
    delays = tuple(float(d) for d in delays)
    if not delays or not all(math.isfinite(d) and d >= 0 for d in delays):
        raise ValueError(f"delays must be a non-empty sequence of finite numbers >= 0 s, got {delays!r}")
    courses = suite_courses(n_random, seed, config, named)
    named_names = set(NAMED_COURSES)
    optimum: dict[float, pd.DataFrame] = {}
    tables = []
    for delay in delays:
        cfg = _flight_config(config, delay, hold, time_limit)
        diffgc: pd.DataFrame | None = None
        for name, make in {**policies, **({} if DIFFGC in policies else {DIFFGC: None})}.items():
            policy = DiffGCCourse(cfg) if make is None else make(cfg)
            flown = fly_courses(policy, cfg, courses)
            if name == DIFFGC:
                diffgc = flown
            if make is None:
                continue  # DiffG&C flown only as the comparison
            own = getattr(policy, "eps", None)
            weight = float(eps if own is None else own)
            if weight not in optimum:
                optimum[weight] = course_optimum(courses, weight, K, config, cache, progress)
            opt = optimum[weight]
            flown.insert(0, "policy", name)
            flown.insert(1, "delay", delay)
            flown.insert(3, "kind", ["named" if c in named_names else "random" for c in flown["course"]])
            flown["eps"] = weight
            for col in ("optimal_time", "optimal_total", "stop_to_stop_time"):
                flown[col] = opt[col].to_numpy()
            flown["gap"] = flown["course_time"] / flown["optimal_time"] - 1.0
            tables.append(flown)
        assert diffgc is not None  # DiffG&C is always flown, as a policy or as the comparison
        for table in tables:
            if table["delay"].iloc[0] == delay:
                mine, theirs = table["course_time"].to_numpy(), diffgc["course_time"].to_numpy()
                table["diffgc_time"] = theirs
                table["faster_than_diffgc"] = (~np.isnan(mine)) & (np.isnan(theirs) | (mine < theirs))
    return pd.concat(tables, ignore_index=True)


def course_summary(results: pd.DataFrame) -> pd.DataFrame:
    """Per (policy, delay, kind): ``courses``, ``completion`` (%), mean ``course_time``, mean and max ``gap`` (%,
    completed courses), and ``faster_than_diffgc`` (% of courses)."""
    grouped = results.groupby(["policy", "delay", "kind"], sort=False)
    return pd.DataFrame(
        {
            "courses": grouped.size(),
            "completion": 100.0 * grouped["completed"].mean(),
            "course_time": grouped["course_time"].mean(),
            "gap_mean": 100.0 * grouped["gap"].mean(),
            "gap_max": 100.0 * grouped["gap"].max(),
            "faster_than_diffgc": 100.0 * grouped["faster_than_diffgc"].mean(),
        }
    ).reset_index()
