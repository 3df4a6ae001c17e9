"""Pass velocities from the multi-phase expert, planned once per course (issue 24).

:class:`ExpertPassVelocities` is a :class:`policies.waypoint_policy.PassVelocityPlanner`:
it solves the course's multi-phase optimal-control problem
(:func:`expert.course_ocp.solve_course_of`, gates passed within their radius) once,
at construction, and answers each gate's optimal pass velocity from that solution.
Hand it, or :func:`expert_planner` (a factory for many courses), to
:class:`policies.waypoint_policy.WaypointPolicy`. The solver-free alternative is
:class:`policies.waypoint_policy.ClosedFormPassVelocities`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from policies.waypoint_policy import ClosedFormPassVelocities, check_gate_index
from quad2d_env.config import Quad2DConfig
from quad2d_env.courses import Course

from .course_ocp import CourseSolution, solve_course, solve_course_of

__all__ = ["ExpertPassVelocities", "expert_planner", "ClosedFormPassVelocities"]


class ExpertPassVelocities:
    """The multi-phase expert's optimal velocity at each waypoint of ``course`` (the stop: rest).

    Args:
        course: the course.
        eps: the expert's power weight in [0, 1] (that of the network it feeds).
        K: Hermite-Simpson nodes per phase.
        config: physics and flight box (default ``Quad2DConfig()``).
        solution: an already solved :class:`~expert.course_ocp.CourseSolution` of this
            course, used instead of solving again.
        plan_radius: plan the passes within this distance of each gate's centre, m (at most
            the course's radius; None: the course's radius). The policy then aims at the
            planned pass points (:meth:`pass_offset`): a smaller radius keeps them inside
            the gate by a margin for the network's miss.
        **kwargs: more keywords of :func:`~expert.course_ocp.solve_course`.

    Raises:
        RuntimeError: the course's problem did not solve (naming the cause); there are
            then no optimal pass velocities to give.
    """

    def __init__(
        self,
        course: Course,
        eps: float,
        K: int = 81,
        config: Quad2DConfig | None = None,
        solution: CourseSolution | None = None,
        plan_radius: float | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(course, Course):
            raise ValueError(f"course must be a quad2d_env.courses.Course, got {type(course).__name__}")
        self.course, self.eps = course, float(eps)
        if solution is not None:
            self.solution = solution
        elif plan_radius is None:
            self.solution = solve_course_of(course, eps, K, config=config, **kwargs)
        else:
            if not (isinstance(plan_radius, (int, float)) and 0 < plan_radius):
                raise ValueError(f"plan_radius must be a number > 0 m, got {plan_radius!r}")
            radius = min(float(plan_radius), course.radius)
            self.solution = solve_course(
                course.start, course.gates, eps, K, gate_radius=radius, config=config, **kwargs
            )
        if not self.solution.success:
            raise RuntimeError(
                f"the multi-phase expert did not solve course {course.name!r} (eps={eps:g}): {self.solution.cause}"
            )

    def pass_velocity(self, gate_index: int) -> tuple[float, float]:
        vx, vz = self.solution.pass_velocities[check_gate_index(self.course, gate_index)]
        return float(vx), float(vz)

    def pass_offset(self, gate_index: int) -> tuple[float, float]:
        """Where the optimum passes gate ``gate_index``, relative to its centre, m (the stop: 0)."""
        k = check_gate_index(self.course, gate_index)
        if k == self.course.num_waypoints - 1:
            return 0.0, 0.0
        dx, dz = self.solution.pass_states[k, :2] - self.course.gates[k]
        return float(dx), float(dz)


def expert_planner(eps: float, **kwargs: Any) -> Callable[[Course], ExpertPassVelocities]:
    """A planner factory ``course -> ExpertPassVelocities(course, eps, **kwargs)`` for a waypoint policy.

    The factory remembers what it solved: an equal course (same name, start, gates and
    radius) gets the same planner without a new solve, so one factory shared by the
    policies of several delays solves each course once.
    """
    solved: dict[tuple, ExpertPassVelocities] = {}

    def make(course: Course) -> ExpertPassVelocities:
        key = (course.name, course.radius, course.start.tobytes(), course.gates.tobytes())
        if key not in solved:
            solved[key] = ExpertPassVelocities(course, eps, **kwargs)
        return solved[key]

    return make
