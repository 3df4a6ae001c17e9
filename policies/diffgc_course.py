"""DiffG&C through waypoints: a multi-segment minimum-snap plan, bisected in time, flown by flatness.

The course version of :mod:`policies.diffgc`, for ``Quad2DWaypoints-v0``. At the first
step of an episode it plans one polynomial segment per waypoint, from the drone's
state through the centre of every gate to rest at the last waypoint, finds the
fastest time allocation whose flatness throttles stay inside the limits, and then
tracks the plan in time with DiffG&C's feed-forward and feedback (the same gains and
code, :meth:`policies.diffgc.DiffGC._track`).

The plan (absolute coordinates; segment i flies to waypoint i in ``T_i``):

* degree-7 polynomials per segment, minimising the summed integral of squared snap;
* start: position and velocity of the drone, and with ``start="state"`` also the
  acceleration and jerk of :func:`~policies.diffgc.initial_derivatives`
  (``"auto"``, the default, plans both and keeps the faster, as DiffG&C does);
* at every gate: position equal to the gate's centre at both neighbouring segments,
  and derivatives 1 to 6 continuous. These are the optimality conditions of the
  minimum-snap curve through fixed points (its Euler-Lagrange equation makes each
  piece degree 7 and the free junction values give continuity up to order 6), so the
  spline is the minimum-snap curve through the centres, found as one linear system;
* at the last waypoint: rest (velocity, acceleration, jerk zero).

The gates are passed through their centres: the radius is the tracking margin.

Time allocation, by bisection as in DiffG&C. First one common scale: the segment
times are ``T_i = alpha * r_i`` and ``alpha`` is the smallest scale whose flatness
throttles stay inside ``throttle_limits`` and whose path stays inside the flight box
(less 2 m) around the waypoint in force, the environment's failure rule
(:func:`~policies.diffgc.fastest_feasible`). One scale keeps the search
one-dimensional and, like a single segment's ``tf``, close to monotone: all segments
slow down together and every thrust peak drops (the path's shape does not depend on
``alpha``, so the box is a property of the ratios). Two ratio sets are tried and the
faster feasible plan kept: the DiffG&C times ``t_i`` of the legs flown stop-to-stop
(leg 0 from the drone's state), which know that this drone climbs far slower than it
flies level or dives, and ``sqrt(t_i * mean t)``, less uneven: very uneven times make
the minimum-snap spline bulge (on some random courses by 30 m, out of the box).

Then, with ``allocation="per_segment"`` (the default), sweeps that bisect each
segment's own factor in turn, keeping the plan feasible at every step: a coordinate
descent, never slower than the common scale (no optimality claim). A joint bisection
per segment is not one: the segments are coupled through the continuity conditions,
so shortening one changes its neighbours' thrusts. ``allocation="common"`` stops
after the common scale.

Measured (named courses, 0 and 18 ms alike): see the report of issue 24; on 30 random
courses the per-segment sweeps were never slower than the common scale.

Cost: a plan checks a few hundred allocations. What does not change between them is made
once, the same bits as before: the polynomial basis at the fixed sample points
(``_sample_basis``, per sample count) and the constraint rows of the spline
(``_constraint_rows``, per segment count and start orders), and the stop-to-stop leg
times serve both start modes. Median 0.39 s a course, from 0.89 s (3 named and 200
random courses, one BLAS thread, load 4 on 2 shared cores), plans unchanged bit for bit.
The plan reads neither the delay nor the motor lag, so :class:`DiffGCCourse` plans
through :func:`course_plan`, which remembers plans per process: a planner for another
delay reuses them.
"""

from __future__ import annotations

import dataclasses
import functools
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from quad2d_env.config import Quad2DConfig
from quad2d_env.courses import Course

from .course_tracking import CourseRows, check_course_observation
from .diffgc import (
    DEGREE,
    DiffGC,
    fastest_feasible,
    flatness,
    initial_derivatives,
    plan_min_snap,
    poly_basis,
    snap_gram,
)

