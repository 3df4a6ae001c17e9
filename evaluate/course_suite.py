"""The "course" suite: policies flying ``Quad2DWaypoints-v0`` courses, against the optimum and DiffG&C.

For each policy factory ``make(config) -> policy`` and each delay (0 and 18 ms by
default), every course is flown once, all courses of a (policy, delay) together in
one :class:`~quad2d_env.course_episode.CourseEpisodes` batch: the named courses
(:data:`~quad2d_env.courses.NAMED_COURSES`) and ``n_random`` random ones,
``random_course(seed + i)`` for ``i < n_random`` (deterministic per seed). A policy
that flies whole courses reads each drone's course and waypoint from the episodes' info
(``reads_info``, :mod:`policies.course_tracking`); one that does not but has
``set_courses`` is told the courses after ``reset()``; any other policy just gets the
observations.

Per row (policy, delay, course):

* ``completed``: every gate passed in order, then held at the final stop for ``hold``
  seconds (:data:`~evaluate.suites.HOLD`, 2 s, as every suite) without failing;
* ``course_time``: the environment's ``course_time``, the first arrival at the final stop
  (defined in :mod:`quad2d_env.course_episode`), completed courses only, s;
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

The expert's times go through :mod:`evaluate.expert_cache`, as the box suite's do: one cache
file per course, keyed on its start, waypoints in order and radius, eps, K and everything the
expert reads, so a new random course costs one solve (seconds), a rerun none. On a cache miss
the shipped optimum is read where it holds the key (``evaluate/reference_times/``
:data:`SHIPPED_OPTIMUM`: eps 0.2, K 81, gates within their radius, the named courses and random
seeds 0-199, written by ``python -m evaluate.course_suite --write-optimum``), content-hashed
and spot-checked against the expert on first use; a course it does not hold is solved and cached.

The flights are cells of (policy, delay, :data:`CHUNK` courses) run in ``workers`` processes
(:func:`evaluate.cells.run_cells`, BLAS on one thread: a batch of 200 drones on a
multi-threaded BLAS ran the G&CNet's forward 15 times slower on 2 busy cores); the
courses are split the same way whatever ``workers`` is, so the tables do not depend on it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from policies.diffgc_course import DiffGCCourse
from quad2d_env.config import Quad2DConfig
from quad2d_env.course_episode import CourseEpisodes
from quad2d_env.courses import NAMED_COURSES, Course, random_course

from .cells import Cell, default_workers, run_cells
from .expert_cache import SHIPPED_FOLDER, ExpertTable, item_key, lookup, write_shipped
from .rollout import CourseFlight, fly_loop
from .suites import HOLD, with_hold
from .workspace import cache_dir, require_repository

__all__ = [
    "COURSE_DELAYS",
    "COURSE_EPS",
    "COURSE_TIME_LIMIT",
    "course_suite",
    "course_summary",
    "suite_courses",
    "fly_courses",
    "course_optimum",
    "write_optimum",
    "course_keys",
    "SHIPPED_OPTIMUM",
]

COURSE_DELAYS = (0.0, 0.018)
"""The suite's actuation delays, s."""
COURSE_EPS = 0.2
"""The expert's power weight for policies that state none (DiffG&C): the shipped G&CNets' lowest."""
COURSE_TIME_LIMIT = 90.0
"""Simulated seconds per course before the hold (the default 20 s is short for DiffG&C on long courses)."""
DIFFGC = "DiffG&C"
CHUNK = 25
"""Courses per flight cell (the batch one process flies)."""
SHIPPED_OPTIMUM = "course_optimum_eps0.2_K81.csv"
"""The shipped optimum in ``evaluate/reference_times`` (see the module docstring)."""
SHIPPED_N = 200
"""Random courses (seeds 0 ..) in the shipped optimum, after the named ones."""
_OPTIMUM_COLUMNS = ["course", "solved", "optimal_time", "optimal_total", "stop_to_stop_time"]


CoursePolicyFactory = Callable[[Quad2DConfig], object]
"""A config to a course-flying policy: ``act(obs)`` on ``Quad2DWaypoints-v0`` observations, or
``act(obs, info)`` where it ``reads_info``, with ``set_courses(courses)`` and ``reset(index)`` where
it has them (see :func:`fly_courses`)."""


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


