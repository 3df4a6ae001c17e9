"""The multi-phase expert flies a waypoint course optimally (issue 24, requirement 1).

Real IPOPT, two waypoints and K = 21 nodes per phase: enough for every claim.
"""

import math

import numpy as np
import pytest

from expert.course_ocp import CourseSolution, solve_course, verify_course
from expert.quadrotor_ocp import Tolerance, solve_one

START = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
WAYPOINTS = np.array([[4.0, 2.0], [8.0, 0.0]])
EPS, K = 0.2, 21


@pytest.fixture(scope="module")
def course() -> CourseSolution:
    return solve_course(START, WAYPOINTS, EPS, K)


def test_course_solve_verifies_by_resimulation_through_every_waypoint(course):
    assert course.success and course.verification.ok, course.cause
    assert np.all(course.verification.gate_distance <= 0.1)
    np.testing.assert_allclose(course.pass_states[:, :2], WAYPOINTS, atol=1e-9)
    np.testing.assert_allclose(course.trajectory.x[0], START)


def test_the_last_waypoint_is_a_stop_at_rest_and_the_others_are_passed_at_speed(course):
    np.testing.assert_allclose(course.pass_states[-1], [*WAYPOINTS[-1], 0, 0, 0, 0], atol=1e-9)
    assert np.hypot(*course.pass_velocities[0]) > 1.0


def test_multi_phase_optimum_is_no_slower_than_the_sum_of_its_legs_flown_stop_to_stop(course):
    assert len(course.legs) == 2 and all(leg.success for leg in course.legs)
    assert course.stop_to_stop_time == pytest.approx(sum(leg.tf for leg in course.legs))
    assert course.total_time <= course.stop_to_stop_time
    assert course.cost <= sum(leg.cost for leg in course.legs) + 1e-9


def test_phase_times_sum_to_the_course_time_and_pass_times_accumulate_them(course):
    assert course.total_time == pytest.approx(course.phase_times.sum())
    np.testing.assert_allclose(course.pass_times, np.cumsum(course.phase_times))
    np.testing.assert_allclose(course.trajectory.t[-1], course.total_time)


def test_a_one_waypoint_course_is_the_single_target_problem():
    single = solve_one(START - [5.0, -3.0, 0, 0, 0, 0], EPS, K)
    c = solve_course(START, [[5.0, -3.0]], EPS, K, legs=False)
    assert c.success and c.total_time == pytest.approx(single.tf, rel=1e-5)
    assert c.cost == pytest.approx(single.cost, rel=1e-5)


def test_passing_within_a_gate_radius_stays_inside_it_and_is_no_slower_than_passing_exactly(course):
    gated = solve_course(START, WAYPOINTS, EPS, K, gate_radius=0.5)
    assert gated.success and gated.verification.ok, gated.cause
    assert np.hypot(*(gated.pass_states[0, :2] - WAYPOINTS[0])) <= 0.5 + 1e-6
    assert gated.total_time <= course.total_time


def test_a_straight_line_warm_start_finds_the_optimum_the_legs_find(course):
    c = solve_course(START, WAYPOINTS, EPS, K, legs=False)
    assert c.success and c.guess == "straight_line" and math.isnan(c.stop_to_stop_time)
    assert c.total_time == pytest.approx(course.total_time, rel=1e-4)


def test_a_failed_course_solve_is_recorded_and_never_returned_as_a_solution():
    c = solve_course(START, WAYPOINTS, EPS, K, tolerance=Tolerance(position=1e-9), legs=False)
    assert not c.success and c.trajectory is None and math.isnan(c.total_time)
    assert c.cause.startswith("verification:") and c.attempts and not c.attempts[-1].verified


def test_verification_rejects_a_course_flown_with_the_wrong_controls(course):
    phases = course.trajectory.phases
    bad = type(course.trajectory)((phases[0], phases[0]))  # the first leg's controls twice
    assert not verify_course(bad, WAYPOINTS).ok


