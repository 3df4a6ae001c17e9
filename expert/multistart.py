"""Multi-start: one problem solved from several starts, the cheapest verified solution kept.

The paper's problem has local optima: the nearest library neighbour's tail, a good
guess nearly always, sometimes leads IPOPT into a worse one (a manoeuvre turned the
other way, a flare on the other side; 12 of 300 dataset labels were more than 0.5 %
costlier than a cold re-solve, the worst 18 %). So :func:`~expert.quadrotor_ocp.solve_one`
tries several *starts*, each an independent path to a verified solution, and keeps the
one of lowest cost ``J = (1 - eps) tf + eps * integral(u1^2 + u2^2) dt``:

==============  ==================================================================================
start           how it is solved (rungs of :mod:`expert.retry`)
==============  ==================================================================================
``given``       the caller's guess (rung ``given``)
``nearest``     the tail of the library's nearest trajectory, primal and dual (rung ``neighbour``)
``neighbour2``  the 2nd nearest distinct library trajectory (rung ``neighbour_2``)
``neighbour3``  the 3rd (rung ``neighbour_3``)
``mirror``      the mirrored problem (x, vx, theta, q and vx_f change sign, u1 and u2 swap) from the
                library's nearest neighbour of the mirrored state, mirrored back: the problem is
                mirror-symmetric, so this is a solution of the problem itself with the same J, reached
                from another part of the library
``cold``        no library: the PD flight, then straight lines and the continuation in eps (the
                ladder's rungs without a library, the first that verifies)
``straight``    no library: the straight line to the target at hover throttle, in the fitted time,
                then 0.6 and 1.7 x that time (the first that verifies)
==============  ==================================================================================

A start that does not apply (no guess; no library, or fewer trajectories than its rank;
``mirror`` needs a library, since the PD flight and the straight line are themselves
mirror-symmetric) is left out. Every start run is recorded (:class:`StartOutcome`); one
whose solve fails or whose re-simulation misses is recorded and never used.

Early stop: after the first ``min_starts`` starts that apply (:data:`DEFAULT_MIN_STARTS`:
nearest, mirror, cold), once the cheapest verified start is matched within ``agree``
(relative J) by another, the rest are skipped. Two library starts alone are not enough: they
often agree on the same worse optimum (see :data:`DEFAULT_MIN_STARTS`). ``agree=None``
tries every start. If no start gives a verified solution, the retry ladder's remaining
rungs are tried (``retry=True``), so multi-start never converges less often than the
single ladder.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .retry import RUNGS, Attempt, solve_with_ladder
from .transcription import Guess, HSSolution

__all__ = [
    "START_NAMES",
    "DEFAULT_STARTS",
    "STARTS_PRESETS",
    "DEFAULT_AGREE",
    "DEFAULT_MIN_STARTS",
    "TIE_RTOL",
    "StartOutcome",
    "MultiStartOutcome",
    "parse_starts",
    "resolve_starts",
    "mirror_state",
    "mirror_solution",
    "solve_starts",
]

START_NAMES = ("given", "nearest", "neighbour2", "neighbour3", "mirror", "cold", "straight")
DEFAULT_STARTS = ("nearest", "mirror", "cold", "straight", "neighbour2", "neighbour3")
"""The starts tried by default (in this order) when no guess is given."""
STARTS_PRESETS: dict[str, tuple[str, ...]] = {
    "default": DEFAULT_STARTS,
    "single": ("nearest",),
    "library": ("nearest", "mirror", "neighbour2", "neighbour3"),
}
"""Named sets of starts (``--starts default`` etc.); ``single`` is the single-start expert,
``library`` the warm starts alone (no cold solve)."""
DEFAULT_AGREE = 1e-4
"""Relative J within which two verified starts agree (the early stop)."""
DEFAULT_MIN_STARTS = 3
"""Starts always run before the early stop may end a problem: the library's nearest neighbour, the
mirror and the cold start. Library starts agree on the same worse optimum too often to stop at two:
measured on 300 box starts (seed 1, eps 0.2, a 4096-trajectory multi-start library), stopping once
the first two agree left 6 labels above 0.1 % of the best of five starts, always running these three
left 1 (0.36 %)."""
TIE_RTOL = 1e-6
"""A later start wins only if cheaper than the winner by more than this relative J: starts on the
same optimum differ by IPOPT's tolerance, and the earlier start (the nearer neighbour) keeps it."""

