"""The retry ladder: what is tried, in order, before a problem is recorded as a failure.

Every rung is one IPOPT solve; a rung succeeds only if IPOPT reports success
**and** the re-integration check passes. The first success is returned; if no
rung succeeds the problem is a failure (recorded with its cause, never as data).

============================  ============================================================
rung                          initial guess
============================  ============================================================
``given``                     the caller's guess (e.g. the policy's shifted previous plan)
``neighbour``                 tail of the nearest solved trajectory in the library,
                              primal and dual (Bellman: the tail of an optimal
                              trajectory is optimal from its state)
``pd_rollout``                the flight of the cascaded PD controller (``policies.cascaded_pd``)
                              from x0, resampled: dynamically feasible, tf = its duration
``straight_line``             straight line to the target, hover throttle, tf from a fit
``straight_line_short``       the same with 0.6 x that tf
``straight_line_long``        the same with 1.7 x that tf
``eps_continuation``          solve the smoother problem eps' = max(eps, 0.5) + 0.3 (capped
                              at 1) from the PD flight, then step eps' -> eps warm-started
                              from each previous solution (primal and dual)
``velocity_continuation``     only for a final velocity: solve to zero final velocity from the PD
                              flight, then step the final velocity up in quarters to the one
                              asked for, warm-started from each previous solution
``neighbour_2`` ..            tails of the 2nd and 3rd nearest library trajectories
============================  ============================================================

Rungs that do not apply (no guess, no library) are skipped; ``rungs=`` restricts
the ladder to the named ones (in this order).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .transcription import Guess, HSSolution
from .warmstart import Trajectory, tail_guess

__all__ = ["Attempt", "LadderOutcome", "solve_with_ladder", "RUNGS"]

RUNGS = (
    "given",
    "neighbour",
    "pd_rollout",
    "straight_line",
    "straight_line_short",
    "straight_line_long",
    "eps_continuation",
    "velocity_continuation",
    "neighbour_2",
    "neighbour_3",
)
VELOCITY_STEPS = (0.0, 0.25, 0.5, 0.75, 1.0)
"""Fractions of the final velocity solved in turn by the ``velocity_continuation`` rung."""


@dataclass(frozen=True)
class Attempt:
    """One rung tried: IPOPT's status and effort, and the verification outcome."""

    rung: str
    status: str
    iterations: int
    solve_time: float
    solver_ok: bool
    verified: bool
    detail: str = ""
    start: str = ""
    """The multi-start start it belongs to (:mod:`expert.multistart`; '' for a bare ladder)."""


@dataclass
class LadderOutcome:
    solution: HSSolution | None
    verification: Any
    rung: str
    cause: str | None
    attempts: list[Attempt] = field(default_factory=list)


def _continuation_eps(eps: float) -> list[float]:
    easy = min(1.0, max(eps, 0.5) + 0.3)
    mid = (easy + eps) / 2
    return [easy, mid, eps] if easy - eps > 0.35 else [easy, eps]


