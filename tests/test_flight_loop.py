"""One flight loop for both tasks: a target flight is a one-waypoint course flight."""

import numpy as np
import pytest

from evaluate.course_suite import fly_courses
from evaluate.rollout import CourseFlight, TargetFlight, fly_batch, fly_loop
from evaluate.suites import box_starts
from policies.cascaded_pd import CascadedPD
from quad2d_env.config import Quad2DConfig
from quad2d_env.courses import Course


class _TargetPolicy:
    """Cascaded PD on the first six observation entries (a course's lookahead offsets are zeros at its stop),
    its throttles rounded to float32 as the target flight sends them."""

    def __init__(self, config: Quad2DConfig) -> None:
        self.pd = CascadedPD(config.params)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.pd.act(np.asarray(obs)[:, :6]), dtype=np.float32)


def _recorder(seen: list):
    """An ``on_step`` that keeps each step's states and live mask."""
    return lambda step, episodes, live: seen.append((step, episodes.sim.states.copy(), live))


@pytest.mark.parametrize("delay", [0.0, 0.018])
def test_a_target_flight_is_a_one_waypoint_course_flight(delay):
    config = Quad2DConfig(delay=delay, max_episode_time=6.0)
    target = np.asarray(config.target, dtype=float)
    starts = box_starts(config, 8, 0)
    starts[:, :2] += target
    stops = [Course(f"stop{i}", target[None], 0.5, s) for i, s in enumerate(starts)]

    target_seen: list = []
    course_seen: list = []
    as_target = fly_loop(TargetFlight(config, starts, target), _TargetPolicy(config), _recorder(target_seen))
    as_course = fly_loop(CourseFlight(config, stops), _TargetPolicy(config), _recorder(course_seen))

    flights = as_target.flights
    assert flights is not None and flights.arrived.any()
    # Step for step the same states of the drones still flying (a finished drone's later samples
    # are no part of its flight: the course freezes its observation, the target does not).
    assert len(target_seen) == len(course_seen)
    for (k, x, live), (k2, x2, live2) in zip(target_seen, course_seen):
        assert k == k2 and np.array_equal(live, live2) and np.array_equal(x[live], x2[live])
    np.testing.assert_array_equal(flights.arrival_time, as_course.course_time)
    np.testing.assert_array_equal(flights.failed, as_course.failed)
    np.testing.assert_array_equal(flights.success, as_course.completed)
    np.testing.assert_array_equal(flights.t[flights.end], as_course.end)

    # And through the two public entry points.
    again = fly_batch(_TargetPolicy(config), config, starts, target)
    assert np.array_equal(again.arrival_time, flights.arrival_time, equal_nan=True)
    table = fly_courses(_TargetPolicy(config), config, stops)
    expected = np.where(flights.success, flights.arrival_time, np.nan)
    np.testing.assert_array_equal(table["course_time"].to_numpy(), expected)