_RANK_RUNG = {"nearest": "neighbour", "neighbour2": "neighbour_2", "neighbour3": "neighbour_3"}
_COLD_RUNGS = ("pd_rollout", "straight_line", "straight_line_short", "straight_line_long", "eps_continuation")
_STRAIGHT_RUNGS = ("straight_line", "straight_line_short", "straight_line_long")
_MIRROR = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, -1.0])
"""The mirror x -> -x on the state [x, z, vx, vz, theta, q] (the controls swap)."""


@dataclass(frozen=True)
class StartOutcome:
    """One start run: its cost, and whether its solution was verified, failed, or not needed."""

    name: str
    cost: float
    """J of the start's solution (NaN if IPOPT failed on every rung the start tried)."""
    tf: float
    verified: bool | None
    """True: re-simulated and landed (a candidate); False: failed (IPOPT or the re-simulation), never used;
    None: solved but no cheaper than a verified start before it, so not re-simulated (it could not win)."""
    rung: str
    """The rung that gave the start's solution ('' if none)."""
    iterations: int
    """IPOPT iterations over the start's attempts."""
    solve_time: float
    """Seconds inside IPOPT over the start's attempts."""
    wall_time: float = math.nan
    """Seconds for the whole start (guesses, solves, re-simulation)."""
    cause: str | None = None
    """Why the start failed (None unless ``verified`` is False)."""


@dataclass
class MultiStartOutcome:
    """What :func:`solve_starts` found: the winner (or the failure) and every start run."""

    solution: HSSolution | None
    verification: Any
    rung: str
    start: str
    """The winning start ('' if none; ``fallback`` if only the remaining ladder rungs solved it)."""
    cause: str | None
    attempts: list[Attempt] = field(default_factory=list)
    starts: list[StartOutcome] = field(default_factory=list)

    @property
    def cost_spread(self) -> float:
        """(max J - min J) / min J over the starts that did not fail: 0 with one, NaN with none."""
        costs = [s.cost for s in self.starts if s.verified is not False]
        if not costs:
            return math.nan
        lo = min(costs)
        return (max(costs) - lo) / abs(lo) if lo != 0 else max(costs) - lo


@dataclass(frozen=True)
class _Unchecked:
    """The verifier's answer for a solution that cannot win: accepted by the ladder, never used."""

    ok: bool = True

    def describe(self) -> str:
        return "not re-simulated: no cheaper than a verified start"


_UNCHECKED = _Unchecked()


