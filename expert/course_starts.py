"""The warm starts of the multi-phase course problem, and the choice among them.

As the single-target expert (:mod:`expert.multistart`), :func:`~expert.course_ocp.solve_course`
solves the course from several starts and keeps the cheapest verified solution:

=================  ===============================================================================
start              initial guess of the multi-phase NLP
=================  ===============================================================================
``stop_to_stop``   every leg solved by :func:`~expert.quadrotor_ocp.solve_one` at rest at each
                   waypoint, concatenated (also gives ``stop_to_stop_time``)
``straight_line``  positions on the polyline, each leg at its straight-line speed, hover throttle
``straight_short`` the same in 0.6 x the time (a faster course)
``straight_long``  the same in 1.7 x the time
``mirror``         the mirrored course (x, vx, theta, q change sign, u1 and u2 swap) from its own
                   stop-to-stop legs, solved and mirrored back: a solution of the course with the
                   same J. Only with a ``library`` for the legs: without one the legs, the
                   straight line and IPOPT are mirror-symmetric, so it would repeat ``stop_to_stop``
=================  ===============================================================================

Every start run is recorded (:class:`~expert.multistart.StartOutcome`, ``rung`` the start);
one whose solve fails or whose re-simulation misses is never used; a solution no cheaper than
the best verified one so far is not re-simulated (it cannot win). Once the two cheapest
agree within ``agree`` (relative J) the remaining starts are skipped.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .multistart import TIE_RTOL, StartOutcome, starts_agree
from .retry import Attempt

__all__ = [
    "COURSE_START_NAMES",
    "DEFAULT_COURSE_STARTS",
    "parse_course_starts",
    "mirror_course",
    "course_solver",
    "run_starts",
]

COURSE_START_NAMES = ("stop_to_stop", "straight_line", "straight_short", "straight_long", "mirror")
DEFAULT_COURSE_STARTS = ("stop_to_stop", "straight_line", "mirror", "straight_short", "straight_long")
"""The course starts tried by default, in this order (``mirror`` only with a library)."""
STRAIGHT_SCALES = {"straight_line": 1.0, "straight_short": 0.6, "straight_long": 1.7}
"""Time scale of each straight-line start (the single problem's ladder uses the same)."""
_MIRROR = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, -1.0])


def parse_course_starts(value: str | Sequence[str] | None) -> tuple[str, ...]:
    """Course starts from ``"a,b"`` or a sequence (None: :data:`DEFAULT_COURSE_STARTS`); ``ValueError`` if unknown."""
    if value is None:
        return DEFAULT_COURSE_STARTS
    names = tuple(s.strip() for s in value.split(",") if s.strip()) if isinstance(value, str) else tuple(value)
    if not names or any(n not in COURSE_START_NAMES for n in names) or len(set(names)) != len(names):
        raise ValueError(f"course starts must be distinct names from {list(COURSE_START_NAMES)}, got {value!r}")
    return names


