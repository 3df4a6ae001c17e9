"""A waypoint policy: a pass velocity per gate, handed to a goal-conditioned network (issue 24).

The goal-conditioned G&CNet flies to one waypoint at a time; its input is the state
relative to that waypoint and the velocity it should have there (8 numbers:
``[x - x_k, z - z_k, vx, vz, theta, q, vx_k, vz_k]``). A *pass-velocity planner*
chooses those velocities for a course; :class:`WaypointPolicy` puts the two together
on ``Quad2DWaypoints-v0``'s observation.

The planner interface (:class:`PassVelocityPlanner`): an object made for one
:class:`~quad2d_env.courses.Course`, with ``course`` and
``pass_velocity(gate_index) -> (vx, vz)`` for ``gate_index`` in ``0 .. M-1`` (the last
is the stop: ``(0, 0)``). Planned once per course, not per step. Implementations:

* :class:`ClosedFormPassVelocities` (here): no solver, a formula of the legs;
* :class:`expert.course_policy.ExpertPassVelocities`: the multi-phase expert's optimal
  pass velocities (:func:`expert.course_ocp.solve_course_of`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from quad2d_env.config import Quad2DConfig, QuadParams
from quad2d_env.courses import Course

from .base import Policy
from .course_tracking import CourseRows, check_course_observation

__all__ = [
    "PassVelocityPlanner",
    "PlannerSpec",
    "ClosedFormPassVelocities",
    "WaypointPolicy",
    "planned_velocities",
    "planned_offsets",
    "max_acceleration",
    "check_gate_index",
]


@runtime_checkable
class PassVelocityPlanner(Protocol):
    """Desired velocities at the waypoints of one course."""

    course: Course

    def pass_velocity(self, gate_index: int) -> tuple[float, float]:
        """``(vx, vz)`` in m/s at waypoint ``gate_index`` (the last: ``(0, 0)``)."""
        ...


PlannerSpec = PassVelocityPlanner | Callable[[Course], PassVelocityPlanner]
"""A planner for one course, or a factory ``course -> planner`` (one per course flown)."""


def check_gate_index(course: Course, gate_index: int) -> int:
    if (
        isinstance(gate_index, bool)
        or not isinstance(gate_index, (int, np.integer))
        or not 0 <= gate_index < course.num_waypoints
    ):
        raise ValueError(
            f"gate_index must be an integer in [0, {course.num_waypoints - 1}] for course "
            f"{course.name!r}, got {gate_index!r}"
        )
    return int(gate_index)


def planned_velocities(planner: PassVelocityPlanner) -> np.ndarray:
    """``(M, 2)``: the planner's velocity at every waypoint of its course, checked finite, the stop at rest."""
    course = planner.course
    v = np.array([planner.pass_velocity(k) for k in range(course.num_waypoints)], dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(v)):
        raise ValueError(
            f"{type(planner).__name__} gave non-finite pass velocities for course {course.name!r}: "
            f"{v.round(3).tolist()}"
        )
    v[-1] = 0.0  # the last waypoint is a stop, whatever the planner says
    return v


def planned_offsets(planner: PassVelocityPlanner) -> np.ndarray:
    """``(M, 2)``: the point to aim at for each waypoint, relative to its centre, m.

    A planner may say where it means each gate to be passed (``pass_offset(gate_index)``,
    for instance the multi-phase expert's pass points inside the gate); otherwise, and
    always at the final stop, the waypoint's centre (zeros). An offset must lie inside the
    gate's radius.
    """
    course = planner.course
    offset = getattr(planner, "pass_offset", None)
    if offset is None:
        return np.zeros((course.num_waypoints, 2))
    d = np.array([offset(k) for k in range(course.num_waypoints)], dtype=float).reshape(-1, 2)
    d[-1] = 0.0
    if not np.all(np.isfinite(d)) or np.any(np.linalg.norm(d, axis=1) > course.radius + 1e-9):
        raise ValueError(
            f"{type(planner).__name__} gave pass offsets outside the gates of course {course.name!r} "
            f"(radius {course.radius} m): {d.round(3).tolist()}"
        )
    return d


def max_acceleration(direction: np.ndarray, params: QuadParams = QuadParams()) -> np.ndarray:
    """The largest acceleration, m/s^2, the drone can give along unit ``direction`` (``(..., 2)``), drag ignored.

    Both rotors at ``thrust_max`` give the specific thrust ``T = 2 F_max / m`` in any
    direction (by pitching), gravity adds ``(0, -g)``: the largest ``a`` with
    ``|a d + g e_z| <= T`` is ``-g d_z + sqrt(T^2 - g^2 (1 - d_z^2))``. Level flight gets
    about 7 m/s^2, a climb 2.3, a dive 21.9 at the default parameters.
    """
    d = np.asarray(direction, dtype=float)
    T = 2.0 * params.thrust_max / params.mass
    g = params.gravity
    dz = d[..., 1]
    return -g * dz + np.sqrt(np.maximum(T**2 - g**2 * (1.0 - dz**2), 0.0))


