"""The leaderboard's course section: the course suite run for the board (:func:`run_course_suite`) and
LEADERBOARD.md's generated Courses section (:func:`course_section`, between :data:`COURSE_BEGIN` and
:data:`COURSE_END`)."""

from __future__ import annotations

import datetime as dt
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from quad2d_env.config import Quad2DConfig

from .machine import machine_line
from .suites import HOLD

__all__ = ["COURSE_BEGIN", "COURSE_END", "course_section", "run_course_suite"]

COURSE_BEGIN = "<!-- course_suite:begin -->"
COURSE_END = "<!-- course_suite:end -->"
"""The markers of LEADERBOARD.md's generated Courses section (``--suites course --write``)."""


def _cell(value: float, digits: int = 2) -> str:
    return "" if not np.isfinite(value) else f"{value:.{digits}f}"


def _named_rows(results: pd.DataFrame, policies: list[str]) -> list[dict]:
    """The named courses' table: one row per course, delay and controller."""
    rows = []
    named = results[results.kind == "named"].set_index(["course", "delay", "policy"])
    for course in dict.fromkeys(named.index.get_level_values("course")):
        for delay in sorted(set(results.delay)):
            for policy in policies:
                if (course, delay, policy) not in named.index:
                    continue
                r = named.loc[(course, delay, policy)]
                rows.append(
                    {
                        "course": course,
                        "delay [ms]": f"{1000 * delay:g}",
                        "controller": policy,
                        "completed": "yes" if r.completed else "no",
                        "course time [s]": _cell(r.course_time),
                        "optimum [s]": _cell(r.optimal_time),
                        "gap %": _cell(100 * r.gap, 1),
                        "DiffG&C [s]": _cell(r.diffgc_time),
                    }
                )
    return rows


def _random_rows(random: pd.DataFrame) -> list[dict]:
    """The random courses' table: one row per controller and delay."""
    rows = []
    for (policy, delay), g in random.groupby(["policy", "delay"], sort=False):
        gaps = 100.0 * g.gap.dropna()
        rows.append(
            {
                "controller": policy,
                "delay [ms]": f"{1000 * delay:g}",
                "courses": len(g),
                "completed %": _cell(100.0 * g.completed.mean(), 1),
                "mean course time [s]": _cell(g.course_time.mean()),
                "mean gap %": _cell(gaps.mean() if len(gaps) else np.nan, 1),
                "median gap %": _cell(gaps.median() if len(gaps) else np.nan, 1),
                "max gap %": _cell(gaps.max() if len(gaps) else np.nan, 1),
                "faster than DiffG&C %": _cell(100.0 * g.faster_than_diffgc.mean(), 1),
            }
        )
    return rows


def course_section(results: pd.DataFrame, command: str, seed: int, out: Path, seconds: float, workers: int) -> str:
    """LEADERBOARD.md's Courses section from :func:`evaluate.course_suite.course_suite`'s table."""
    from .course_suite import COURSE_EPS, COURSE_TIME_LIMIT, SHIPPED_OPTIMUM

    stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "unknown"
    policies = list(dict.fromkeys(results.policy))
    random = results[results.kind == "random"]
    n_random = random.course.nunique()
    seeds = f"seeds {seed}-{seed + n_random - 1}" if n_random else "none"
    named_rows = _named_rows(results, policies)
    random_rows = _random_rows(random)
    lines = [
        "## Courses (consecutive manoeuvres)",
        "",
        f"Produced {stamp} on {machine_line()} by `{command}` (seed {seed}; per-course tables in"
        f" `{out}/course.csv` and `course_summary.csv`; the suite took {seconds:.0f} s with {workers} worker"
        f"{'s' if workers != 1 else ''}, load average {load} at its end). Do not edit by hand: the rest of this"
        " file is the default run's.",
        "",
        f"Controllers: `evaluate.registry.course_factories` ({', '.join(policies)}). Courses: the named ones"
        f" (`quad2d_env.courses.NAMED_COURSES`) and {n_random} random ones (`random_course`, {seeds}) on"
        " `Quad2DWaypoints-v0`, at 0 and 18 ms actuation delay. Completed: every gate passed in order, then"
        f" held at the final stop for 2 s without failing, within {COURSE_TIME_LIMIT:g} s + 2 s. Course time:"
        " the first arrival at the final stop (0.1 m, 0.1 m/s). Optimum: the multi-phase expert's first arrival"
        f" (`expert.course_ocp.solve_course_of`, eps {COURSE_EPS:g} or the controller's own, K 81, gates"
        f" within their radius; shipped as `evaluate/reference_times/{SHIPPED_OPTIMUM}`). Gap: course time"
        " over the optimum minus one (completed courses). Faster than DiffG&C: completed where DiffG&C did"
        " not, or both did and it arrived first.",
        "",
        "Named courses:",
        "",
        pd.DataFrame(named_rows).to_markdown(
            index=False, disable_numparse=True, colalign=["left", "right", "left"] + ["right"] * 5
        )
        if named_rows
        else "(none flown)",
        "",
        f"{n_random} random courses:",
        "",
        pd.DataFrame(random_rows).to_markdown(index=False, disable_numparse=True, colalign=["left"] + ["right"] * 8)
        if random_rows
        else "(none flown)",
    ]
    return "\n".join(lines)


def run_course_suite(
    out: Path,
    factories: Mapping[str, Callable],
    n_random: int,
    seed: int,
    workers: int = 1,
    hold: float = HOLD,
    backend: str = "local",
    ray_address: str | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame, float]:
    """The course suite (:mod:`evaluate.course_suite`) for the course-flying controllers ``factories``
    (:func:`~evaluate.registry.course_factories`), each course held ``hold`` s at its final stop; prints and
    writes ``course.csv`` (one row per policy, delay and course) and ``course_summary.csv``; ``backend``
    and ``ray_address``: where it runs, as :func:`~evaluate.course_suite.course_suite`'s.
    Returns the per-course table, the summary and the seconds it took."""
    from .course_suite import course_suite, course_summary

    print(f"course suite: {list(factories)} on the named courses and {n_random} random ones, hold {hold:g} s")
    start = time.perf_counter()
    results = course_suite(
        factories,
        Quad2DConfig(),
        n_random=n_random,
        seed=seed,
        hold=hold,
        progress=True,
        workers=workers,
        backend=backend,
        ray_address=ray_address,
    )
    seconds = time.perf_counter() - start
    print(f"  course suite in {seconds:.1f} s with {workers} worker{'s' if workers != 1 else ''}")
    summary = course_summary(results)
    results.to_csv(out / "course.csv", index=False)
    summary.to_csv(out / "course_summary.csv", index=False)
    named = results[results.kind == "named"].pivot_table(
        index=["policy", "delay"], columns="course", values="course_time", sort=False
    )
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(summary.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
        print("\nCourse time [s] on the named courses:\n" + named.to_string(float_format=lambda v: f"{v:.2f}"))
    return results, summary, seconds