def mirror_course(start: np.ndarray, waypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mirror image of a course: the start state mirrored, each waypoint's x negated."""
    return np.asarray(start, float) * _MIRROR, np.asarray(waypoints, float) * [-1.0, 1.0]


def mirror_decision(T: np.ndarray, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mirror image of the NLP's blocks: phase times kept, states mirrored, u1 and u2 swapped."""
    return np.array(T), X * _MIRROR, np.ascontiguousarray(U[..., ::-1])


def straight_guess(nlp: Any, start: np.ndarray, wp: np.ndarray, scale: float = 1.0) -> tuple:
    """Positions on the polyline, each leg flown at constant speed in ``scale`` x the fitted time, hover throttle."""
    points = np.vstack([start[:2], wp])
    S = nlp.K - 1
    T = np.empty(nlp.n)
    X = np.zeros((nlp.M, nlp.nx))
    X[0] = start
    s = np.linspace(0.0, 1.0, nlp.K)[1:, None]
    for i in range(nlp.n):
        d = points[i + 1] - points[i]
        T[i] = scale * (1.35 + 0.19 * float(np.hypot(*d)))  # the single problem's fit, at rest
        X[i * S + 1 : (i + 1) * S + 1, :2] = points[i] + s * d
        X[i * S + 1 : (i + 1) * S + 1, 2:4] = d / T[i]
    X[-1] = [wp[-1, 0], wp[-1, 1], 0.0, 0.0, 0.0, 0.0]
    return T, X, np.full((nlp.n, nlp.K, nlp.nu), nlp.hover)


def legs_guess(nlp: Any, legs: Sequence[Any], wp: np.ndarray) -> tuple:
    """The stop-to-stop legs (relative to each waypoint) concatenated in absolute coordinates."""
    S = nlp.K - 1
    X = np.empty((nlp.M, nlp.nx))
    for i, leg in enumerate(legs):
        X[i * S : (i + 1) * S + 1] = leg.x + np.array([wp[i, 0], wp[i, 1], 0.0, 0.0, 0.0, 0.0])
    return np.array([leg.tf for leg in legs]), X, np.stack([leg.u for leg in legs])


Solve = Callable[[str], tuple[Attempt, float, Any]]
"""``solve(name) -> (attempt, J or NaN, candidate or None)``; ``candidate`` is verified lazily by ``check``."""


def run_starts(
    names: Sequence[str], solve: Solve, check: Callable[[Any], tuple[bool, str]], agree: float | None
) -> tuple[Any, str, list[StartOutcome], list[Attempt]]:
    """Run the starts in order: ``(winning candidate or None, its name, every outcome, every attempt)``.

    ``solve(name)`` runs IPOPT from start ``name``; ``check(candidate)`` re-simulates it
    (``(ok, why not)``), called only for a solution cheaper than the winner so far.
    """
    best, best_cost, best_name = None, math.inf, ""
    outcomes: list[StartOutcome] = []
    attempts: list[Attempt] = []
    for name in names:
        t0 = time.perf_counter()
        attempt, cost, cand = solve(name)
        verified: bool | None = False
        if cand is not None and cost < best_cost - TIE_RTOL * abs(best_cost if math.isfinite(best_cost) else 0):
            ok, why = check(cand)
            verified = ok
            attempt = Attempt(name, attempt.status, attempt.iterations, attempt.solve_time, True, ok, why, name)
            if ok:
                best, best_cost, best_name = cand, cost, name
        elif cand is not None:
            verified = None  # no cheaper than the winner: it cannot win
        attempts.append(attempt)
        outcomes.append(
            StartOutcome(
                name=name,
                cost=cost if cand is not None else math.nan,
                tf=float(np.sum(cand[0])) if cand is not None else math.nan,
                verified=verified,
                rung=name,
                iterations=attempt.iterations,
                solve_time=attempt.solve_time,
                wall_time=time.perf_counter() - t0,
                cause=None if verified is not False else (attempt.detail or f"solver: {attempt.status}"),
            )
        )
        if agree is not None and starts_agree(outcomes, agree):
            break
    return best, best_name, outcomes, attempts


def _ipopt(nlp: Any, name: str, w0: np.ndarray, p: np.ndarray, bounds: tuple) -> tuple[Attempt, float, Any]:
    """One multi-phase solve from ``w0``: ``(attempt, J, (T, X, U, w, status, iterations, seconds, defect))``.

    The candidate is None when IPOPT did not succeed (acceptable-level counts as a failure).
    """
    lbw, ubw, lbg, ubg = bounds
    t0 = time.perf_counter()
    out = nlp.solver(x0=np.clip(w0, lbw, ubw), p=p, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
    elapsed = time.perf_counter() - t0
    stats = nlp.solver.stats()
    status, it = str(stats.get("return_status", "unknown")), int(stats.get("iter_count", -1))
    w = np.asarray(out["x"]).ravel()
    ok = bool(stats.get("success", False)) and status != "Solved_To_Acceptable_Level" and np.all(np.isfinite(w))
    if not ok:
        return Attempt(name, status, it, elapsed, False, False, start=name), math.nan, None
    T, X, U = nlp.unpack(w)
    U = np.clip(U, *nlp.u_bounds)  # IPOPT may relax bounds by ~1e-8
    defect = float(np.max(np.abs(np.asarray(out["g"]).ravel()[: nlp.n_defect])))
    return (
        Attempt(name, status, it, elapsed, True, False, start=name),
        float(out["f"]),
        (T, X, U, w, status, it, elapsed, defect),
    )


def course_solver(
    nlp: Any, start: np.ndarray, wp: np.ndarray, eps: float, radius: float, box: np.ndarray, legs: Callable
) -> Callable[[str], tuple[Attempt, float, Any]]:
    """``solve(start name)``: the multi-phase NLP from that start (see :mod:`expert.course_starts`)."""
    p = np.concatenate([[eps], wp.ravel()])
    bounds = nlp.bounds(start, wp, radius, box)

    def solve(name: str) -> tuple[Attempt, float, Any]:
        if name == "mirror":  # the mirrored course from its own legs, mirrored back
            start_m, wp_m = mirror_course(start, wp)
            legs_m = legs(start_m, wp_m)
            if not all(leg.success for leg in legs_m):
                return (
                    Attempt(name, "a leg of the mirrored course failed", 0, 0.0, False, False, start=name),
                    math.nan,
                    None,
                )
            w0 = nlp.pack(*legs_guess(nlp, legs_m, wp_m))
            p_m = np.concatenate([[eps], wp_m.ravel()])
            attempt, cost, cand = _ipopt(nlp, name, w0, p_m, nlp.bounds(start_m, wp_m, radius, box))
            if cand is not None:
                T, X, U = mirror_decision(*cand[:3])
                cand = (T, X, U, nlp.pack(T, X, U), *cand[4:])
            return attempt, cost, cand
        if name == "stop_to_stop":
            guess = legs_guess(nlp, legs(start, wp), wp)
        else:
            guess = straight_guess(nlp, start, wp, STRAIGHT_SCALES[name])
        return _ipopt(nlp, name, nlp.pack(*guess), p, bounds)

    return solve