class ClosedFormPassVelocities:
    """Pass velocities from the course's geometry alone (no solver), for gates ``0 .. M-2``:

    * direction: the bisector of the incoming leg (from the previous waypoint, the start
      for gate 0) and the outgoing leg, ``d = a/|a| + b/|b|``: the tangent of a smooth
      path through the gate;
    * speed: ``fraction * |d| / 2 * sqrt(2 a L)``, with ``L`` the shorter of the two legs
      and ``a`` the acceleration the drone has in every direction, that of a climb
      (``2 F_max / m - g``, :func:`max_acceleration` straight up): ``sqrt(2 a L)`` is a
      speed it can both reach from rest over the leg and brake to rest over it, whatever
      the leg's direction; ``|d| / 2``, the cosine of half the turn, slows sharp turns
      (zero for a reversal);
    * the stop: ``(0, 0)``.

    ``fraction`` (0.75 by default) leaves room for the turn and the next gate; it is a
    rule of thumb, not fitted. Drag is ignored. Against the multi-phase expert's pass
    speeds (eps = 0.2) on the named courses: zigzag -14 % to +15 %, slalom -13 % to
    +69 % (the last gate), climb_dive -4 % to -67 % (the dive: the climb's acceleration
    bounds every direction, so it is slow wherever gravity helps).
    """

    def __init__(self, course: Course, params: QuadParams = QuadParams(), fraction: float = 0.75) -> None:
        if not isinstance(course, Course):
            raise ValueError(f"course must be a quad2d_env.courses.Course, got {type(course).__name__}")
        if not (np.isfinite(fraction) and 0 < fraction <= 1):
            raise ValueError(f"fraction must be a number in (0, 1], got {fraction!r}")
        self.course, self.params, self.fraction = course, params, float(fraction)
        points = np.vstack([course.start[:2], course.gates])
        legs = np.diff(points, axis=0)  # leg i ends at waypoint i
        length = np.linalg.norm(legs, axis=1)
        unit = legs / np.where(length > 0, length, 1.0)[:, None]
        v = np.zeros((course.num_waypoints, 2))
        climb = float(max_acceleration(np.array([0.0, 1.0]), params))
        for i in range(course.num_waypoints - 1):
            d = unit[i] + unit[i + 1]
            norm = float(np.linalg.norm(d))
            if norm < 1e-9:  # a reversal: pass at rest
                continue
            speed = np.sqrt(2.0 * climb * min(length[i], length[i + 1]))
            v[i] = self.fraction * 0.5 * norm * speed * d / norm
        self._v = v

    def pass_velocity(self, gate_index: int) -> tuple[float, float]:
        vx, vz = self._v[check_gate_index(self.course, gate_index)]
        return float(vx), float(vz)


