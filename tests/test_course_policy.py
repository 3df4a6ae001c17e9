"""Pass-velocity planners (expert, closed form) and the waypoint policy that feeds them to a network."""

import numpy as np
import pytest

from expert.course_ocp import solve_course_of
from expert.course_policy import ExpertPassVelocities, expert_planner
from policies.diffgc_course import DiffGCCourse
from policies.gcnet import GCNetConfig, GCNetPolicy
from policies.waypoint_policy import (
    ClosedFormPassVelocities,
    PassVelocityPlanner,
    WaypointPolicy,
    max_acceleration,
    planned_offsets,
    planned_velocities,
)
from quad2d_env import Quad2DConfig
from quad2d_env.course_episode import CourseEpisodes
from quad2d_env.courses import NAMED_COURSES, Course, named_course, random_course
from quad2d_env.dynamics import hover_state

CFG = Quad2DConfig()
SMALL = Course("small", np.array([[3.0, 1.0], [6.0, 0.0]]), 0.5, hover_state(0.0, 0.0))


def _network(seed=0):
    """A real, untrained goal-conditioned G&CNet (8 inputs)."""
    import torch

    from policies.gcnet_torch import GCNet

    torch.manual_seed(seed)
    return GCNetPolicy(GCNet(GCNetConfig(hidden=(16, 16), inputs=8)), "untrained")


def test_expert_planner_gives_the_course_solutions_pass_velocities():
    planner = ExpertPassVelocities(SMALL, 0.2, K=21)
    solution = solve_course_of(SMALL, 0.2, 21)
    assert isinstance(planner, PassVelocityPlanner) and solution.success
    v = planned_velocities(planner)
    np.testing.assert_allclose(v, solution.pass_velocities, atol=1e-6)
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-6)
    again = ExpertPassVelocities(SMALL, 0.2, solution=solution)
    assert again.pass_velocity(0) == tuple(float(x) for x in solution.pass_velocities[0])
    with pytest.raises(ValueError, match="gate_index"):
        planner.pass_velocity(2)


@pytest.mark.parametrize(
    "course", list(NAMED_COURSES.values()) + [random_course(s) for s in range(20)], ids=lambda c: c.name
)
def test_closed_form_velocities_are_finite_within_the_limits_and_zero_at_the_stop(course):
    planner = ClosedFormPassVelocities(course, CFG.params)
    v = planned_velocities(planner)
    assert np.all(np.isfinite(v)) and np.array_equal(v[-1], [0.0, 0.0])
    assert planner.pass_velocity(course.num_waypoints - 1) == (0.0, 0.0)
    points = np.vstack([course.start[:2], course.gates])
    legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
    climb = max_acceleration(np.array([0.0, 1.0]), CFG.params)  # the least of any direction
    bound = planner.fraction * np.sqrt(2 * climb * np.minimum(legs[:-1], legs[1:]))
    assert np.all(np.linalg.norm(v[:-1], axis=1) <= bound + 1e-9)


def test_closed_form_follows_the_bisector_and_stops_for_a_reversal():
    straight = Course("line", np.array([[4.0, 0.0], [8.0, 0.0]]), 0.5, hover_state(0.0, 0.0))
    vx, vz = ClosedFormPassVelocities(straight).pass_velocity(0)
    assert vx > 0 and vz == 0.0
    back = Course("back", np.array([[4.0, 0.0], [0.0, 0.0]]), 0.5, hover_state(-4.0, 0.0))
    assert ClosedFormPassVelocities(back).pass_velocity(0) == (0.0, 0.0)
    assert (
        max_acceleration(np.array([0.0, 1.0]))
        < max_acceleration(np.array([1.0, 0.0]))
        < max_acceleration(np.array([0.0, -1.0]))
    )