def solve_with_ladder(
    ocp: Any,
    x0: np.ndarray,
    eps: float,
    *,
    guess: Guess | None = None,
    library: Any = None,
    tf_bounds: tuple[float, float] | None = None,
    retry: bool = True,
    verifier: Callable[[HSSolution], Any],
    rungs: Sequence[str] | None = None,
    final: Any = None,
) -> LadderOutcome:
    """Go down :data:`RUNGS` until one passes IPOPT and ``verifier``.

    ``ocp`` is a :class:`~expert.quadrotor_ocp.QuadrotorOCP`; ``verifier(sol)``
    returns an object with ``ok`` and ``describe()``. ``retry=False`` tries only
    the first applicable rung; ``rungs`` names the rungs to try. ``final`` (a
    :class:`~expert.quadrotor_ocp.FinalCondition`, None: at rest) goes to every
    solve and guess; library tails are bent to end in it.
    """
    if rungs is not None:
        unknown = set(rungs) - set(RUNGS)
        if unknown:
            raise ValueError(f"unknown rung(s) {sorted(unknown)}; known: {RUNGS}")
    attempts: list[Attempt] = []
    # Only a non-default final condition is passed on: the default calls stay what they were.
    fk: dict[str, Any] = {} if final is None else {"final": final}
    lk: dict[str, Any] = {} if final is None else {"xf": final.xf}
    last_verification = None
    bad_verification = None

    def run(rung: str, make: Callable[[], Iterator[tuple]]) -> HSSolution | None:
        """Run a rung: a chain of (eps, guess[, final]) solves, each warm-started from the previous."""
        nonlocal last_verification, bad_verification
        prev: HSSolution | None = None
        iters, secs = 0, 0.0
        try:
            for e, g, *step in make():
                # A step's own final condition (velocity continuation), else the problem's.
                sk, sl = (fk, lk) if not step else ({"final": step[0]}, {"xf": step[0].xf})
                if g is None:  # continue from the previous step's solution
                    assert prev is not None, "a chain starts with a guess"
                    g = tail_guess(Trajectory.from_solution(prev), 0.0, x0, ocp.K, **sl)
                if not (np.isfinite(g.tf) and np.all(np.isfinite(g.x)) and np.all(np.isfinite(g.u))):
                    attempts.append(Attempt(rung, "invalid_guess: non-finite values", iters, secs, False, False))
                    return None
                sol = ocp.solve(x0, e, guess=g, tf_bounds=tf_bounds, **sk)
                iters += sol.iterations
                secs += sol.solve_time
                if not sol.success:
                    attempts.append(Attempt(rung, sol.status, iters, secs, False, False))
                    return None
                prev = sol
        except Exception as exc:  # a broken guess must not end the ladder
            attempts.append(Attempt(rung, f"exception: {type(exc).__name__}: {exc}", iters, secs, False, False))
            return None
        assert prev is not None, "a rung is at least one solve"
        ver = verifier(prev)
        last_verification = ver
        attempts.append(Attempt(rung, prev.status, iters, secs, True, bool(ver.ok), "" if ver.ok else ver.describe()))
        if not ver.ok:
            bad_verification = ver
            return None
        return prev

    def single(g_fn: Callable[[], Guess]) -> Callable[[], Iterator[tuple[float, Guess | None]]]:
        def make():
            yield eps, g_fn()

        return make

    def continuation():
        chain = _continuation_eps(eps)
        yield chain[0], ocp.pd_rollout(x0, **fk)
        for e in chain[1:]:
            yield e, None

    def velocity_continuation():
        v = np.asarray(final.velocity)
        for j, f in enumerate(VELOCITY_STEPS):
            step = type(final)(tuple(f * v), final.free_attitude)
            yield eps, ocp.pd_rollout(x0, final=step) if j == 0 else None, step

    ladder: list[tuple[str, Callable]] = []
    if guess is not None:
        ladder.append(("given", single(lambda: guess)))
    if library is not None:
        ladder.append(("neighbour", single(lambda: library.guess(x0, ocp.K, rank=0, **lk))))
    if retry or not ladder or rungs is not None:
        ladder.append(("pd_rollout", single(lambda: ocp.pd_rollout(x0, **fk))))
    if retry or rungs is not None:
        tf0 = ocp.tf_guess(x0)
        ladder += [
            ("straight_line", single(lambda: ocp.straight_line(x0, tf0, **fk))),
            ("straight_line_short", single(lambda: ocp.straight_line(x0, 0.6 * tf0, **fk))),
            ("straight_line_long", single(lambda: ocp.straight_line(x0, 1.7 * tf0, **fk))),
            ("eps_continuation", continuation),
        ]
        if final is not None:
            ladder.append(("velocity_continuation", velocity_continuation))
        if library is not None:

            def neighbour(r: int) -> Callable[[], Guess]:
                return lambda: library.guess(x0, ocp.K, rank=r, **lk)

            ladder += [(f"neighbour_{r + 1}", single(neighbour(r))) for r in (1, 2) if len(library) > r]
    if rungs is not None:
        by_name = dict(ladder)
        ladder = [(name, by_name[name]) for name in rungs if name in by_name]
    for name, make in ladder:
        sol = run(name, make)
        if sol is not None:
            return LadderOutcome(sol, last_verification, name, None, attempts)
    if bad_verification is not None:
        cause = f"verification: {bad_verification.describe()}"
    else:
        cause = f"solver: {attempts[-1].status}" if attempts else "solver: not run"
    return LadderOutcome(None, last_verification, "", cause, attempts)
