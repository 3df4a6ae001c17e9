"""The optimal flight through a list of waypoints, each passed at a free time (issue 24).

One phase per waypoint; phase ``i`` flies from waypoint ``i - 1`` (the start for
``i = 0``) to waypoint ``i`` in its own free time ``T_i``::

    minimise   sum_i [ (1 - eps) T_i + eps * integral over phase i of (u1^2 + u2^2) dt ]
    subject to x' = f(x, u) in every phase, 0 <= u1, u2 <= 1, x(0) = start,
               the state continuous where phases meet,
               position at the end of phase i = waypoint i        (or within gate_radius of it),
               the last phase ends at rest, level, at the last waypoint (always exactly),
               during phase i: |x - x_i| <= flight_box[0], |z - z_i| <= flight_box[1]

It is the single-target problem of :mod:`expert.quadrotor_ocp` chained: the same
cost, with the same ``eps`` homotopy between time-optimal (``eps = 0``) and
power-weighted flight, the same dynamics and control bounds from
:class:`~quad2d_env.config.QuadParams`, and the same Hermite-Simpson segment
(:func:`expert.transcription.segment_function`) on ``K`` nodes per phase. States are
shared where phases meet; each phase has its own controls (a throttle may jump at a
waypoint), so a chain of stop-to-stop legs is a feasible point of this problem and the
optimum is never costlier. The flight-box bound is the environment's failure rule of
``Quad2DWaypoints-v0`` (the drone fails further than ``flight_box`` from its next
waypoint). Coordinates are absolute; the dynamics do not depend on position.

:func:`solve_course` solves it. Warm starts, in order, until one passes IPOPT and the
verification: ``stop_to_stop`` (each leg solved by :func:`~expert.quadrotor_ocp.solve_one`,
at rest at every waypoint, concatenated; their summed time is reported as
``stop_to_stop_time``), then ``straight_line`` (positions on the polyline, hover throttle).

Verification (:func:`verify_course`) is the single problem's re-simulation, over the
whole course: the controls are flown open loop, phase after phase, through the
environment's simulator (ideal actuation, control period ``h_i / m_i <= config.dt``),
and at the end of every phase the state must lie within :class:`~expert.quadrotor_ocp.Tolerance`
of the planned pass state (position and velocity), inside the gate, and at the end within
the tolerance of rest (position, speed, pitch, rate).

Example::

    from expert.course_ocp import solve_course
    c = solve_course([0, 0, 0, 0, 0, 0], [(4, 2), (8, 0)], eps=0.2, K=31)
    c.total_time, c.phase_times, c.pass_velocities, c.stop_to_stop_time
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from quad2d_env.config import Quad2DConfig, QuadParams
from quad2d_env.simulator import Simulator

from .course_starts import course_solver, parse_course_starts, run_starts
from .multistart import DEFAULT_AGREE, StartOutcome
from .quadrotor_ocp import (
    COLD_OPTIONS,
    DEFAULT_TF_BOUNDS,
    ExpertResult,
    Tolerance,
    _check_config,
    _check_eps,
    check_initial_state,
    get_ocp,
    solve_one,
)
from .retry import Attempt
from .transcription import IPOPT_DEFAULTS, HSSolution, segment_function

__all__ = [
    "CourseSolution",
    "CourseTrajectory",
    "CourseVerification",
    "solve_course",
    "solve_course_of",
    "verify_course",
    "check_waypoints",
    "COURSE_OPTIONS",
]

COURSE_OPTIONS: dict[str, Any] = {**COLD_OPTIONS, "ipopt.max_iter": 1000}
"""IPOPT options of the multi-phase NLP: the single problem's, with more iterations (a longer problem)."""