def parse_starts(value: str | Sequence[str]) -> tuple[str, ...]:
    """Starts from a preset name (:data:`STARTS_PRESETS`), ``"a,b,c"`` or a sequence; ``ValueError`` if unknown."""
    if isinstance(value, str):
        if value in STARTS_PRESETS:
            return STARTS_PRESETS[value]
        names = tuple(s.strip() for s in value.split(",") if s.strip())
    else:
        names = tuple(str(s) for s in value)
    unknown = [s for s in names if s not in START_NAMES]
    if unknown or not names:
        raise ValueError(
            f"starts must be a preset {sorted(STARTS_PRESETS)} or names from {list(START_NAMES)}, got {value!r}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"starts must not repeat a name, got {value!r}")
    return names


def resolve_starts(starts: str | Sequence[str] | None, guess: Guess | None) -> tuple[str, ...]:
    """The starts to try: ``starts`` parsed, or by default :data:`DEFAULT_STARTS`, or ``("given",)`` with a guess.

    A caller's guess (a receding-horizon plan shifted along) is a deliberate choice of
    optimum: by Bellman's principle it stays optimal, and a replan per control step cannot
    afford several solves; the ladder still backs it up if it fails.
    """
    if starts is None:
        return ("given",) if guess is not None else DEFAULT_STARTS
    return parse_starts(starts)


def mirror_state(x: np.ndarray) -> np.ndarray:
    """The mirror image of state(s) ``x (..., 6)``: x, vx, theta and q change sign."""
    return np.asarray(x, dtype=float) * _MIRROR


def mirror_solution(sol: HSSolution) -> HSSolution:
    """The mirror image of a solution (states mirrored, u1 and u2 swapped, multipliers mapped alike).

    The dynamics, control bounds and cost are invariant under the mirror, so the image of
    a solution of the mirrored problem is a solution of the problem with the same J.
    """
    K = sol.K
    lam_g, lam_x = sol.lam_g, sol.lam_x
    if lam_g is not None and lam_g.size == (K - 1) * 6:
        lam_g = (lam_g.reshape(K - 1, 6) * _MIRROR).ravel()  # defects are in state order, segment-major
    if lam_x is not None and lam_x.size == 1 + K * 8:
        lam_x = np.concatenate(
            [
                lam_x[:1],
                (lam_x[1 : 1 + K * 6].reshape(K, 6) * _MIRROR).ravel(),
                lam_x[1 + K * 6 :].reshape(K, 2)[:, ::-1].ravel(),
            ]
        )
    return dataclasses.replace(
        sol,
        x=sol.x * _MIRROR,
        u=np.ascontiguousarray(sol.u[:, ::-1]),
        x_mid=sol.x_mid * _MIRROR,
        u_mid=np.ascontiguousarray(sol.u_mid[:, ::-1]),
        lam_g=lam_g,
        lam_x=lam_x,
    )


def _mirror_final(final: Any) -> Any:
    if final is None:
        return None
    vx, vz = final.velocity
    return type(final)((-vx, vz), final.free_attitude)


def _applies(name: str, guess: Guess | None, library: Any) -> bool:
    if name == "given":
        return guess is not None
    if name in ("cold", "straight"):
        return True
    if library is None:
        return False
    return name in ("nearest", "mirror") or len(library) > {"neighbour2": 1, "neighbour3": 2}[name]


def starts_agree(outcomes: list[StartOutcome], rtol: float) -> bool:
    """Whether the cheapest verified start is matched within ``rtol`` by another start that did not fail."""
    verified = [s.cost for s in outcomes if s.verified]
    if not verified:
        return False
    best = min(verified)
    others = [s.cost for s in outcomes if s.verified is not False]
    return sum(c - best <= rtol * abs(best) for c in others) >= 2


def _failure_cause(attempts: list[Attempt]) -> str:
    """As the ladder words it: the last verification miss if any solve succeeded, else the last solver status."""
    missed = [a for a in attempts if a.solver_ok and not a.verified]
    if missed:
        return f"verification: {missed[-1].detail}"
    return f"solver: {attempts[-1].status}" if attempts else "solver: not run"


def solve_starts(
    ocp: Any,
    x0: np.ndarray,
    eps: float,
    *,
    starts: Sequence[str],
    agree: float | None = DEFAULT_AGREE,
    min_starts: int = DEFAULT_MIN_STARTS,
    guess: Guess | None = None,
    library: Any = None,
    tf_bounds: tuple[float, float] | None = None,
    retry: bool = True,
    verifier: Callable[[HSSolution], Any],
    final: Any = None,
) -> MultiStartOutcome:
    """Solve from every start that applies (in order, stopping early as the module says); keep the cheapest verified.

    ``ocp``, ``verifier``, ``final`` and ``tf_bounds`` are those of
    :func:`~expert.retry.solve_with_ladder`; ``starts`` are names from :data:`START_NAMES`.
    Ties (within :data:`TIE_RTOL`) go to the earlier start; a solution no cheaper than the
    best verified one so far is not re-simulated (it cannot win). With ``retry`` and no
    verified start, the ladder's remaining rungs are tried (start ``fallback``).
    """
    if isinstance(min_starts, bool) or not isinstance(min_starts, (int, np.integer)) or min_starts < 1:
        raise ValueError(f"min_starts must be an integer >= 1, got {min_starts!r}")
    result = MultiStartOutcome(None, None, "", "", None)

    def checked(sol: HSSolution) -> Any:
        best = result.solution
        return _UNCHECKED if best is not None and sol.cost >= best.cost - TIE_RTOL * abs(best.cost) else verifier(sol)

    common = dict(tf_bounds=tf_bounds, verifier=checked, final=final)
    tried: set[str] = set()  # rungs already tried on the problem itself (the mirror's are another problem)
    for name in starts:
        if not _applies(name, guess, library):
            continue
        t0 = time.perf_counter()
        sol, out = _run_start(name, ocp, x0, eps, guess, library, retry, common)
        _record(result, name, sol, out, time.perf_counter() - t0)
        if name != "mirror":
            tried.update(a.rung for a in out.attempts)
        if agree is not None and len(result.starts) >= min_starts and starts_agree(result.starts, agree):
            break
    if result.solution is None and retry:
        remaining = [r for r in RUNGS if r not in tried]
        if remaining:
            t0 = time.perf_counter()
            out = solve_with_ladder(ocp, x0, eps, guess=guess, library=library, rungs=remaining, **common)
            if out.attempts:  # some remaining rung applied
                _record(result, "fallback", out.solution, out, time.perf_counter() - t0)
    if result.solution is None:
        result.cause = _failure_cause(result.attempts)
    return result


def _run_start(
    name: str,
    ocp: Any,
    x0: np.ndarray,
    eps: float,
    guess: Guess | None,
    library: Any,
    retry: bool,
    common: dict[str, Any],
) -> tuple[HSSolution | None, Any]:
    """One start through the ladder: ``(solution of the problem itself or None, the ladder's outcome)``."""
    if name == "mirror":
        verifier = common["verifier"]
        out = solve_with_ladder(
            ocp,
            mirror_state(x0),
            eps,
            library=library,
            rungs=["neighbour"],
            tf_bounds=common["tf_bounds"],
            final=_mirror_final(common["final"]),
            verifier=lambda s: verifier(mirror_solution(s)),  # checked as the problem's own solution
        )
        return (None if out.solution is None else mirror_solution(out.solution)), out
    if name == "given":
        out = solve_with_ladder(ocp, x0, eps, guess=guess, rungs=["given"], **common)
    elif name in ("cold", "straight"):
        rungs = list(_COLD_RUNGS if name == "cold" else _STRAIGHT_RUNGS)
        rungs += ["velocity_continuation"] if name == "cold" and common["final"] is not None else []
        out = solve_with_ladder(ocp, x0, eps, rungs=rungs if retry else rungs[:1], **common)
    else:
        out = solve_with_ladder(ocp, x0, eps, library=library, rungs=[_RANK_RUNG[name]], **common)
    return out.solution, out


def _record(result: MultiStartOutcome, name: str, sol: HSSolution | None, out: Any, seconds: float) -> None:
    """Add a start's attempts and outcome to ``result``; a verified solution cheaper than the winner replaces it."""
    unchecked = sol is not None and out.verification is _UNCHECKED
    attempts = [dataclasses.replace(a, start=name) for a in out.attempts]
    if unchecked:  # the ladder took the costlier solution as verified: say it was not re-simulated
        attempts[-1] = dataclasses.replace(attempts[-1], detail=_UNCHECKED.describe())
    result.attempts += attempts
    verified = None if unchecked else sol is not None
    result.starts.append(
        StartOutcome(
            name=name,
            cost=float(sol.cost) if sol is not None else math.nan,
            tf=float(sol.tf) if sol is not None else math.nan,
            verified=verified,
            rung=out.rung,
            iterations=sum(a.iterations for a in attempts),
            solve_time=sum(a.solve_time for a in attempts),
            wall_time=seconds,
            cause=_failure_cause(attempts) if verified is False else None,
        )
    )
    if verified:  # checked only when cheaper than the winner so far
        result.solution, result.rung, result.start = sol, out.rung, name
        result.verification = out.verification
    elif verified is False and result.solution is None and out.verification is not None:
        result.verification = out.verification  # the last miss, for the failure's record
