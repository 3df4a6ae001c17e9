"""The paper's optimal-control problem (section II.B) on the generic transcription.

    minimise   (1 - eps) tf + eps * integral_0^tf (u1^2 + u2^2) dt
    subject to x' = f(x, u)  (quad2d_env.dynamics, parameters from QuadParams)
               0 <= u1, u2 <= 1,   x(0) = x0,   x(tf) = 0

The state is relative to the target, so the target is the origin.

A :class:`FinalCondition` generalises the end for consecutive manoeuvres (the
paper's closing remark): ``x(tf) = [0, 0, vx_f, vz_f, 0, 0]``, and with
``free_attitude`` the final pitch and rate are left free (the next manoeuvre
starts at once, from whatever attitude this one ends in). The default, at rest
with zero attitude, takes exactly today's code path (``final=None``).
:func:`solve_one` is the public entry point: it solves one problem from several
starts (:mod:`expert.multistart`), each through the retry ladder of :mod:`expert.retry`,
and returns the cheapest verified solution as an :class:`ExpertResult`.

A solution counts only if IPOPT reports success **and** :func:`verify`
passes: the transcription's piecewise-linear controls, sampled at the middle
of each control period, are flown open loop through the environment's own
:class:`~quad2d_env.simulator.Simulator` (RK4, ``config.substeps`` substeps,
control period ``h / m <= config.dt`` with ``h`` the segment length, so the
periods tile the segments) and the final state must lie within
:class:`Tolerance` of the target: by default the environment's arrival
criterion (``arrival_radius``, ``arrival_speed``) and 0.05 rad, 0.1 rad/s.
Open loop the drone is unstable, so this is a strict check: controls that
do not match the dynamics miss by metres; the benchmark reports the misses.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike

from quad2d_env.config import Quad2DConfig, QuadParams
from quad2d_env.dynamics import casadi_dynamics
from quad2d_env.simulator import Simulator

from .multistart import DEFAULT_AGREE, DEFAULT_MIN_STARTS, resolve_starts, solve_starts
from .transcription import OCP, Guess, HermiteSimpson, HSSolution

__all__ = [
    "Tolerance",
    "Verification",
    "verify",
    "QuadrotorOCP",
    "ExpertResult",
    "solve_one",
    "get_ocp",
    "WARM_OPTIONS",
    "DEFAULT_TF_BOUNDS",
    "FinalCondition",
    "REST",
    "OCP_VERSION",
    "solver_inputs",
]

OCP_VERSION = 3
"""The version of the expert's problem and solve: bump it whenever a change can move an answer
(the problem, the transcription, the starts tried, the verification), so that every cache and
shipped table keyed on it (:mod:`evaluate.expert_cache`) is solved again instead of read.
1: the first start of the retry ladder that verified; 2: several starts, the cheapest
verified kept (:mod:`expert.multistart`), here and in the course OCP; 3: the straight start
among the defaults (a course's legs, solved without a library, are multi-start too)."""

DEFAULT_TF_BOUNDS = (0.01, 30.0)
"""Final-time bounds, s: the paper's box needs ~1.4 to ~12 s."""

COLD_OPTIONS: dict[str, Any] = {"ipopt.tol": 1e-7, "ipopt.max_iter": 400}
"""IPOPT options for a guess without multipliers (merged over ``IPOPT_DEFAULTS``)."""

WARM_OPTIONS: dict[str, Any] = {
    "ipopt.tol": 1e-7,
    "ipopt.max_iter": 400,
    # A primal-dual warm start near the solution: start at a small barrier parameter
    # and keep the given point instead of pushing it away from the bounds.
    "ipopt.warm_start_init_point": "yes",
    "ipopt.mu_init": 1e-4,
}
"""IPOPT options for a guess with multipliers (a warm start from a solved neighbour)."""


@dataclass(frozen=True)
class Tolerance:
    """How close re-integration must land to the target (absolute values).

    ``None`` takes the environment's own arrival criterion from the config
    (``arrival_radius``, ``arrival_speed``: 0.1 m and 0.1 m/s by default).
    """

    position: float | None = None
    """Distance to the target, m."""
    speed: float | None = None
    """Speed, m/s."""
    angle: float = 0.05
    """|theta|, rad."""
    rate: float = 0.1
    """|q|, rad/s."""

    def resolve(self, config: Quad2DConfig) -> Tolerance:
        """This tolerance with the config's arrival criterion filled in."""
        return Tolerance(
            config.arrival_radius if self.position is None else float(self.position),
            config.arrival_speed if self.speed is None else float(self.speed),
            float(self.angle),
            float(self.rate),
        )


@dataclass(frozen=True)
class Verification:
    """The outcome of :func:`verify`."""

    ok: bool
    miss_position: float
    miss_speed: float
    miss_angle: float
    miss_rate: float
    dt: float
    """The control period used, s."""

    def describe(self) -> str:
        return (
            f"re-integration missed the target by {self.miss_position:.3g} m, "
            f"{self.miss_speed:.3g} m/s, {self.miss_angle:.3g} rad, {self.miss_rate:.3g} rad/s"
        )


@dataclass(frozen=True)
class FinalCondition:
    """What the trajectory must end in, relative to the target.

    The position is always the target; the velocity is ``velocity``; the pitch
    and pitch rate are zero, or free with ``free_attitude``.
    """

    velocity: tuple[float, float] = (0.0, 0.0)
    """Final velocity ``(vx_f, vz_f)``, m/s."""
    free_attitude: bool = False
    """Leave the final pitch and pitch rate free."""

    def __post_init__(self) -> None:
        arr = np.asarray(self.velocity, dtype=float).ravel() if _is_numeric(self.velocity) else None
        if arr is None or arr.shape != (2,):
            raise ValueError(f"final velocity must be two numbers (vx_f, vz_f), got {self.velocity!r}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"final velocity must be finite, got {arr.tolist()}")
        if not isinstance(self.free_attitude, (bool, np.bool_)):
            raise ValueError(f"free_attitude must be True or False, got {self.free_attitude!r}")
        object.__setattr__(self, "velocity", (float(arr[0]), float(arr[1])))
        object.__setattr__(self, "free_attitude", bool(self.free_attitude))

    @property
    def is_rest(self) -> bool:
        """The paper's end: at rest, level, not rotating."""
        return self.velocity == (0.0, 0.0) and not self.free_attitude

    @property
    def xf(self) -> np.ndarray:
        """The final state imposed (pitch and rate: zero, which only shapes guesses when free)."""
        return np.array([0.0, 0.0, self.velocity[0], self.velocity[1], 0.0, 0.0])

    @property
    def free_indices(self) -> tuple[int, ...]:
        return (4, 5) if self.free_attitude else ()


def _is_numeric(v: Any) -> bool:
    try:
        np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


REST = FinalCondition()
"""The paper's final condition (and the default)."""


def _final(final: FinalCondition | None) -> FinalCondition | None:
    """None for the paper's end (today's code path), else ``final``."""
    if final is None:
        return None
    if not isinstance(final, FinalCondition):
        raise ValueError(f"final must be a FinalCondition, got {type(final).__name__}")
    return None if final.is_rest else final


_DEFAULT_CONFIG = Quad2DConfig()
_IDEAL: list = [None, None]  # (config, its ideal version): verify() is called with the same config


def solver_inputs(config: Quad2DConfig) -> dict[str, Any]:
    """What the expert reads of ``config``: the physics, the verification's control period and
    substeps, the arrival criterion and the flight box (the course OCP's bounds). A cache of
    expert answers keys on these; the other fields (delay, lag, rewards, hold, ...) reach no solve."""
    return {
        "params": dataclasses.asdict(config.params),
        "dt": config.dt,
        "substeps": config.substeps,
        "arrival_radius": config.arrival_radius,
        "arrival_speed": config.arrival_speed,
        "flight_box": config.flight_box,
    }


def _check_config(config: Quad2DConfig) -> Quad2DConfig:
    # Re-integration must use ideal actuation: the optimal control problem has no delay or lag.
    if _IDEAL[0] is config:
        return _IDEAL[1]
    big = 1e6
    ideal = dataclasses.replace(
        config,
        delay=0.0,
        motor_time_constant=0.0,
        throttle_limits=(0.0, 1.0),
        flight_box=(big, big),
        max_pitch=big,
        max_episode_time=big,
        param_noise={},
        target=(0.0, 0.0),
    )
    _IDEAL[:] = [config, ideal]
    return ideal


def verify(
    sol: HSSolution,
    config: Quad2DConfig | None = None,
    tolerance: Tolerance | None = None,
    max_dt: float | None = None,
    final: FinalCondition | None = None,
) -> Verification:
    """Fly the solution's controls open loop through the environment's simulator.

    Each segment of length ``h`` is split into ``m = ceil(h / max_dt)`` control
    periods (``max_dt`` defaults to ``config.dt``); in each the simulator
    holds the transcription's control at the period's midpoint, and integrates
    with ``config.substeps`` RK4 steps. Delay, motor lag and randomisation are
    switched off: the optimal-control problem has none.

    The misses are measured from ``final`` (default: rest at the target): the
    speed miss is ``|v - v_f|``; with ``free_attitude`` the pitch and rate misses
    are from the solution's own final pitch and rate.
    """
    cfg = _check_config(_DEFAULT_CONFIG if config is None else config)
    tolerance = (Tolerance() if tolerance is None else tolerance).resolve(cfg)
    max_dt = cfg.dt if max_dt is None else float(max_dt)
    assert tolerance.position is not None and tolerance.speed is not None  # filled in by resolve()
    if not np.all(np.isfinite(sol.x)) or not np.isfinite(sol.tf) or sol.tf <= 0:
        return Verification(False, math.inf, math.inf, math.inf, math.inf, math.nan)
    h = sol.tf / (sol.K - 1)
    m = max(1, math.ceil(h / max_dt - 1e-9))
    dt = h / m
    sim = Simulator(dataclasses.replace(cfg, dt=dt), 1)
    sim.reset(0, sol.x[0], np.zeros(2))
    controls = np.ascontiguousarray(sol.control_at((np.arange((sol.K - 1) * m) + 0.5) * dt))
    for u in controls:
        sim.step(u)
    e = sim.states[0]
    final = _final(final)
    if final is not None:
        goal = final.xf
        if final.free_attitude:
            goal[4:] = sol.x[-1, 4:]
        e = e - goal
    if not np.all(np.isfinite(e)):
        return Verification(False, math.inf, math.inf, math.inf, math.inf, dt)
    miss = (float(np.hypot(e[0], e[1])), float(np.hypot(e[2], e[3])), abs(float(e[4])), abs(float(e[5])))
    ok = (
        miss[0] <= tolerance.position
        and miss[1] <= tolerance.speed
        and miss[2] <= tolerance.angle
        and miss[3] <= tolerance.rate
    )
    return Verification(ok, *miss, dt=dt)


class QuadrotorOCP:
    """The paper's problem transcribed once for given physics and ``K``.

    Two NLP solvers share the transcription: one tuned for a guess without
    multipliers (cold), one for a primal-dual warm start (see :data:`WARM_OPTIONS`).

    Args:
        params: physical parameters (default: the paper's, from ``QuadParams``).
        K: Hermite-Simpson nodes (the paper: 81).
        tf_bounds: default final-time bounds, s.
        options: extra IPOPT options for both solvers.
    """

    def __init__(
        self,
        params: QuadParams | None = None,
        K: int = 81,
        tf_bounds: tuple[float, float] = DEFAULT_TF_BOUNDS,
        options: dict[str, Any] | None = None,
    ) -> None:
        self.params = QuadParams() if params is None else params
        if not isinstance(self.params, QuadParams):
            raise ValueError(f"params must be a QuadParams, got {type(self.params).__name__}")
        self.K = K
        ocp = OCP(
            dynamics=casadi_dynamics(self.params),
            lagrange=lambda x, u, p: p[0] * (u[0] ** 2 + u[1] ** 2),
            mayer=lambda tf, xf, p: (1 - p[0]) * tf,
            u_bounds=([0.0, 0.0], [1.0, 1.0]),
            tf_bounds=tf_bounds,
            n_params=1,
        )
        extra = dict(options or {})
        self.cold = HermiteSimpson(ocp, K=K, control="linear", options={**COLD_OPTIONS, **extra})
        self.warm = HermiteSimpson(ocp, K=K, control="linear", options={**WARM_OPTIONS, **extra})
        self.tf_bounds = self.cold.tf_bounds
        self.rollouts: dict[tuple[bytes, float], Guess] = {}
        """PD flights computed beforehand, by (initial state bytes, max_time): see :mod:`expert.pd_rollouts`."""

    @property
    def hover(self) -> float:
        return self.params.hover_throttle

    def tf_guess(self, x0: ArrayLike) -> float:
        """A rough final time from distance and speed (a fit over the paper's box)."""
        x0 = np.asarray(x0, float)
        return float(1.35 + 0.19 * np.hypot(x0[0], x0[1]) + 0.14 * np.hypot(x0[2], x0[3]))

    def straight_line(self, x0: ArrayLike, tf: float | None = None, final: FinalCondition | None = None) -> Guess:
        """States on the straight line to the target (to ``final.xf``), hover throttle."""
        tf = self.tf_guess(x0) if tf is None else tf
        final = _final(final)
        xf = np.zeros(6) if final is None else final.xf
        return self.cold.linear_guess(x0, xf, tf, [self.hover, self.hover])

    def pd_rollout(self, x0: ArrayLike, max_time: float = 15.0, final: FinalCondition | None = None) -> Guess:
        """A dynamically feasible guess: fly the cascaded PD controller from ``x0`` to the target.

        The flight (env control period, the env's simulator) is resampled onto the
        grid; its duration, longer than the optimum, is the guess of ``tf``. The PD
        controller stops at the target; for another ``final`` the velocity error at
        the end is blended in linearly over the flight (no longer feasible, but close).
        """
        guess = self._pd_rollout(x0, max_time)
        final = _final(final)
        if final is not None:
            s = np.linspace(0.0, 1.0, self.K)[:, None]
            guess.x[:, 2:4] += s * (final.xf[2:4] - guess.x[-1, 2:4])
        return guess

    def _pd_rollout(self, x0: ArrayLike, max_time: float) -> Guess:
        # A flight computed beforehand with others (expert.pd_rollouts, batched: the same numbers) is used once.
        cached = self.rollouts.pop((np.asarray(x0, float).tobytes(), float(max_time)), None)
        if cached is not None:
            return cached
        from policies.cascaded_pd import CascadedPD

        cfg = _rollout_config(self.params)
        pd = CascadedPD(self.params)
        sim = Simulator(cfg, 1)
        sim.reset(0, np.asarray(x0, float), np.zeros(2))
        xs, us = [np.asarray(x0, float)], []
        for _ in range(int(max_time / cfg.dt)):
            u = np.ascontiguousarray(pd(xs[-1]), dtype=float)
            sim.step(u)
            s = sim.states[0]
            us.append(u)
            xs.append(s)
            if not np.all(np.isfinite(s)) or (np.hypot(s[0], s[1]) < 0.05 and np.hypot(s[2], s[3]) < 0.05):
                break
        return rollout_guess(np.array(xs), np.array(us), cfg.dt, self.K)

    def solve(
        self,
        x0: ArrayLike,
        eps: float,
        guess: Guess | None = None,
        tf_bounds: tuple[float, float] | None = None,
        final: FinalCondition | None = None,
    ) -> HSSolution:
        """One IPOPT solve (no retries, no verification) to ``final`` (default: at rest)."""
        final = _final(final)
        guess = self.straight_line(x0, final=final) if guess is None else guess
        tr = self.warm if guess.lam_g is not None else self.cold
        if final is None:
            return tr.solve(x0, np.zeros(6), [eps], guess=guess, tf_bounds=tf_bounds)
        return tr.solve(x0, final.xf, [eps], guess=guess, tf_bounds=tf_bounds, free_final=final.free_indices)


def rollout_guess(xs: np.ndarray, us: np.ndarray, dt: float, K: int) -> Guess:
    """A flight's states ``(n + 1, 6)`` and controls ``(n, 2)`` every ``dt`` resampled onto ``K`` nodes."""
    u = np.concatenate([us, us[-1:]])
    T = max((len(xs) - 1) * dt, dt)
    t, tn = np.linspace(0.0, T, len(xs)), np.linspace(0.0, T, K)
    interp = lambda y: np.stack([np.interp(tn, t, y[:, c]) for c in range(y.shape[1])], axis=1)  # noqa: E731
    return Guess(tf=T, x=interp(xs), u=interp(u))


def _rollout_config(params: QuadParams) -> Quad2DConfig:
    return Quad2DConfig(params=params, flight_box=(1e3, 1e3), max_pitch=1e3)


_OCP_CACHE: dict[tuple, QuadrotorOCP] = {}


def get_ocp(params: QuadParams | None = None, K: int = 81) -> QuadrotorOCP:
    """A :class:`QuadrotorOCP` built once per process for ``(params, K)``."""
    params = QuadParams() if params is None else params
    key = (params, int(K))
    if key not in _OCP_CACHE:
        _OCP_CACHE[key] = QuadrotorOCP(params, K=int(K))
    return _OCP_CACHE[key]


@dataclass(frozen=True)
class ExpertResult:
    """One solved (or failed) problem; arrays are empty when no solution was accepted."""

    x0: np.ndarray
    eps: float
    K: int
    t: np.ndarray
    """Node times ``(K,)``, s."""
    x: np.ndarray
    """States at the nodes ``(K, 6)``."""
    u: np.ndarray
    """Controls at the nodes ``(K, 2)``."""
    x_mid: np.ndarray
    """States at the segment midpoints ``(K - 1, 6)``."""
    u_mid: np.ndarray
    """Controls at the segment midpoints ``(K - 1, 2)`` (piecewise linear: the node mean)."""
    tf: float
    cost: float
    success: bool
    """IPOPT succeeded and the re-integration check passed."""
    status: str
    """IPOPT's status of the accepted (or last) attempt."""
    rung: str
    """The retry-ladder rung that produced the accepted solution ('' if none)."""
    cause: str | None
    """Why the problem failed (None on success)."""
    iterations: int
    """IPOPT iterations of the accepted (or last) attempt."""
    total_iterations: int
    """IPOPT iterations over all attempts."""
    solve_time: float
    """Seconds inside IPOPT over all attempts."""
    wall_time: float
    """Seconds for the whole call (guesses, solves, verification)."""
    attempts: tuple = ()
    """Every :class:`~expert.retry.Attempt` in order."""
    verification: Verification | None = None
    solution: HSSolution | None = field(default=None, repr=False)
    final: FinalCondition = REST
    """The final condition solved for (relative to the target)."""
    start: str = ""
    """The start whose solution won (:data:`expert.multistart.START_NAMES`, ``fallback``; '' if none)."""
    cost_spread: float = math.nan
    """(max J - min J) / min J over the verified starts (0: one start or all agreed; NaN: none verified)."""
    starts_tried: tuple = ()
    """Every :class:`~expert.multistart.StartOutcome` run, in order (failed ones too, never used)."""

    @property
    def t_mid(self) -> np.ndarray:
        return (self.t[:-1] + self.t[1:]) / 2

    def control_at(self, t: np.ndarray | float) -> np.ndarray:
        """The accepted solution's (piecewise-linear) control at times ``t``."""
        if self.solution is None:
            raise ValueError("no accepted solution")
        return self.solution.control_at(t)


def _check_eps(eps: float) -> float:
    try:
        value = float(eps)
    except (TypeError, ValueError):
        raise ValueError(f"eps must be a number in [0, 1], got {eps!r}") from None
    if not (0.0 <= value <= 1.0):
        raise ValueError(f"eps must lie in [0, 1], got {eps!r}")
    return value


def check_initial_state(x0: ArrayLike, box: Sequence[Sequence[float]] | None = None) -> np.ndarray:
    """``x0`` as a float array, or ``ValueError`` naming what is wrong with it."""
    arr = np.asarray(x0, dtype=float).ravel()
    if arr.shape != (6,):
        raise ValueError(f"initial state must have 6 entries [x, z, vx, vz, theta, q], got shape {np.shape(x0)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"initial state must be finite, got {arr.tolist()}")
    if box is not None:
        b = np.asarray(box, dtype=float)
        outside = np.flatnonzero((arr < b[:, 0]) | (arr > b[:, 1]))
        if outside.size:
            from quad2d_env.dynamics import STATE_NAMES

            names = ", ".join(f"{STATE_NAMES[i]}={arr[i]:.4g} not in [{b[i, 0]:.4g}, {b[i, 1]:.4g}]" for i in outside)
            raise ValueError(f"initial state outside the box: {names}")
    return arr


def solve_one(
    x0: ArrayLike,
    eps: float,
    K: int = 81,
    *,
    params: QuadParams | None = None,
    config: Quad2DConfig | None = None,
    guess: Guess | None = None,
    library: Any = None,
    tf_bounds: tuple[float, float] | None = None,
    retry: bool = True,
    tolerance: Tolerance | None = None,
    box: Sequence[Sequence[float]] | None = None,
    rungs: Sequence[str] | None = None,
    final_velocity: ArrayLike | None = None,
    free_attitude: bool = False,
    starts: str | Sequence[str] | None = None,
    agree: float | None = DEFAULT_AGREE,
    min_starts: int = DEFAULT_MIN_STARTS,
) -> ExpertResult:
    """Solve the paper's problem from relative state ``x0`` with weight ``eps``.

    Args:
        x0: initial state relative to the target ``[x, z, vx, vz, theta, q]``.
        eps: the cost's power weight in [0, 1] (the paper: 0.2 and 0.5).
        K: Hermite-Simpson nodes.
        params: physics (default ``config.params``, else the paper's).
        config: environment configuration used for verification (default ``Quad2DConfig()``).
        guess: an initial guess tried first (e.g. a shifted previous solution).
        library: a :class:`~expert.warmstart.SolutionLibrary` of solved neighbours.
        tf_bounds: final-time bounds, s (default :data:`DEFAULT_TF_BOUNDS`).
        retry: go down the retry ladder when the first attempt fails.
        tolerance: how close re-integration must land (default: the config's arrival criterion).
        box: if given, ``x0`` must lie inside these ``(low, high)`` bounds.
        rungs: try only these retry-ladder rungs (see :data:`expert.retry.RUNGS`).
        final_velocity: ``(vx_f, vz_f)`` to arrive with, m/s (default: at rest).
        free_attitude: leave the final pitch and pitch rate free.
        starts: the starts to try, in order, keeping the cheapest verified solution: names from
            :data:`expert.multistart.START_NAMES`, a preset (``"single"``: the nearest neighbour
            alone) or ``"a,b"``. Default: ``nearest, mirror, cold, straight, neighbour2, neighbour3``
            (:data:`~expert.multistart.DEFAULT_STARTS`; without a library ``cold`` and ``straight``),
            or ``given`` alone when a ``guess`` is given. Ignored with ``rungs`` (one ladder).
        agree: after ``min_starts`` starts, stop once the cheapest verified start is matched
            within this relative J by another (None: try every start).
        min_starts: starts always run before the early stop (the first three by default).

    Raises:
        ValueError: ``K`` < 3, ``x0`` not 6 finite numbers (or outside ``box``), ``eps``
            outside [0, 1], ``tf_bounds`` not ``0 < tf_min <= tf_max < inf``,
            ``final_velocity`` not two finite numbers.
    """
    from .retry import solve_with_ladder

    start = time.perf_counter()
    if isinstance(K, bool) or not isinstance(K, (int, np.integer)) or K < 3:
        raise ValueError(f"solve_one: K (Hermite-Simpson nodes) must be an integer >= 3, got {K!r}")
    x0 = check_initial_state(x0, box)
    eps = _check_eps(eps)
    # FinalCondition checks the pair and stores it as a tuple of two floats
    velocity = (0.0, 0.0) if final_velocity is None else cast("tuple[float, float]", final_velocity)
    final = FinalCondition(velocity, free_attitude)
    config = Quad2DConfig() if config is None else config
    params = config.params if params is None else params
    if tf_bounds is not None:
        lo, hi = (float(v) for v in tf_bounds)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"tf_bounds must satisfy 0 < tf_min <= tf_max < inf, got {tf_bounds!r}")
        tf_bounds = (lo, hi)
    ocp = get_ocp(params, K)
    # final=None for the paper's end: the ladder and verify run exactly as before final conditions existed.
    fin = _final(final)
    extra: dict[str, Any] = {} if fin is None else {"final": fin}
    ladder: dict[str, Any] = dict(guess=guess, library=library, tf_bounds=tf_bounds, retry=retry, **extra)
    verifier = lambda s: verify(s, config, tolerance, **extra)  # noqa: E731
    if rungs is not None:  # one ladder, as before multi-start
        outcome: Any = solve_with_ladder(ocp, x0, eps, rungs=rungs, verifier=verifier, **ladder)
    else:
        chosen = resolve_starts(starts, guess)
        outcome = solve_starts(
            ocp, x0, eps, starts=chosen, agree=agree, min_starts=min_starts, verifier=verifier, **ladder
        )
    return _expert_result(outcome, x0, eps, int(K), final, start)


def _expert_result(
    outcome: Any, x0: np.ndarray, eps: float, K: int, final: FinalCondition, start: float
) -> ExpertResult:
    """The :class:`ExpertResult` of a ladder's or a multi-start's outcome (``start``: when the call began)."""
    sol, ver = outcome.solution, outcome.verification
    attempts = tuple(outcome.attempts)
    last = attempts[-1] if attempts else None
    tried = tuple(getattr(outcome, "starts", ()))
    common: dict[str, Any] = dict(
        x0=x0,
        eps=eps,
        K=K,
        attempts=attempts,
        cause=outcome.cause,
        final=final,
        starts_tried=tried,
        cost_spread=outcome.cost_spread if tried else (0.0 if sol is not None else math.nan),
        total_iterations=sum(a.iterations for a in attempts),
        solve_time=sum(a.solve_time for a in attempts),
        wall_time=time.perf_counter() - start,
    )
    if sol is None:
        empty = np.empty((0,))
        return ExpertResult(
            t=empty,
            x=empty.reshape(0, 6),
            u=empty.reshape(0, 2),
            x_mid=empty.reshape(0, 6),
            u_mid=empty.reshape(0, 2),
            tf=math.nan,
            cost=math.nan,
            success=False,
            status=last.status if last else "not_run",
            rung="",
            iterations=last.iterations if last else 0,
            verification=ver,
            **common,
        )
    return ExpertResult(
        t=sol.t,
        x=sol.x,
        u=sol.u,
        x_mid=sol.x_mid,
        u_mid=sol.u_mid,
        tf=sol.tf,
        cost=sol.cost,
        success=True,
        status=sol.status,
        rung=outcome.rung,
        start=getattr(outcome, "start", ""),
        iterations=sol.iterations,
        verification=ver,
        solution=sol,
        **common,
    )