# ---------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class CourseTrajectory:
    """The solved course: one :class:`~expert.transcription.HSSolution` per phase, absolute coordinates.

    Each phase's ``t`` starts at 0; :attr:`t` and :attr:`x` are the course's node times
    (from the start) and states with the shared junction nodes once.
    """

    phases: tuple[HSSolution, ...]

    @property
    def starts(self) -> np.ndarray:
        """The time each phase starts, s."""
        return np.concatenate([[0.0], np.cumsum([p.tf for p in self.phases])[:-1]])

    @property
    def t(self) -> np.ndarray:
        return np.concatenate([self.phases[0].t[:1]] + [t0 + p.t[1:] for t0, p in zip(self.starts, self.phases)])

    @property
    def x(self) -> np.ndarray:
        return np.concatenate([self.phases[0].x[:1]] + [p.x[1:] for p in self.phases])

    def control_at(self, t: np.ndarray | float) -> np.ndarray:
        """The planned control at course times ``t`` (a waypoint's time takes the next phase's)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        starts = self.starts
        k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.phases) - 1)
        out = np.empty((len(t), self.phases[0].u.shape[1]))
        for i, p in enumerate(self.phases):
            sel = k == i
            if np.any(sel):
                out[sel] = p.control_at(t[sel] - starts[i])
        return out


@dataclass(frozen=True)
class CourseVerification:
    """The outcome of :func:`verify_course`: the open-loop flight's misses at every waypoint."""

    ok: bool
    miss_position: np.ndarray
    """Per waypoint: distance from the planned pass position, m."""
    miss_speed: np.ndarray
    """Per waypoint: |v - planned pass velocity|, m/s."""
    gate_distance: np.ndarray
    """Per waypoint: distance of the flown pass from the waypoint itself, m."""
    miss_angle: float
    """At the end: |theta|, rad."""
    miss_rate: float
    """At the end: |q|, rad/s."""

    def describe(self) -> str:
        return (
            f"re-integration missed the planned passes by up to {np.max(self.miss_position):.3g} m and "
            f"{np.max(self.miss_speed):.3g} m/s (gate distances {np.round(self.gate_distance, 3).tolist()} m), "
            f"and ended {self.miss_angle:.3g} rad, {self.miss_rate:.3g} rad/s from level"
        )


@dataclass(frozen=True)
class CourseSolution:
    """One solved (or failed) course; on failure the times are NaN and ``trajectory`` is None."""

    start: np.ndarray
    waypoints: np.ndarray
    """``(n, 2)`` absolute positions, m."""
    eps: float
    K: int
    """Hermite-Simpson nodes per phase."""
    gate_radius: float
    """0: every waypoint passed exactly."""
    success: bool
    """IPOPT succeeded and the re-simulation verified."""
    status: str
    guess: str
    """The start whose solution won (:data:`~expert.course_starts.COURSE_START_NAMES`; '' if none)."""
    cause: str | None
    total_time: float
    """The optimal course time, s."""
    cost: float
    phase_times: np.ndarray
    """``(n,)`` s."""
    pass_times: np.ndarray
    """``(n,)`` course time at each waypoint, s."""
    pass_states: np.ndarray
    """``(n, 6)`` the planned state at each waypoint."""
    pass_velocities: np.ndarray
    """``(n, 2)`` the optimal velocity at each waypoint (the last: rest), m/s."""
    stop_to_stop_time: float
    """The summed time of the legs flown stop-to-stop (NaN if a leg failed or they were not solved), s."""
    iterations: int
    """IPOPT iterations of the multi-phase solves."""
    solve_time: float
    """Seconds inside IPOPT for the multi-phase solves."""
    wall_time: float
    """Seconds for the whole call (legs, solves, verification)."""
    attempts: tuple[Attempt, ...] = ()
    """Every warm start tried, in order (:class:`~expert.retry.Attempt`; ``rung`` names the guess)."""
    verification: CourseVerification | None = None
    trajectory: CourseTrajectory | None = field(default=None, repr=False)
    legs: tuple[ExpertResult, ...] = field(default=(), repr=False)
    """The stop-to-stop legs (relative to each waypoint, as :func:`solve_one` returns them)."""
    starts_tried: tuple[StartOutcome, ...] = ()
    """Every start run, in order (:mod:`expert.course_starts`); failed ones are never used."""
    cost_spread: float = math.nan
    """(max J - min J) / min J over the starts that did not fail (NaN if none verified)."""