def fly_courses(
    policy,
    config: Quad2DConfig,
    courses: Sequence[Course],
    on_step: Callable[[int, CourseEpisodes, np.ndarray], None] | None = None,
) -> pd.DataFrame:
    """Fly ``policy`` once over every course in one batch; one row per course.

    The flight loop is the target task's (:func:`evaluate.rollout.fly_loop`), with the course
    task's part (:class:`evaluate.rollout.CourseFlight`).
    Columns: ``course``, ``completed``, ``gates_passed``, ``failed``, ``course_time``
    (the episode's first arrival at the final stop, nan unless completed) and ``end_time``
    (the episode's end: with ``terminate_on_arrival``, a completed course's ``completion_time``).
    A finished drone's later observations are its last one, frozen (the policy's rows
    stay finite; their actions are not used), and so is its waypoint in the info a policy
    that ``reads_info`` is given (:func:`policies.course_tracking.course_act`). ``on_step(step, episodes, live)``, if given,
    is called before each control step with the batch and the mask of drones still flying
    (DAgger reads the visited states there: ``train.course_dagger``).
    """
    flight = fly_loop(CourseFlight(config, courses), policy, on_step)
    return pd.DataFrame(
        {
            "course": [c.name for c in flight.courses],
            "completed": flight.completed,
            "gates_passed": flight.gates,
            "failed": flight.failed,
            "course_time": np.where(flight.completed, flight.course_time, np.nan),
            "end_time": flight.end,
        }
    )


def course_keys(courses: Sequence[Course], eps: float, K: int, config: Quad2DConfig) -> list[str]:
    """The cache key of each course's optimum (:func:`evaluate.expert_cache.item_key`): its start, waypoints
    in order and radius, eps, K, and everything the expert reads (not its name)."""
    settings = {"eps": float(eps), "K": int(K), "gates": True}
    return [
        item_key("course_optimum", config, settings, {"start": c.start, "waypoints": c.gates, "radius": c.radius})
        for c in courses
    ]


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


def _solve_row(course: Course, eps: float, K: int, config: Quad2DConfig) -> dict:
    """The expert's row for one course (see :func:`course_optimum`)."""
    from expert.course_ocp import solve_course_of

    s = solve_course_of(course, eps, K, config=config)
    return {
        "course": course.name,
        "solved": bool(s.success),
        "optimal_time": _optimal_arrival(s, config) if s.success else math.nan,
        "optimal_total": s.total_time,
        "stop_to_stop_time": s.stop_to_stop_time,
    }


def _solve_rows(courses: Sequence[Course], eps: float, K: int, config: Quad2DConfig) -> list[dict]:
    return [_solve_row(c, eps, K, config) for c in courses]


def _optimum_table(eps: float, K: int, config: Quad2DConfig) -> ExpertTable:
    return ExpertTable(
        kind="course_optimum",
        columns=tuple(_OPTIMUM_COLUMNS),
        solve=functools.partial(_solve_rows, eps=eps, K=K, config=config),
        numbers=("solved", "optimal_time", "optimal_total", "stop_to_stop_time"),
        desc=f"course optimum (eps={eps:g})",
    )


def course_optimum(
    courses: Sequence[Course],
    eps: float,
    K: int = 81,
    config: Quad2DConfig = Quad2DConfig(),
    cache: Path | str | None = "default",
    progress: bool = False,
    *,
    shipped: bool = True,
    workers: int = 1,
    backend: str = "local",
    ray_address: str | None = None,
) -> pd.DataFrame:
    """The multi-phase expert per course: ``course``, ``optimal_time`` (first arrival), ``optimal_total`` (at rest),
    ``stop_to_stop_time`` (nan where it failed), ``solved`` and the row's ``source``.

    Read from the cache (one file per course), else from the shipped optimum (``shipped=False``:
    never), else solved (in ``workers`` processes, or on Ray: ``backend``, ``ray_address``, as
    :class:`expert.executor.Executor`) and cached; see the module docstring.
    """
    courses = list(courses)
    folder = None if cache is None else (cache_dir() if cache == "default" else Path(cache))
    names = [SHIPPED_OPTIMUM] if shipped else []
    keys = course_keys(courses, eps, K, config)
    optimum = _optimum_table(float(eps), int(K), config)
    table = lookup(optimum, courses, keys, folder, names, workers, progress, backend=backend, ray_address=ray_address)
    table["solved"] = table["solved"].astype(bool)
    table["course"] = [c.name for c in courses]  # the key ignores the name: a stored row keeps the one it was made with
    return table