@pytest.mark.parametrize(
    "start, waypoints, kw, match",
    [
        (START, [4.0, 2.0], {}, r"waypoints must be an \(n, 2\) array.*shape \(2,\)"),
        (START, [[4.0, 2.0, 1.0]], {}, r"waypoints must be an \(n, 2\) array.*shape \(1, 3\)"),
        (START, np.zeros((0, 2)), {}, r"n >= 1"),
        (START, [[4.0, 2.0], [math.nan, 0.0]], {}, r"waypoint 1 is not finite"),
        (START, [[4.0, 2.0], [40.0, 0.0]], {}, r"waypoint 1 .* outside the flight box.*from waypoint 0"),
        (START, [[-31.0, 0.0]], {}, r"waypoint 0 .* outside the flight box.*from the start"),
        (START[:5], WAYPOINTS, {}, r"initial state must have 6 entries"),
        ([0, 0, math.nan, 0, 0, 0], WAYPOINTS, {}, r"initial state must be finite"),
        (START, WAYPOINTS, {"gate_radius": -1.0}, r"gate_radius must be"),
        (START, WAYPOINTS, {"eps": 1.5}, r"eps must lie in \[0, 1\]"),
        (START, WAYPOINTS, {"K": 2}, r"K \(Hermite-Simpson nodes per phase\) must be an integer >= 3"),
    ],
)
def test_bad_course_inputs_are_refused_with_errors_naming_what_is_wrong(start, waypoints, kw, match):
    kw = {"eps": EPS, "K": K, **kw}
    with pytest.raises(ValueError, match=match):
        solve_course(start, waypoints, kw.pop("eps"), kw.pop("K"), **kw)


# --- multi-start (issue 31) -----------------------------------------------------------
def test_every_course_start_runs_without_the_early_stop_and_the_cheapest_verified_wins():
    c = solve_course(START, WAYPOINTS, EPS, K, agree=None)
    names = [s.name for s in c.starts_tried]
    assert names == ["stop_to_stop", "straight_line", "straight_short", "straight_long"]  # mirror: no library
    kept = [s.cost for s in c.starts_tried if s.verified is not False]
    assert c.success and c.cost == pytest.approx(min(kept), rel=1e-6)  # ties within TIE_RTOL keep the earlier
    assert c.guess == next(s.name for s in c.starts_tried if s.verified)
    assert c.cost_spread == pytest.approx((max(kept) - min(kept)) / min(kept))


def test_the_course_starts_stop_once_two_agree(course):
    assert [s.name for s in course.starts_tried] == ["stop_to_stop", "straight_line"]
    assert course.cost_spread <= 1e-4


def test_the_mirrored_course_from_a_library_is_a_solution_of_the_course_with_the_same_cost(course):
    from expert.warmstart import SolutionLibrary, Trajectory

    rng = np.random.default_rng(5)
    starts = rng.uniform([-8, -8, -2, -2, -0.3, 0], [8, 8, 2, 2, 0.3, 0], size=(6, 6))
    library = SolutionLibrary([Trajectory.from_solution(solve_one(x, EPS, K).solution) for x in starts], EPS)
    c = solve_course(START, WAYPOINTS, EPS, K, starts="mirror", library=library)
    assert c.success and c.guess == "mirror" and c.verification.ok
    np.testing.assert_allclose(c.trajectory.x[0], START)
    assert c.cost == pytest.approx(course.cost, rel=1e-5)


def test_a_course_start_that_fails_is_recorded_and_never_used():
    c = solve_course(START, WAYPOINTS, EPS, K, tolerance=Tolerance(position=1e-9), legs=False, agree=None)
    assert not c.success and c.guess == "" and len(c.starts_tried) == 3
    assert all(s.verified is False and s.cause for s in c.starts_tried)


def test_an_unknown_course_start_is_a_clear_error():
    with pytest.raises(ValueError, match="course starts"):
        solve_course(START, WAYPOINTS, EPS, K, starts="stop_to_stop,magic")