# ---------------------------------------------------------------------------
# Input checks
# ---------------------------------------------------------------------------
def check_waypoints(
    start: ArrayLike, waypoints: Any, config: Quad2DConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(start, waypoints)`` as arrays, or ``ValueError`` naming what is wrong.

    ``waypoints`` must be ``(n, 2)`` finite positions, n >= 1; the start within
    ``config.flight_box`` of waypoint 0 and each waypoint within it of the one before
    (the environment fails a drone further than that from its next waypoint).
    """
    config = Quad2DConfig() if config is None else config
    start = check_initial_state(start)
    try:
        wp = np.array(waypoints, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"waypoints must be an (n, 2) array of (x, z) positions, got {waypoints!r}") from None
    if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 1:
        raise ValueError(f"waypoints must be an (n, 2) array of (x, z) positions with n >= 1, got shape {wp.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(wp), axis=1))
    if len(bad):
        raise ValueError(f"waypoint {int(bad[0])} is not finite: {wp[bad[0]].tolist()}")
    box = np.asarray(config.flight_box)
    points = np.vstack([start[:2], wp])
    legs = np.abs(np.diff(points, axis=0))
    far = np.flatnonzero(np.any(legs > box, axis=1))
    if len(far):
        k = int(far[0])
        what = "the start" if k == 0 else f"waypoint {k - 1}"
        raise ValueError(
            f"waypoint {k} at {wp[k].tolist()} is outside the flight box: further than "
            f"flight_box={config.flight_box} from {what} (|dx|, |dz| = {legs[k].round(3).tolist()})"
        )
    return start, wp


def _check_radius(gate_radius: float | None) -> float:
    if gate_radius is None:
        return 0.0
    try:
        r = float(gate_radius)
    except (TypeError, ValueError):
        r = math.nan
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"gate_radius must be None (pass exactly) or a finite number > 0 m, got {gate_radius!r}")
    return r


# ---------------------------------------------------------------------------
# The NLP
# ---------------------------------------------------------------------------
class _CourseNLP:
    """The multi-phase NLP for ``n`` phases of ``K`` nodes, built once per (params, n, K, gated).

    Decision vector ``w = [T (n), X (M x 6), U (n x K x 2)]`` with ``M = n (K - 1) + 1``
    shared nodes; parameter ``p = [eps, waypoints (2 n)]``.
    """

    def __init__(self, params: QuadParams, n: int, K: int, gated: bool) -> None:
        ocp = get_ocp(params, K).cold.ocp  # the single problem's dynamics, cost and control bounds
        assert ocp.mayer is not None and ocp.u_bounds is not None
        self.n, self.K, self.gated = n, K, gated
        nx, nu = ocp.nx, ocp.nu
        self.nx, self.nu = nx, nu
        S = K - 1
        self.M = M = n * S + 1
        seg = segment_function(ocp, "linear").map(n * S)
        w = ca.SX.sym("w", n + M * nx + n * K * nu)
        p = ca.SX.sym("p", 1 + 2 * n)
        T = w[:n]
        X = ca.reshape(w[n : n + M * nx], nx, M)
        U = ca.reshape(w[n + M * nx :], nu, n * K)
        # Segment j of phase i: nodes i S + j, i S + j + 1; controls from the phase's own block.
        ua = ca.horzcat(*[U[:, i * K : i * K + S] for i in range(n)])
        ub = ca.horzcat(*[U[:, i * K + 1 : (i + 1) * K] for i in range(n)])
        h = ca.horzcat(*[ca.repmat(T[i] / S, 1, S) for i in range(n)])
        defects, quads, Xm, _, _ = seg(X[:, :-1], X[:, 1:], ua, ub, h, p[0])
        self.midpoints = ca.Function("course_midpoints", [w, p], [Xm.T])
        J = ca.sum2(quads)
        for i in range(n):
            J = J + ocp.mayer(T[i], X[:, (i + 1) * S], p[0])
        g = [ca.vec(defects)]
        if gated:  # squared distance of each gate pass (all but the last waypoint) from its waypoint
            g += [
                (X[0, (i + 1) * S] - p[1 + 2 * i]) ** 2 + (X[1, (i + 1) * S] - p[2 + 2 * i]) ** 2 for i in range(n - 1)
            ]
        self.n_defect = int(defects.numel())
        opts = {**IPOPT_DEFAULTS, "expand": True, **COURSE_OPTIONS}
        self.solver = ca.nlpsol("course", "ipopt", {"x": w, "p": p, "f": J, "g": ca.vertcat(*g)}, opts)
        self.u_bounds = tuple(np.asarray(b, float) for b in ocp.u_bounds)
        self.hover = params.hover_throttle

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, M, K, nx, nu = self.n, self.M, self.K, self.nx, self.nu
        return w[:n], w[n : n + M * nx].reshape(M, nx), w[n + M * nx :].reshape(n, K, nu)

    def pack(self, T: np.ndarray, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        return np.concatenate([np.ravel(T), np.ravel(X), np.ravel(U)])

    def bounds(
        self, start: np.ndarray, wp: np.ndarray, radius: float, box: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n, S, M, nx = self.n, self.K - 1, self.M, self.nx
        Xlo, Xhi = np.full((M, nx), -np.inf), np.full((M, nx), np.inf)
        for i in range(n):  # the flight box around the waypoint being flown to
            Xlo[i * S + 1 : (i + 1) * S + 1, :2] = wp[i] - box
            Xhi[i * S + 1 : (i + 1) * S + 1, :2] = wp[i] + box
        Xlo[0] = Xhi[0] = start
        if not self.gated:
            for i in range(n - 1):
                Xlo[(i + 1) * S, :2] = Xhi[(i + 1) * S, :2] = wp[i]
        Xlo[-1] = Xhi[-1] = [wp[-1, 0], wp[-1, 1], 0.0, 0.0, 0.0, 0.0]
        ulo, uhi = self.u_bounds
        Ulo, Uhi = np.broadcast_to(ulo, (n, self.K, self.nu)), np.broadcast_to(uhi, (n, self.K, self.nu))
        Tlo, Thi = np.full(n, DEFAULT_TF_BOUNDS[0]), np.full(n, DEFAULT_TF_BOUNDS[1])
        lbg = np.zeros(self.n_defect + (n - 1 if self.gated else 0))
        ubg = np.concatenate([np.zeros(self.n_defect), np.full(n - 1 if self.gated else 0, radius**2)])
        return self.pack(Tlo, Xlo, Ulo), self.pack(Thi, Xhi, Uhi), lbg, ubg


_NLP_CACHE: dict[tuple, _CourseNLP] = {}


def _get_nlp(params: QuadParams, n: int, K: int, gated: bool) -> _CourseNLP:
    key = (params, n, K, gated)
    if key not in _NLP_CACHE:
        _NLP_CACHE[key] = _CourseNLP(params, n, K, gated)
    return _NLP_CACHE[key]


# ---------------------------------------------------------------------------
# Warm starts
# ---------------------------------------------------------------------------
def _rest_at(point: np.ndarray) -> np.ndarray:
    return np.array([point[0], point[1], 0.0, 0.0, 0.0, 0.0])


def _solve_legs(
    start: np.ndarray,
    wp: np.ndarray,
    eps: float,
    K: int,
    config: Quad2DConfig,
    tolerance: Tolerance | None,
    library: Any = None,
) -> list[ExpertResult]:
    """Every leg flown stop-to-stop by the single-target expert (relative to the leg's waypoint)."""
    legs = []
    for i in range(len(wp)):
        origin = start if i == 0 else _rest_at(wp[i - 1])
        legs.append(solve_one(origin - _rest_at(wp[i]), eps, K, config=config, tolerance=tolerance, library=library))
    return legs


# ---------------------------------------------------------------------------
# Verification
# ---------------------------------------------------------------------------
def verify_course(
    trajectory: CourseTrajectory,
    waypoints: np.ndarray,
    gate_radius: float = 0.0,
    config: Quad2DConfig | None = None,
    tolerance: Tolerance | None = None,
    max_dt: float | None = None,
) -> CourseVerification:
    """Fly the course's controls open loop, phase after phase, through the environment's simulator.

    As :func:`~expert.quadrotor_ocp.verify` for each phase, but the simulated state is
    carried from one phase into the next (never reset to the plan). At the end of every
    phase the flown position and velocity must lie within ``tolerance`` of the planned
    pass and within ``gate_radius + tolerance.position`` of the waypoint; at the end of
    the last, within ``tolerance`` of rest at the last waypoint.
    """
    cfg = _check_config(Quad2DConfig() if config is None else config)
    tol = (Tolerance() if tolerance is None else tolerance).resolve(cfg)
    assert tol.position is not None and tol.speed is not None  # filled in by resolve()
    max_dt = cfg.dt if max_dt is None else float(max_dt)
    wp = np.asarray(waypoints, float)
    n = len(trajectory.phases)
    inf = np.full(n, math.inf)
    state = np.array(trajectory.phases[0].x[0], float)
    miss_p, miss_v, gate_d = inf.copy(), inf.copy(), inf.copy()
    for i, ph in enumerate(trajectory.phases):
        if not (np.all(np.isfinite(ph.x)) and np.isfinite(ph.tf) and ph.tf > 0):
            return CourseVerification(False, miss_p, miss_v, gate_d, math.inf, math.inf)
        h = ph.tf / (ph.K - 1)
        m = max(1, math.ceil(h / max_dt - 1e-9))
        dt = h / m
        sim = Simulator(dataclasses.replace(cfg, dt=dt), 1)
        sim.reset(0, state, np.zeros(2))
        for u in np.ascontiguousarray(ph.control_at((np.arange((ph.K - 1) * m) + 0.5) * dt)):
            sim.step(u)
        state = np.array(sim.states[0], float)
        if not np.all(np.isfinite(state)):
            return CourseVerification(False, miss_p, miss_v, gate_d, math.inf, math.inf)
        miss_p[i] = float(np.hypot(*(state[:2] - ph.x[-1, :2])))
        miss_v[i] = float(np.hypot(*(state[2:4] - ph.x[-1, 2:4])))
        gate_d[i] = float(np.hypot(*(state[:2] - wp[i])))
    miss_a, miss_r = abs(float(state[4])), abs(float(state[5]))
    gates_ok = bool(np.all(gate_d[:-1] <= gate_radius + tol.position))
    ok = (
        bool(np.all(miss_p <= tol.position) and np.all(miss_v <= tol.speed))
        and gates_ok
        and gate_d[-1] <= tol.position
        and miss_a <= tol.angle
        and miss_r <= tol.rate
    )
    return CourseVerification(ok, miss_p, miss_v, gate_d, miss_a, miss_r)


# ---------------------------------------------------------------------------
# The solve
# ---------------------------------------------------------------------------
def _phases(
    nlp: _CourseNLP,
    w: np.ndarray,
    p: np.ndarray,
    U: np.ndarray,
    status: str,
    iterations: int,
    solve_time: float,
    max_defect: float,
) -> CourseTrajectory:
    """The solution as one :class:`HSSolution` per phase (``cost`` NaN: the course has one cost)."""
    T, X, _ = nlp.unpack(w)
    Xm = np.array(nlp.midpoints(w, p))
    S, phases = nlp.K - 1, []
    for i in range(nlp.n):
        u = U[i]
        phases.append(
            HSSolution(
                t=T[i] * np.linspace(0.0, 1.0, nlp.K),
                x=X[i * S : (i + 1) * S + 1],
                u=u,
                x_mid=Xm[i * S : (i + 1) * S],
                u_mid=(u[:-1] + u[1:]) / 2,
                tf=float(T[i]),
                cost=math.nan,
                success=True,
                status=status,
                iterations=iterations,
                solve_time=solve_time,
                max_defect=max_defect,
            )
        )
    return CourseTrajectory(tuple(phases))


def solve_course(
    start: ArrayLike,
    waypoints: Any,
    eps: float,
    K: int = 81,
    *,
    gate_radius: float | None = None,
    config: Quad2DConfig | None = None,
    tolerance: Tolerance | None = None,
    legs: bool = True,
    starts: str | Sequence[str] | None = None,
    agree: float | None = DEFAULT_AGREE,
    library: Any = None,
) -> CourseSolution:
    """The optimal flight from ``start`` through ``waypoints``, stopping at rest at the last.

    Solved from several starts (:mod:`expert.course_starts`); the cheapest verified solution is
    returned, with the winner in ``guess``, the relative spread of J in ``cost_spread`` and every
    start in ``starts_tried``.

    Args:
        start: absolute start state ``[x, z, vx, vz, theta, q]``.
        waypoints: ``(n, 2)`` absolute positions; all but the last are passed, the last is a stop.
        eps: the cost's power weight in [0, 1], as in :func:`~expert.quadrotor_ocp.solve_one`.
        K: Hermite-Simpson nodes per phase (>= 3).
        gate_radius: pass each waypoint but the last within this distance, m (None: exactly).
        config: physics (``config.params``), flight box and verification (default ``Quad2DConfig()``).
        tolerance: how close the re-simulation must land (default: the config's arrival criterion).
        legs: solve the stop-to-stop legs first (the ``stop_to_stop`` start, and ``stop_to_stop_time``).
        starts: the starts, in order: names from :data:`~expert.course_starts.COURSE_START_NAMES`
            (default :data:`~expert.course_starts.DEFAULT_COURSE_STARTS`); those that do not
            apply are left out (``stop_to_stop`` without legs, ``mirror`` without a library).
        agree: stop once the two cheapest starts agree within this relative J (None: every start).
        library: a :class:`~expert.warmstart.SolutionLibrary` the legs are solved with.

    Raises:
        ValueError: bad ``start`` or ``waypoints`` (shape, NaN, outside the flight box), ``eps``
            outside [0, 1], ``K`` < 3, ``gate_radius`` not positive, an unknown start.
    """
    t_start = time.perf_counter()
    if isinstance(K, bool) or not isinstance(K, (int, np.integer)) or K < 3:
        raise ValueError(f"solve_course: K (Hermite-Simpson nodes per phase) must be an integer >= 3, got {K!r}")
    K = int(K)
    config = Quad2DConfig() if config is None else config
    start, wp = check_waypoints(start, waypoints, config)
    eps = _check_eps(eps)
    radius = _check_radius(gate_radius)
    names = parse_course_starts(starts)
    nlp = _get_nlp(config.params, len(wp), K, radius > 0)

    leg_results = _solve_legs(start, wp, eps, K, config, tolerance, library) if legs else []
    legs_ok = bool(leg_results) and all(r.success for r in leg_results)
    names = tuple(s for s in names if (s != "stop_to_stop" or legs_ok) and (s != "mirror" or library is not None))

    def legs_of(s: np.ndarray, w: np.ndarray) -> list[ExpertResult]:
        return leg_results if s is start else _solve_legs(s, w, eps, K, config, tolerance, library)

    solve = course_solver(nlp, start, wp, eps, radius, np.asarray(config.flight_box), legs_of)
    p = np.concatenate([[eps], wp.ravel()])
    checked: dict[int, tuple] = {}

    def check(cand: tuple) -> tuple[bool, str]:
        T, X, U, w, status, it, secs, defect = cand
        traj = _phases(nlp, w, p, U, status, it, secs, defect)
        ver = verify_course(traj, wp, radius, config, tolerance)
        checked[id(cand)] = (traj, ver)
        return ver.ok, "" if ver.ok else ver.describe()

    best, name, outcomes, attempts = run_starts(names, solve, check, agree)
    last_ver = list(checked.values())[-1][1] if checked else None
    return _course_result(
        nlp, best, name, outcomes, attempts, checked, last_ver, leg_results, legs_ok, start, wp, eps, radius, t_start
    )


def _course_result(
    nlp: _CourseNLP,
    best: Any,
    name: str,
    outcomes: list,
    attempts: list[Attempt],
    checked: dict[int, tuple],
    last_ver: CourseVerification | None,
    leg_results: list[ExpertResult],
    legs_ok: bool,
    start: np.ndarray,
    wp: np.ndarray,
    eps: float,
    radius: float,
    t_start: float,
) -> CourseSolution:
    """The :class:`CourseSolution` of the winning candidate (or of the failure)."""
    n, K = len(wp), nlp.K
    kept = [s.cost for s in outcomes if s.verified is not False]
    common: dict[str, Any] = dict(
        start=start,
        waypoints=wp,
        eps=eps,
        K=K,
        gate_radius=radius,
        stop_to_stop_time=float(sum(r.tf for r in leg_results)) if legs_ok else math.nan,
        iterations=sum(max(a.iterations, 0) for a in attempts),
        solve_time=sum(a.solve_time for a in attempts),
        attempts=tuple(attempts),
        legs=tuple(leg_results),
        starts_tried=tuple(outcomes),
        cost_spread=(max(kept) - min(kept)) / abs(min(kept)) if kept and best is not None else math.nan,
    )
    if best is None:
        bad = [a for a in attempts if a.solver_ok]
        cause = f"verification: {bad[-1].detail}" if bad else f"solver: {attempts[-1].status}"
        nan = np.full(n, math.nan)
        return CourseSolution(
            success=False,
            status=attempts[-1].status,
            guess="",
            cause=cause,
            total_time=math.nan,
            cost=math.nan,
            phase_times=nan,
            pass_times=nan.copy(),
            pass_states=np.full((n, 6), math.nan),
            pass_velocities=np.full((n, 2), math.nan),
            verification=last_ver if bad else None,
            wall_time=time.perf_counter() - t_start,
            **common,
        )
    T, X = best[0], best[1]
    traj, ver = checked[id(best)]
    passes = X[K - 1 :: K - 1]
    return CourseSolution(
        success=True,
        status=best[4],
        guess=name,
        cause=None,
        total_time=float(np.sum(T)),
        cost=next(s.cost for s in outcomes if s.name == name),
        phase_times=np.array(T),
        pass_times=np.cumsum(T),
        pass_states=passes,
        pass_velocities=passes[:, 2:4].copy(),
        verification=ver,
        trajectory=traj,
        wall_time=time.perf_counter() - t_start,
        **common,
    )


def solve_course_of(course: Any, eps: float, K: int = 81, *, gates: bool = True, **kwargs: Any) -> CourseSolution:
    """:func:`solve_course` for a :class:`quad2d_env.courses.Course` (``start``, ``gates``, ``radius``).

    ``gates=True`` passes each gate within the course's radius, ``False`` through its centre.
    """
    return solve_course(course.start, course.gates, eps, K, gate_radius=course.radius if gates else None, **kwargs)