class WaypointPolicy(Policy):
    """A goal-conditioned network flying a course, with the pass velocities of a planner.

    Maps a ``Quad2DWaypoints-v0`` observation (any lookahead; one or a batch) to the
    network's 8 inputs: entries 0-5 (the state relative to the point aimed at: the
    waypoint in force, or where the planner means it to be passed, see
    :func:`planned_offsets`) and the planned velocity there (zero at the final stop). Given
    the environment's info (``act(obs, info)``), the course and the waypoint in force come
    from it (a planner factory plans each new course once); without it, from the constructor's
    planner or :meth:`set_courses`, the waypoint in force followed from the observation, and
    the policy must be reset at every episode start (:mod:`policies.course_tracking`).

    Args:
        network_policy: any policy taking ``(8,)`` or ``(n, 8)`` inputs (a
            :class:`~policies.gcnet.GCNetPolicy` of ``GCNetConfig(inputs=8)``).
        planner: a :class:`PassVelocityPlanner` (every row flies its course), or a factory
            ``course -> planner`` called for each course flown (from the info or :meth:`set_courses`).
        name: label (default: the network's name).
        dt: the environment's control period, s (the waypoint tracking predicts a step ahead).
    """

    reads_info = True
    """``act`` takes the environment's info (:func:`policies.course_tracking.course_act`)."""

    def __init__(
        self, network_policy, planner: PlannerSpec, name: str | None = None, dt: float = Quad2DConfig().dt
    ) -> None:
        if not callable(getattr(network_policy, "act", None)):
            raise ValueError(f"network_policy needs an act(obs) method, got {type(network_policy).__name__}")
        self.network = network_policy
        self.eps = getattr(network_policy, "eps", None)
        """The cost weight the network was trained on, if it says (the course suite's reference)."""
        self.name = name if name else getattr(network_policy, "name", "waypoint policy")
        # id -> (course, velocities, offsets); the course is kept so that a reused id is never mistaken for it.
        self._table: dict[int, tuple[Course, np.ndarray, np.ndarray]]
        self._factory: Callable[[Course], PassVelocityPlanner] | None
        if isinstance(planner, PassVelocityPlanner):
            self._factory = None
            self.rows = CourseRows(planner.course, dt)
            self._table = {id(planner.course): (planner.course, *_plan(planner))}
        elif callable(planner):
            self._factory = planner
            self.rows = CourseRows(None, dt)
            self._table = {}
        else:
            raise ValueError(
                f"planner must be a PassVelocityPlanner (course, pass_velocity) or a factory "
                f"course -> planner, got {type(planner).__name__}"
            )
        self._velocities = self._offsets = np.zeros((0, 0, 2))
        self._version = -1  # the rows' courses the velocity tables were built for

    def set_courses(self, courses: Sequence[Course]) -> None:
        """Fly ``courses[i]`` in row i; with a factory, plans each new course once (all rows start afresh)."""
        courses = list(courses)
        if self._factory is None:
            self._ensure_planned(courses)  # refuses another course than the planner's
            known = self.rows.course
            assert known is not None  # the planner's course, planned in the constructor
            self.rows.set_courses([known] * len(courses))  # equal courses share the one plan
            return
        self.rows.set_courses(courses)
        self._ensure_planned(courses)

    def _ensure_planned(self, courses: Sequence[Course]) -> None:
        """Plan each course not planned yet (with a fixed planner: refuse another course than its own)."""
        factory = self._factory
        for c in courses:
            if id(c) in self._table and self._table[id(c)][0] is c:
                continue
            if factory is None:
                known = self.rows.course
                assert known is not None  # the planner's course, planned in the constructor
                if c != known:
                    raise ValueError(
                        f"this policy's planner is for course {known.name!r}, not {c.name!r}; give "
                        "WaypointPolicy a planner factory to fly other courses"
                    )
                self._table[id(c)] = (c, *self._table[id(known)][1:])  # an equal course: the same plan
            else:
                self._table[id(c)] = (c, *_plan(factory(c)))

    def reset(self, index=None) -> None:
        if hasattr(self.network, "reset"):
            self.network.reset(index)
        self.rows.reset(index)

    def inputs(self, obs: np.ndarray, info: Any = None) -> np.ndarray:
        """The network's ``(n, 8)`` inputs for observation batch ``obs`` (advances the waypoint tracking);
        ``info``: the environment's info of ``obs`` (see the class docstring)."""
        batch, _ = check_course_observation(obs)
        n = len(batch)
        if info is None:
            gate, _ = self.rows.locate(batch)
        else:
            gate, _, started = self.rows.follow(batch, info)
            if self.rows.version != self._version:
                self._ensure_planned(self.rows.courses)
            if started.any() and hasattr(self.network, "reset"):
                self.network.reset(np.flatnonzero(started))
        if self.rows.version != self._version:
            self._version = self.rows.version
            m = max(c.num_waypoints for c in self.rows.courses)
            self._velocities, self._offsets = np.zeros((n, m, 2)), np.zeros((n, m, 2))
            for i, c in enumerate(self.rows.courses):
                self._velocities[i, : c.num_waypoints] = self._table[id(c)][1]
                self._offsets[i, : c.num_waypoints] = self._table[id(c)][2]
        rows = np.arange(n)
        relative = batch[:, :6].copy()
        relative[:, :2] -= self._offsets[rows, gate]
        return np.concatenate([relative, self._velocities[rows, gate]], axis=1)

    def act(self, obs: np.ndarray, info: Any = None) -> np.ndarray:
        """Throttles for ``obs``; ``info``: the environment's info of ``obs`` (see the class docstring)."""
        single = np.ndim(obs) == 1
        x = self.inputs(obs, info)
        return np.asarray(self.network.act(x[0] if single else x), dtype=float)


def _plan(planner: PassVelocityPlanner) -> tuple[np.ndarray, np.ndarray]:
    return planned_velocities(planner), planned_offsets(planner)