def test_waypoint_policy_feeds_the_network_the_relative_state_and_the_gates_velocity():
    """Along a real flight (DiffG&C flies it), the inputs follow the env's gate in force."""
    course = named_course("zigzag")
    planner = ClosedFormPassVelocities(course, CFG.params)
    network = _network()
    policy = WaypointPolicy(network, planner)
    table = planned_velocities(planner)
    pilot = DiffGCCourse(CFG, course)
    episodes = CourseEpisodes(CFG, 1, course)
    episodes.reset()
    obs = episodes.observe()[0]
    seen = set()
    for _ in range(1800):
        x = policy.inputs(obs)[0]
        gate = int(episodes.gate[0])
        seen.add(gate)
        np.testing.assert_allclose(x[:6], obs[:6])
        np.testing.assert_array_equal(x[6:], table[gate])
        obs = episodes.step(pilot.act(obs))[0][0]
    assert seen == {0, 1, 2, 3}  # every gate and the stop (velocity 0) were in force
    policy.reset()
    episodes.reset()
    o = episodes.observe()[0]
    np.testing.assert_array_equal(policy.act(o), network.act(np.r_[o[:6].astype(float), table[0]]))


def test_waypoint_policy_with_a_planner_factory_flies_a_batch_of_courses():
    courses = [named_course("slalom"), random_course(3)]
    policy = WaypointPolicy(_network(), lambda c: ClosedFormPassVelocities(c, CFG.params))
    policy.set_courses(courses)
    episodes = CourseEpisodes(CFG, 2, courses[0])
    episodes.reset(None, courses)
    obs = episodes.observe()
    x = policy.inputs(obs)
    for i, c in enumerate(courses):
        np.testing.assert_array_equal(x[i, 6:], ClosedFormPassVelocities(c, CFG.params).pass_velocity(0))
    assert policy.act(obs).shape == (2, 2)


def test_expert_planner_factory_and_bad_input():
    make = expert_planner(0.2, K=21)
    assert make(SMALL).course is SMALL
    twin = Course("small", SMALL.gates.copy(), SMALL.radius, SMALL.start.copy())
    assert make(twin) is make(SMALL)  # solved once
    with pytest.raises(ValueError, match="planner"):
        WaypointPolicy(_network(), 3.0)
    with pytest.raises(ValueError, match="act"):
        WaypointPolicy(object(), ClosedFormPassVelocities(SMALL))
    fixed = WaypointPolicy(_network(), ClosedFormPassVelocities(SMALL))
    with pytest.raises(ValueError, match="planner factory"):
        fixed.set_courses([named_course("zigzag")])
    with pytest.raises(ValueError, match="fraction"):
        ClosedFormPassVelocities(SMALL, fraction=0.0)
    with pytest.raises(ValueError, match="finite"):
        fixed.act(np.full(8, np.nan))


def test_expert_planner_with_a_plan_radius_aims_at_its_pass_points_inside_the_gate():
    planner = ExpertPassVelocities(SMALL, 0.2, K=21, plan_radius=0.3)
    offsets = planned_offsets(planner)
    assert np.all(np.linalg.norm(offsets[:-1], axis=1) <= 0.3 + 1e-3)
    np.testing.assert_array_equal(offsets[-1], 0.0)
    np.testing.assert_allclose(SMALL.gates[0] + offsets[0], planner.solution.pass_states[0, :2])
    policy = WaypointPolicy(_network(), planner)
    episodes = CourseEpisodes(CFG, 1, SMALL)
    episodes.reset()
    obs = episodes.observe()[0]
    x = policy.inputs(obs)[0]
    np.testing.assert_allclose(x[:2], obs[:2] - offsets[0], rtol=1e-6)  # relative to the pass point
    np.testing.assert_array_equal(x[6:], planned_velocities(planner)[0])
    assert np.array_equal(planned_offsets(ClosedFormPassVelocities(SMALL)), np.zeros((2, 2)))  # centres


def test_a_planner_offset_outside_its_gate_is_refused():
    class Outside:
        course = SMALL

        def pass_velocity(self, k):
            return (1.0, 0.0)

        def pass_offset(self, k):
            return (0.6, 0.0)

    with pytest.raises(ValueError, match="outside the gates"):
        WaypointPolicy(_network(), Outside())
