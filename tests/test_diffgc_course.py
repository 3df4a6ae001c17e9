"""DiffG&C through waypoints: the multi-segment minimum-snap spline, its time allocation, and the tracking."""

import gymnasium as gym
import numpy as np
import pytest

from policies.diffgc import _basis, _coefficients, initial_derivatives
from policies.diffgc_course import DiffGCCourse, _violation, plan_course, spline_coefficients
from quad2d_env import Quad2DConfig
from quad2d_env.courses import Course, named_course, random_course

CFG = Quad2DConfig()
WAYPOINTS = np.array([[3.0, 2.0], [6.0, -1.0], [9.0, 0.5]])
START = np.array([0.0, 0.0, 0.5, -0.2, 0.1, 0.0])


def _derivs_at_ends(coef, durations, order):
    """(value at s=0, value at s=1) of each segment's derivative, (n, 2) each."""
    T = durations[:, None] ** order
    return (np.einsum("k,nak->na", _basis(0.0, order), coef) / T, np.einsum("k,nak->na", _basis(1.0, order), coef) / T)


@pytest.mark.parametrize("k", [2, 4])
def test_spline_passes_the_waypoints_continuously_and_stops_at_rest(k):
    durations = np.array([1.7, 2.3, 3.1])
    start = initial_derivatives(np.r_[0.0, 0.0, START[2:]], CFG)
    start[0] = START[:2]
    coef = spline_coefficients(start[:k], WAYPOINTS, durations)
    begin, end = _derivs_at_ends(coef, durations, 0)
    np.testing.assert_allclose(end, WAYPOINTS, atol=1e-9)
    np.testing.assert_allclose(begin[1:], WAYPOINTS[:-1], atol=1e-9)
    for order in range(1, 7):
        begin, end = _derivs_at_ends(coef, durations, order)
        np.testing.assert_allclose(end[:-1], begin[1:], atol=1e-7 * 10**order)
        if order < 4:
            np.testing.assert_allclose(end[-1], 0.0, atol=1e-9)
    for order in range(k):
        np.testing.assert_allclose(_derivs_at_ends(coef, durations, order)[0][0], start[order], atol=1e-9)


def test_one_segment_is_diffgcs_polynomial():
    obs = np.array([-4.0, 1.0, 0.3, 0.2, 0.05, 0.01])
    target = np.array([2.0, -1.0])
    start = initial_derivatives(obs, CFG)
    single = _coefficients(start, 2.5)  # relative to the target
    absolute = start.copy()
    absolute[0] += target
    coef = spline_coefficients(absolute, target[None], np.array([2.5]))[0]
    s = np.linspace(0, 1, 30)
    np.testing.assert_allclose(_basis(s, 0) @ coef.T, _basis(s, 0) @ single.T + target, atol=1e-9)


def test_allocation_is_the_fastest_common_scale_within_the_throttle_limits():
    plan = plan_course(START, WAYPOINTS, CFG, start="state", allocation="common")
    assert plan.feasible
    t = np.linspace(0.0, plan.tf, 20_000)
    d = [plan.derivatives(t, k) for k in (1, 2, 3, 4)]
    from policies.diffgc import _flatness

    u = _flatness(*d, CFG)["u"]
    assert u.min() >= -1e-3 and u.max() <= 1 + 1e-3
    derivs = initial_derivatives(np.r_[0.0, 0.0, START[2:]], CFG)
    derivs[0] = START[:2]
    assert _violation(derivs, WAYPOINTS, plan.durations * 0.99, CFG, 400) > 0
    legs = plan.stop_to_stop
    ratios = [r / r[0] for r in (legs, np.sqrt(legs * legs.mean()))]  # one of the two ratio sets, scaled
    assert any(np.allclose(plan.durations / plan.durations[0], r) for r in ratios)


def test_per_segment_allocation_is_no_slower_and_still_feasible():
    common = plan_course(START, WAYPOINTS, CFG, start="state", allocation="common")
    per = plan_course(START, WAYPOINTS, CFG, start="state")
    assert per.feasible and per.tf <= common.tf + 1e-9
    derivs = initial_derivatives(np.r_[0.0, 0.0, START[2:]], CFG)
    derivs[0] = START[:2]
    assert _violation(derivs, WAYPOINTS, per.durations, CFG, 200) == 0.0


def _fly(course, policy, delay=0.0):
    env = gym.make("Quad2DWaypoints-v0", course=course, max_episode_steps=4000, hold_time=0.5, delay=delay)
    obs, info = env.reset()
    policy.reset()
    gates = []
    while True:
        obs, _, term, trunc, info = env.step(policy.act(obs).astype(np.float32))
        gates.append(info["gate"])
        if term or trunc:
            return info, gates


def test_diffgc_course_flies_the_zigzag_to_completion_on_its_plan():
    course = named_course("zigzag")
    policy = DiffGCCourse(CFG, course)
    info, _ = _fly(course, policy)
    assert info["completed"] and not info["failed"] and info["gates_passed"] == 3
    assert abs(info["course_time"] - 0.5 - policy.plans[0].tf) < 1.0  # the hold, then the plan's time


def test_batch_with_set_courses_matches_row_by_row_and_follows_the_gate():
    courses = [named_course("zigzag"), Course("short", WAYPOINTS, 0.4, START)]
    batch = DiffGCCourse(CFG)
    batch.set_courses(courses)
    singles = [DiffGCCourse(CFG, c) for c in courses]
    from quad2d_env.course_episode import CourseEpisodes

    episodes = CourseEpisodes(CFG, 2, courses[0])
    episodes.reset(None, courses)
    obs = episodes.observe()
    for step in range(2000):
        ub = batch.act(obs)
        np.testing.assert_array_equal(batch.rows.gate, episodes.gate)  # the tracker knows the gate in force
        if step < 200:
            us = np.array([p.act(o) for p, o in zip(singles, obs)])
            np.testing.assert_allclose(ub, us, atol=1e-12)
        obs = episodes.step(ub)[0]
        if episodes.gate.min() >= 2:
            break
    assert episodes.gate.min() >= 2


def test_plan_stays_inside_the_flight_box_where_uneven_leg_times_would_bulge_out():
    """random-23: with the stop-to-stop leg times as ratios the spline swings 30 m out of the box."""
    course = random_course(23)
    plan = plan_course(course.start, course.gates, CFG)
    assert plan.feasible
    t = np.linspace(0.0, plan.tf, 5000)
    seg = np.clip(np.searchsorted(plan.starts, t, side="right") - 1, 0, course.num_waypoints - 1)
    assert np.all(np.abs(plan.position(t) - course.gates[seg]) <= np.asarray(CFG.flight_box) - 2.0 + 1e-6)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="allocation"):
        DiffGCCourse(CFG, allocation="greedy")
    with pytest.raises(ValueError, match="finite"):
        plan_course(np.array([np.nan, 0, 0, 0, 0, 0]), WAYPOINTS)
    with pytest.raises(ValueError, match="waypoints"):
        plan_course(START, np.zeros((0, 2)))
    policy = DiffGCCourse(CFG)
    with pytest.raises(ValueError, match="set_courses"):
        policy.act(np.zeros(8))
    with pytest.raises(ValueError, match="shape"):
        DiffGCCourse(CFG, named_course("zigzag")).act(np.zeros(7))
    other = DiffGCCourse(CFG, named_course("slalom"))
    env = gym.make("Quad2DWaypoints-v0", course="zigzag")
    obs, _ = env.reset()
    with pytest.raises(ValueError, match="offsets"):
        other.act(obs)