def write_optimum(
    n_random: int = SHIPPED_N,
    seed: int = 0,
    eps: float = COURSE_EPS,
    K: int = 81,
    workers: int = 1,
    **where: Any,
) -> Path:
    """Solve the named courses and ``random_course(seed + i)``, ``i < n_random``, afresh (no cache, no shipped
    file) and write them as the shipped optimum (:data:`SHIPPED_OPTIMUM` for the defaults); returns its path.
    ``where``: :func:`course_optimum`'s ``backend`` and ``ray_address``."""
    config = Quad2DConfig()
    courses = suite_courses(n_random, seed, config)
    table = course_optimum(courses, eps, K, config, cache=None, progress=True, shipped=False, workers=workers, **where)
    table = table.drop(columns="source")
    table.insert(1, "key", course_keys(courses, eps, K, config))
    table.insert(2, "eps", eps)
    table.insert(3, "K", K)
    folder = require_repository("python -m evaluate.course_suite --write-optimum") / "evaluate" / SHIPPED_FOLDER
    name = SHIPPED_OPTIMUM if (eps, K) == (COURSE_EPS, 81) else f"course_optimum_eps{eps:g}_K{K}.csv"
    return write_shipped(folder / name, table)


def _fly_cell(make: CoursePolicyFactory, config: Quad2DConfig, courses: list[Course]) -> tuple[pd.DataFrame, object]:
    """One flight cell: the policy ``make(config)`` over ``courses``, and its ``eps`` (None if it has none)."""
    policy = make(config)
    return fly_courses(policy, config, courses), getattr(policy, "eps", None)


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
    workers: int = 1,
    backend: str = "local",
    ray_address: str | None = None,
) -> pd.DataFrame:
    """One row per (policy, delay, course); columns in the module docstring, plus ``policy``, ``delay``,
    ``kind`` (``named`` or ``random``) and ``eps`` (the expert's weight used for the gap).

    ``K``: the expert's nodes per phase; ``cache``: the expert cache folder ("default":
    :func:`~evaluate.workspace.cache_dir`, None: no cache); ``named=False`` flies the random
    courses only; ``workers``: processes flying the cells and solving the expert's misses, or with
    ``backend="ray"`` Ray's CPUs (``ray_address``: a cluster's; the tables depend on neither). A policy named ``"DiffG&C"`` in ``policies`` is the comparison
    (give it a course-flying factory such as ``DiffGCCourse``); otherwise :class:`DiffGCCourse` is.
    """
    from threadpoolctl import threadpool_limits

    if not policies:
        raise ValueError("course_suite needs at least one policy factory")
    delays = tuple(float(d) for d in delays)
    if not delays or not all(math.isfinite(d) and d >= 0 for d in delays):
        raise ValueError(f"delays must be a non-empty sequence of finite numbers >= 0 s, got {delays!r}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    courses = suite_courses(n_random, seed, config, named)
    if not courses:
        raise ValueError("course_suite needs at least one course (named=False and n_random=0 give none)")
    chunks = [courses[i : i + CHUNK] for i in range(0, len(courses), CHUNK)]
    flown_by: dict[str, Callable[[Quad2DConfig], Any]] = {**policies}  # run_cells types a factory loosely
    flown_by.setdefault(DIFFGC, lambda cfg: DiffGCCourse(cfg))  # the comparison, flown whether or not asked for
    cells = [
        Cell(name, _fly_cell, (_flight_config(config, delay, hold, time_limit), chunk), len(chunk) * cost)
        for delay in delays
        for name, cost in ((name, 20 if name == DIFFGC else 1) for name in flown_by)  # DiffG&C plans for long
        for chunk in chunks
    ]
    with threadpool_limits(1):  # small matrices, one batch per process: one BLAS thread (see the module docstring)
        out = run_cells(cells, flown_by, workers, progress=progress, backend=backend, ray_address=ray_address)
    named_names = set(NAMED_COURSES)
    optimum: dict[float, pd.DataFrame] = {}
    tables = []
    parts = iter(out)
    for delay in delays:
        flights, weights = _gathered(parts, flown_by, len(chunks), eps)
        for name in policies:
            weight = weights[name]
            if weight not in optimum:
                optimum[weight] = course_optimum(
                    courses,
                    weight,
                    K,
                    config,
                    cache,
                    progress,
                    workers=workers,
                    backend=backend,
                    ray_address=ray_address,
                )
            tables.append(_compared(flights[name], name, delay, weight, optimum[weight], flights[DIFFGC], named_names))
    return pd.concat(tables, ignore_index=True)


def _gathered(
    parts, flown_by: Mapping[str, object], n_chunks: int, eps: float
) -> tuple[dict[str, pd.DataFrame], dict[str, float]]:
    """One delay's flights per policy, its chunks' tables joined, and the expert weight of each (its own
    ``eps``, else the suite's), read from the cells' results ``parts`` in their order: policy, chunk."""
    flights: dict[str, pd.DataFrame] = {}
    weights: dict[str, float] = {}
    for name in flown_by:
        cell = [next(parts) for _ in range(n_chunks)]
        flights[name] = pd.concat([flown for flown, _ in cell], ignore_index=True)
        own = cell[0][1]
        weights[name] = float(eps if own is None else own)
    return flights, weights


def _compared(
    flown: pd.DataFrame,
    name: str,
    delay: float,
    weight: float,
    opt: pd.DataFrame,
    diffgc: pd.DataFrame,
    named_names: set[str],
) -> pd.DataFrame:
    """``flown`` (one policy at one delay) with the suite's columns: policy, delay, kind, eps, the optimum,
    the gap and the comparison with DiffG&C (see the module docstring)."""
    flown.insert(0, "policy", name)
    flown.insert(1, "delay", delay)
    flown.insert(3, "kind", ["named" if c in named_names else "random" for c in flown["course"]])
    flown["eps"] = weight
    for col in ("optimal_time", "optimal_total", "stop_to_stop_time"):
        flown[col] = opt[col].to_numpy()
    flown["gap"] = flown["course_time"] / flown["optimal_time"] - 1.0
    mine, theirs = flown["course_time"].to_numpy(), diffgc["course_time"].to_numpy()
    flown["diffgc_time"] = theirs
    flown["faster_than_diffgc"] = (~np.isnan(mine)) & (np.isnan(theirs) | (mine < theirs))
    return flown


def course_summary(results: pd.DataFrame) -> pd.DataFrame:
    """Per (policy, delay, kind): ``courses``, ``completion`` (%), mean ``course_time``, mean, median and max ``gap``
    (%, completed courses), and ``faster_than_diffgc`` (% of courses)."""
    grouped = results.groupby(["policy", "delay", "kind"], sort=False)
    return pd.DataFrame(
        {
            "courses": grouped.size(),
            "completion": 100.0 * grouped["completed"].mean(),
            "course_time": grouped["course_time"].mean(),
            "gap_mean": 100.0 * grouped["gap"].mean(),
            "gap_median": 100.0 * grouped["gap"].median(),
            "gap_max": 100.0 * grouped["gap"].max(),
            "faster_than_diffgc": 100.0 * grouped["faster_than_diffgc"].mean(),
        }
    ).reset_index()


def main(argv: list[str] | None = None) -> Path:
    """``python -m evaluate.course_suite --write-optimum [--n-random 200] [--workers N] [--backend ray]``:
    the shipped optimum."""
    import argparse
    import time

    from expert.executor import add_backend_arguments

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument(
        "--write-optimum",
        action="store_true",
        required=True,
        help=f"solve the named and random courses afresh and write evaluate/reference_times/{SHIPPED_OPTIMUM}",
    )
    parser.add_argument("--n-random", type=int, default=SHIPPED_N, help="random courses, seeds 0 .. (%(default)s)")
    parser.add_argument("--workers", type=int, default=default_workers(), help="solving processes (%(default)s)")
    add_backend_arguments(parser)
    args = parser.parse_args(argv)
    if args.n_random < 0 or args.workers < 1:
        parser.error("--n-random must be >= 0 and --workers >= 1")
    start = time.perf_counter()
    path = write_optimum(args.n_random, workers=args.workers, backend=args.backend, ray_address=args.ray_address)
    print(f"wrote {path} ({len(NAMED_COURSES) + args.n_random} courses) in {time.perf_counter() - start:.0f} s")
    return path


if __name__ == "__main__":
    main()