__all__ = ["CoursePlan", "plan_course", "course_plan", "DiffGCCourse", "ALLOCATIONS", "PLAN_MEMO_SIZE"]

ALLOCATIONS = ("common", "per_segment")
_ORDERS = DEGREE + 1  # coefficients per segment and axis
_CONTINUOUS = 6  # derivatives continuous at a gate (1 .. 6)
_Q = snap_gram()
_BOX_MARGIN = 2.0  # m inside the flight box: room for the tracking error before the env fails the drone


@dataclass(frozen=True)
class CoursePlan:
    """A piecewise polynomial x(t), z(t) through the waypoints, absolute coordinates, t in [0, tf].

    ``coef[i, axis]`` are segment i's coefficients in its normalised time
    ``s = (t - starts[i]) / durations[i]``.
    """

    coef: np.ndarray  # (n, 2, 8)
    durations: np.ndarray  # (n,)
    feasible: bool
    iterations: int
    stop_to_stop: np.ndarray
    """DiffG&C's time of each leg flown stop-to-stop (the allocation's ratios), s."""

    @property
    def tf(self) -> float:
        """The planned course time, s."""
        return float(np.sum(self.durations))

    @property
    def starts(self) -> np.ndarray:
        """The time each segment starts, s."""
        return np.concatenate([[0.0], np.cumsum(self.durations)[:-1]])

    def derivatives(self, t: np.ndarray, order: int) -> np.ndarray:
        """d^order/dt^order of (x, z) at times t (clamped to [0, tf]), shape (len(t), 2)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        i = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.durations) - 1)
        T = self.durations[i]
        s = np.clip((t - self.starts[i]) / T, 0.0, 1.0)
        return np.einsum("nk,nak->na", poly_basis(s, order), self.coef[i]) / T[:, None] ** order

    def position(self, t: np.ndarray) -> np.ndarray:
        return self.derivatives(t, 0)


def spline_coefficients(start: np.ndarray, waypoints: np.ndarray, durations: np.ndarray) -> np.ndarray:
    """Minimum-snap coefficients ``(n, 2, 8)`` (normalised time per segment).

    ``start``: ``(k, 2)`` derivatives 0..k-1 at t = 0 (k = 2 or 4); ``waypoints``: ``(n, 2)``;
    ``durations``: ``(n,)`` s. Through every waypoint, derivatives 1..6 continuous at the
    gates, at rest at the last; the KKT system of the equality-constrained QP.

    The constraint rows (``_constraint_rows``: the order of the rows and every entry that does
    not depend on the durations) are built once per ``(n, k)``; a call fills in the duration
    ratios of the continuity rows and the cost blocks, with the same arithmetic as a
    row-by-row build, so the system, hence the solution, is the same bit for bit.
    """
    n, k = len(waypoints), len(start)
    T = np.asarray(durations, dtype=float)
    template, continuity = _constraint_rows(n, k)
    A = template.copy()
    for i, rows in enumerate(continuity):
        # Scaled by T_i^d: the rows stay of order one whatever the durations.
        ratio = T[i] / T[i + 1]
        scale = np.array([ratio**d for d in range(1, _CONTINUOUS + 1)])
        A[rows, (i + 1) * _ORDERS : (i + 2) * _ORDERS] += -_AT_0[1:] * scale[:, None]
    m = len(A)
    b = np.zeros((m, 2))
    for d in range(k):
        b[d] = start[d] * T[0] ** d
    for i in range(n - 1):
        b[k + i * _ROWS_PER_GATE : k + i * _ROWS_PER_GATE + 2] = waypoints[i]
    b[m - 4] = waypoints[-1]
    # Cost sum_i T_i^-7 c_i^T Q c_i (snap is d^4p/ds^4 / T^4, dt = T ds), scaled by the mean T^7.
    weights = (T.mean() / T) ** 7
    N = n * _ORDERS
    kkt = np.zeros((N + m, N + m))
    for i in range(n):  # 2 * kron(diag(weights), Q): its diagonal blocks (the others are zero)
        kkt[i * _ORDERS : (i + 1) * _ORDERS, i * _ORDERS : (i + 1) * _ORDERS] = 2.0 * (weights[i] * _Q)
    kkt[:N, N:] = A.T
    kkt[N:, :N] = A
    rhs = np.zeros((N + m, 2))
    rhs[N:] = b
    sol = np.linalg.solve(kkt, rhs)
    return sol[:N].reshape(n, _ORDERS, 2).transpose(0, 2, 1)


_AT_0 = np.array([poly_basis(0.0, d) for d in range(_CONTINUOUS + 1)])
"""Row d: d^d/ds^d of [1, s, ..., s^7] at s = 0 (:func:`~policies.diffgc.poly_basis`, computed once)."""
_AT_1 = np.array([poly_basis(1.0, d) for d in range(_CONTINUOUS + 1)])
"""Row d: the same at s = 1."""
_AT_0.flags.writeable = _AT_1.flags.writeable = False
_ROWS_PER_GATE = 2 + _CONTINUOUS  # position at both neighbouring segments, then derivatives 1 .. 6


@functools.lru_cache(maxsize=256)
def _constraint_rows(n: int, k: int) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """The constraint matrix of :func:`spline_coefficients` for ``n`` segments and ``k`` start orders,
    less the duration ratios (zero there), and per gate i the indices of its continuity rows (the ratio
    of orders 1 .. 6 goes into segment i + 1's block of these rows). Read-only: callers copy it."""
    A = np.zeros((k + (n - 1) * _ROWS_PER_GATE + 4, n * _ORDERS))
    row = 0

    def put(seg: int, b: np.ndarray) -> None:
        A[row, seg * _ORDERS : (seg + 1) * _ORDERS] += b

    for d in range(k):
        put(0, _AT_0[d])
        row += 1
    continuity = []
    for i in range(n - 1):
        put(i, _AT_1[0])
        row += 1
        put(i + 1, _AT_0[0])
        row += 1
        continuity.append(np.arange(row, row + _CONTINUOUS))
        for d in range(1, _CONTINUOUS + 1):
            put(i, _AT_1[d])
            row += 1
    put(n - 1, _AT_1[0])
    row += 1
    for d in range(1, 4):
        put(n - 1, _AT_1[d])
        row += 1
    assert row == len(A)
    A.flags.writeable = False
    return A, tuple(continuity)


@functools.lru_cache(maxsize=64)
def _sample_basis(samples: int) -> tuple[np.ndarray, ...]:
    """``poly_basis(linspace(0, 1, samples), k)`` for k = 0 .. 4: the fixed sample points of every segment
    in :func:`_violation`, computed once per sample count (read-only)."""
    s = np.linspace(0.0, 1.0, samples)
    basis = tuple(poly_basis(s, k) for k in range(5))
    for b in basis:
        b.flags.writeable = False
    return basis


def _violation(
    start: np.ndarray, waypoints: np.ndarray, durations: np.ndarray, config: Quad2DConfig, samples: int
) -> float:
    """Largest excursion of the flatness throttles outside the limits along the plan, plus its excursion
    (m) outside the flight box around the waypoint in force, less ``_BOX_MARGIN`` (0: feasible)."""
    coef = spline_coefficients(start, waypoints, durations)
    basis = _sample_basis(samples)
    d = [np.einsum("sk,nak->nsa", basis[k], coef) / durations[:, None, None] ** k for k in range(5)]
    u = flatness(d[1], d[2], d[3], d[4], config)["u"]
    lo, hi = config.throttle_limits
    box = np.asarray(config.flight_box) - _BOX_MARGIN
    outside = np.abs(d[0] - waypoints[:, None, :]) - box
    return float(max(0.0, lo - u.min(), u.max() - hi) + max(0.0, outside.max()))


def _leg_times(state: np.ndarray, waypoints: np.ndarray, config: Quad2DConfig) -> np.ndarray:
    """DiffG&C's time of each leg flown stop-to-stop: leg 0 from ``state``, the others from rest."""
    points = np.vstack([state[:2], waypoints])
    times = []
    for i in range(len(waypoints)):
        rel = np.zeros(6) if i else state.copy()
        rel[:2] = points[i] - points[i + 1]
        times.append(plan_min_snap(rel, config).tf)
    return np.array(times)


def plan_course(
    state: np.ndarray,
    waypoints: np.ndarray,
    config: Quad2DConfig = Quad2DConfig(),
    samples: int = 200,
    tol: float = 1e-3,
    start: str = "auto",
    allocation: str = "per_segment",
    sweeps: int = 2,
) -> CoursePlan:
    """The fastest feasible minimum-snap plan from absolute ``state`` through ``waypoints`` to rest at the last.

    Args:
        state: absolute ``[x, z, vx, vz, theta, q]``.
        waypoints: ``(n, 2)`` absolute positions; the last is the stop.
        samples: throttle checks per segment.
        tol: bisection width of the time scale (relative to the stop-to-stop leg times).
        start: ``"state"``, ``"free"`` or ``"auto"``, as :func:`~policies.diffgc.plan_min_snap`.
        allocation: ``"per_segment"`` (the common scale, then ``sweeps`` rounds of bisection
            per segment) or ``"common"`` (one scale for all segments); see the module docstring.
    """
    if allocation not in ALLOCATIONS:
        raise ValueError(f"allocation must be one of {ALLOCATIONS}, got {allocation!r}")
    if start not in ("auto", "state", "free"):
        raise ValueError(f"start must be 'auto', 'state' or 'free', got {start!r}")
    state = np.asarray(state, dtype=float)
    wp = np.asarray(waypoints, dtype=float)
    if state.shape != (6,) or not np.all(np.isfinite(state)):
        raise ValueError(f"DiffG&C needs a finite absolute state of 6 numbers, got {state!r}")
    if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 1 or not np.all(np.isfinite(wp)):
        raise ValueError(f"waypoints must be a finite (n, 2) array with n >= 1, got shape {wp.shape}")
    derivs = initial_derivatives(np.r_[0.0, 0.0, state[2:]], config)
    derivs[0] = state[:2]
    legs = _leg_times(state, wp, config)  # the same for both start modes: computed once
    modes = ("state", "free") if start == "auto" else (start,)
    plans = [
        _allocate(derivs if mode == "state" else derivs[:2], wp, legs, config, samples, tol, allocation, sweeps)
        for mode in modes
    ]
    return min(plans, key=lambda p: (not p.feasible, p.tf))


def _allocate(
    derivs: np.ndarray,
    wp: np.ndarray,
    legs: np.ndarray,
    config: Quad2DConfig,
    samples: int,
    tol: float,
    allocation: str,
    sweeps: int,
) -> CoursePlan:
    """:func:`plan_course` for one start mode (``derivs``: the fixed start derivatives, ``legs``: the
    stop-to-stop leg times): the time allocation, then the plan."""

    def violation(durations: np.ndarray) -> float:
        return _violation(derivs, wp, durations, config, samples)

    # Both ratio sets, each scaled by bisection; the faster feasible wins (see the module docstring).
    candidates, iterations = [], 0
    for ratios in (legs, np.sqrt(legs * legs.mean())):

        def scaled(a: float, r: np.ndarray = ratios) -> float:
            return violation(a * r)

        alpha, ok, its = fastest_feasible(scaled, 0.05, 20.0, tol)
        iterations += its
        candidates.append((not ok, float(alpha * ratios.sum()), alpha * ratios, ok))
    _, _, durations, feasible = min(candidates, key=lambda c: c[:2])
    if allocation == "per_segment" and feasible:
        for _ in range(sweeps):
            for i in range(len(wp)):

                def shortened(f: float, i: int = i) -> float:
                    trial = durations.copy()
                    trial[i] *= f
                    return violation(trial)

                # Factors of segment i's time from 0.3 up; 1 is feasible (the plan so far), so
                # where no factor of the grid below it is, the segment keeps its time.
                f, ok, its = fastest_feasible(shortened, 0.3, 1.0, tol)
                if ok:
                    durations[i] *= f
                iterations += its
    coef = spline_coefficients(derivs, wp, durations)
    return CoursePlan(coef, durations, feasible, iterations, legs)


PLAN_MEMO_SIZE = 4096
"""Plans :func:`course_plan` keeps (least recently used dropped first)."""
_plan_memo: OrderedDict[tuple, CoursePlan] = OrderedDict()


def _plan_key(state: np.ndarray, waypoints: np.ndarray, config: Quad2DConfig, samples: int, allocation: str) -> tuple:
    """Everything :func:`plan_course` reads, as bytes: the state, the waypoints, the physics
    (:class:`~quad2d_env.config.QuadParams`), the throttle limits and the flight box, and the
    options. Not the delay, the motor lag or ``dt``: the plan does not read them."""
    state = np.asarray(state, dtype=float)
    wp = np.asarray(waypoints, dtype=float)
    physics = np.array([*dataclasses.astuple(config.params), *config.throttle_limits, *config.flight_box], dtype=float)
    return state.tobytes(), wp.shape, wp.tobytes(), physics.tobytes(), samples, allocation


def course_plan(
    state: np.ndarray, waypoints: np.ndarray, config: Quad2DConfig, samples: int = 200, allocation: str = "per_segment"
) -> CoursePlan:
    """:func:`plan_course` (the other options at their defaults), remembered: a plan asked for again in
    this process, with the same state, waypoints, physics, limits and options, is the one made before
    (its arrays are read-only). :class:`DiffGCCourse` plans through it, so the course suite's planners
    for the other delays reuse the plans of the first (within a process; its workers are forked)."""
    key = _plan_key(state, waypoints, config, samples, allocation)
    plan = _plan_memo.get(key)
    if plan is not None:
        _plan_memo.move_to_end(key)
        return plan
    plan = plan_course(state, waypoints, config, samples, allocation=allocation)
    for array in (plan.coef, plan.durations, plan.stop_to_stop):
        array.flags.writeable = False
    _plan_memo[key] = plan
    while len(_plan_memo) > PLAN_MEMO_SIZE:
        _plan_memo.popitem(last=False)
    return plan


class DiffGCCourse(DiffGC):
    """DiffG&C through a course: plans at the first step of each episode, then tracks the plan in time.

    Acts on ``Quad2DWaypoints-v0`` observations (any lookahead), one or a batch. Given the
    environment's info (``act(obs, info)``), the course and the waypoint in force, hence
    the absolute position, come from it, and a row replans where ``episode_start`` is set;
    nothing else is needed. Without it (``act(obs)``) the course comes from the constructor
    (every row) or :meth:`set_courses` (one per row), the waypoint in force is followed from
    the observation and the policy must be reset at every episode start
    (:mod:`policies.course_tracking`).

    Args:
        config: the environment config (physics, ``dt``, throttle limits).
        course: the course every row flies without the info (None: the info or :meth:`set_courses`).
        allocation, samples: as :func:`plan_course`.
        kp, kd, ki, k_theta, k_q, max_tilt: :class:`~policies.diffgc.DiffGC`'s tracking gains.
    """

    name = "DiffG&C"
    reads_info = True
    """``act`` takes the environment's info (:func:`policies.course_tracking.course_act`)."""

    def __init__(
        self,
        config: Quad2DConfig = Quad2DConfig(),
        course: Course | None = None,
        allocation: str = "per_segment",
        samples: int = 200,
        **gains: float,
    ) -> None:
        super().__init__(config, **gains)
        if allocation not in ALLOCATIONS:
            raise ValueError(f"allocation must be one of {ALLOCATIONS}, got {allocation!r}")
        self.allocation, self.samples = allocation, samples
        self.rows = CourseRows(course, config.dt)
        # Course plans in place of DiffGC's minimum-snap plans: this class plans in act (DiffGC._ensure
        # is not used), and DiffGC.reset only clears entries, whatever their plan type.
        self.plans: list[CoursePlan | None] = []  # type: ignore[assignment]
        self._stack: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def set_courses(self, courses: Sequence[Course]) -> None:
        """Fly ``courses[i]`` in row i (all rows start a new episode)."""
        self.rows.set_courses(courses)
        n = len(self.rows.courses)
        self.plans, self._t, self._integral = [None] * n, np.zeros(n), np.zeros((n, 2))

    def reset(self, index=None) -> None:
        super().reset(index)
        self.rows.reset(index)

    def act(self, obs: np.ndarray, info: Any = None) -> np.ndarray:
        """Throttles for ``obs``; ``info``: the environment's info of ``obs`` (see the class docstring)."""
        batch, single = check_course_observation(obs)
        n = len(batch)
        if info is None:
            gate, position = self.rows.locate(batch)
            started = np.zeros(n, dtype=bool)
        else:
            gate, position, started = self.rows.follow(batch, info)
        if len(self.plans) != n:
            self.plans, self._t, self._integral = [None] * n, np.zeros(n), np.zeros((n, 2))
        elif started.any():
            DiffGC.reset(self, np.flatnonzero(started))  # replan these rows (not the tracker's reset)
        state = np.concatenate([position, batch[:, 2:6]], axis=1)
        new = [i for i, plan in enumerate(self.plans) if plan is None]
        for i in new:
            self.plans[i] = course_plan(
                state[i], self.rows.courses[i].gates, self.config, self.samples, self.allocation
            )
        plans = self._planned()
        stack = self._stack
        if new or stack is None or len(stack[0]) != n:
            stack = self._stack = self._stacked(plans)
        d = self._reference(self._t, stack)
        tf = np.array([p.tf for p in plans])
        u = self._track(d, state, self._t >= tf)
        self._t += self.config.dt
        return u[0] if single else u

    def _planned(self) -> list[CoursePlan]:
        """Every row's plan (act plans the rows without one first)."""
        planned = [p for p in self.plans if p is not None]
        assert len(planned) == len(self.plans), "a row has no plan"
        return planned

    def _stacked(self, plans: list[CoursePlan]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every row's plan padded to the most segments: starts (inf past the last), durations, coefficients."""
        n = len(plans)
        m = max(len(p.durations) for p in plans)
        starts = np.full((n, m), np.inf)
        durations = np.ones((n, m))
        coef = np.zeros((n, m, 2, _ORDERS))
        for i, p in enumerate(plans):
            k = len(p.durations)
            starts[i, :k], durations[i, :k], coef[i, :k] = p.starts, p.durations, p.coef
        return starts, durations, coef

    def _reference(self, t: np.ndarray, stack: tuple[np.ndarray, np.ndarray, np.ndarray]) -> list[np.ndarray]:
        """Derivatives 0..4 of every row's plan at its own time, ``(n, 2)`` each (``stack``: :meth:`_stacked`)."""
        starts, durations, coef = stack
        n = len(starts)
        seg = np.maximum((t[:, None] >= starts).sum(axis=1) - 1, 0)
        rows = np.arange(n)
        T = durations[rows, seg]
        s = np.clip((t - starts[rows, seg]) / T, 0.0, 1.0)
        c = coef[rows, seg]
        return [np.einsum("nk,nak->na", poly_basis(s, k), c) / T[:, None] ** k for k in range(5)]
