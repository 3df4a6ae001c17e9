"""DiffG&C through waypoints: the multi-segment minimum-snap spline, its time allocation, and the tracking."""

import dataclasses
from collections import OrderedDict
from typing import cast

import gymnasium as gym
import numpy as np
import pytest

from policies import diffgc_course
from policies.diffgc import _coefficients, flatness, initial_derivatives, poly_basis, snap_gram
from policies.diffgc_course import CoursePlan, DiffGCCourse, _violation, course_plan, plan_course, spline_coefficients
from quad2d_env import Quad2DConfig
from quad2d_env.courses import Course, named_course, random_course

CFG = Quad2DConfig()
WAYPOINTS = np.array([[3.0, 2.0], [6.0, -1.0], [9.0, 0.5]])
START = np.array([0.0, 0.0, 0.5, -0.2, 0.1, 0.0])


def _derivs_at_ends(coef, durations, order):
    """(value at s=0, value at s=1) of each segment's derivative, (n, 2) each."""
    T = durations[:, None] ** order
    return (
        np.einsum("k,nak->na", poly_basis(0.0, order), coef) / T,
        np.einsum("k,nak->na", poly_basis(1.0, order), coef) / T,
    )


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
    np.testing.assert_allclose(poly_basis(s, 0) @ coef.T, poly_basis(s, 0) @ single.T + target, atol=1e-9)


def test_allocation_is_the_fastest_common_scale_within_the_throttle_limits():
    plan = plan_course(START, WAYPOINTS, CFG, start="state", allocation="common")
    assert plan.feasible
    t = np.linspace(0.0, plan.tf, 20_000)
    d = [plan.derivatives(t, k) for k in (1, 2, 3, 4)]
    from policies.diffgc import flatness

    u = flatness(*d, CFG)["u"]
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
    assert abs(info["completion_time"] - 0.5 - policy.plans[0].tf) < 1.0  # the plan's time, then the hold
    assert info["course_time"] <= info["completion_time"] - 0.5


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


# --- caches: the fixed sample-point basis, the constraint rows, the plan memo -----------------------


def _spline_row_by_row(start, waypoints, durations):
    """spline_coefficients as first written: every row built from poly_basis, no cache."""
    n, k = len(waypoints), len(start)
    T = np.asarray(durations, dtype=float)
    rows, rhs = [], []

    def row(seg_terms, value):
        r = np.zeros(n * 8)
        for seg, b in seg_terms:
            r[seg * 8 : (seg + 1) * 8] += b
        rows.append(r)
        rhs.append(np.broadcast_to(value, (2,)))

    for d in range(k):
        row([(0, poly_basis(0.0, d))], start[d] * T[0] ** d)
    for i in range(n - 1):
        row([(i, poly_basis(1.0, 0))], waypoints[i])
        row([(i + 1, poly_basis(0.0, 0))], waypoints[i])
        for d in range(1, 7):
            row([(i, poly_basis(1.0, d)), (i + 1, -poly_basis(0.0, d) * (T[i] / T[i + 1]) ** d)], 0.0)
    row([(n - 1, poly_basis(1.0, 0))], waypoints[-1])
    for d in range(1, 4):
        row([(n - 1, poly_basis(1.0, d))], 0.0)
    A, b = np.array(rows), np.array(rhs)
    H = np.kron(np.diag((T.mean() / T) ** 7), snap_gram())
    m = len(A)
    kkt = np.block([[2.0 * H, A.T], [A, np.zeros((m, m))]])
    sol = np.linalg.solve(kkt, np.vstack([np.zeros((n * 8, 2)), b]))
    return sol[: n * 8].reshape(n, 8, 2).transpose(0, 2, 1)


def _violation_uncached(start, waypoints, durations, config, samples):
    """_violation as first written: the sample basis computed at every call."""
    coef = _spline_row_by_row(start, waypoints, durations)
    s = np.linspace(0.0, 1.0, samples)
    d = [np.einsum("sk,nak->nsa", poly_basis(s, k), coef) / durations[:, None, None] ** k for k in range(5)]
    u = flatness(d[1], d[2], d[3], d[4], config)["u"]
    lo, hi = config.throttle_limits
    outside = np.abs(d[0] - waypoints[:, None, :]) - (np.asarray(config.flight_box) - 2.0)
    return float(max(0.0, lo - u.min(), u.max() - hi) + max(0.0, outside.max()))


def test_cached_spline_and_violation_equal_the_uncached_ones_bit_for_bit():
    rng = np.random.default_rng(7)
    for _ in range(50):
        n, k = int(rng.integers(1, 8)), int(rng.choice([2, 4]))
        start, wp = rng.normal(size=(k, 2)) * 5, rng.normal(size=(n, 2)) * 10
        T = np.exp(rng.normal(size=n)) * 3
        assert np.array_equal(spline_coefficients(start, wp, T), _spline_row_by_row(start, wp, T))
        assert _violation(start, wp, T, CFG, 200) == _violation_uncached(start, wp, T, CFG, 200)


def test_cached_plan_equals_the_uncached_plan_bit_for_bit(monkeypatch):
    cached = plan_course(START, WAYPOINTS, CFG)
    monkeypatch.setattr(diffgc_course, "_violation", _violation_uncached)
    monkeypatch.setattr(diffgc_course, "spline_coefficients", _spline_row_by_row)
    uncached = plan_course(START, WAYPOINTS, CFG)
    for name in ("coef", "durations", "stop_to_stop"):
        assert np.array_equal(getattr(cached, name), getattr(uncached, name))
    assert (cached.feasible, cached.iterations) == (uncached.feasible, uncached.iterations)


def test_auto_start_is_the_faster_of_the_state_and_free_plans():
    auto = plan_course(START, WAYPOINTS, CFG)
    best = min((plan_course(START, WAYPOINTS, CFG, start=m) for m in ("state", "free")), key=lambda p: p.tf)
    assert np.array_equal(auto.coef, best.coef) and np.array_equal(auto.durations, best.durations)


class _ReadRecorder:
    """A config that records which of its fields are read."""

    def __init__(self, config):
        self._config, self.read = config, set()

    def __getattr__(self, name):
        self.read.add(name)
        return getattr(self._config, name)


def test_plan_reads_only_the_config_fields_the_memo_keys_on():
    config = _ReadRecorder(CFG)
    plan_course(START, WAYPOINTS[:2], cast(Quad2DConfig, config), allocation="common")
    assert config.read and config.read <= {"params", "throttle_limits", "flight_box"}


def test_memo_key_ignores_the_delay_and_motor_lag_but_not_the_physics_limits_box_or_state():
    def key(config, state=START):
        return diffgc_course._plan_key(state, WAYPOINTS, config, 200, "per_segment")

    assert key(dataclasses.replace(CFG, delay=0.018, motor_time_constant=0.02)) == key(CFG)
    others = [
        key(dataclasses.replace(CFG, params=CFG.params.scaled(mass=1.01))),
        key(dataclasses.replace(CFG, throttle_limits=(0.05, 0.95))),
        key(dataclasses.replace(CFG, flight_box=(20.0, 20.0))),
        key(CFG, START + 1e-12),
    ]
    assert all(k != key(CFG) for k in others) and len(set(others)) == len(others)


def test_plan_memo_keeps_at_most_its_size_dropping_the_least_recently_used(monkeypatch):
    monkeypatch.setattr(diffgc_course, "_plan_memo", OrderedDict())
    monkeypatch.setattr(diffgc_course, "PLAN_MEMO_SIZE", 2)
    made = []

    def fake_plan(state, waypoints, config, samples, allocation):
        made.append(float(state[0]))
        return CoursePlan(np.zeros((1, 2, 8)), np.ones(1), True, 0, np.ones(1))

    monkeypatch.setattr(diffgc_course, "plan_course", fake_plan)
    states = [np.r_[x, START[1:]] for x in (0.0, 1.0, 2.0)]
    first = course_plan(states[0], WAYPOINTS, CFG)
    course_plan(states[1], WAYPOINTS, CFG)
    assert course_plan(states[0], WAYPOINTS, CFG) is first  # used again: now the most recent
    course_plan(states[2], WAYPOINTS, CFG)  # drops states[1], the least recently used
    assert len(diffgc_course._plan_memo) == 2 and made == [0.0, 1.0, 2.0]
    assert course_plan(states[0], WAYPOINTS, CFG) is first
    course_plan(states[1], WAYPOINTS, CFG)
    assert made == [0.0, 1.0, 2.0, 1.0]
    assert not first.durations.flags.writeable  # a remembered plan cannot be changed under its users


def test_planner_for_another_delay_reuses_the_plan_and_flies_the_course_time_of_a_fresh_one(monkeypatch):
    monkeypatch.setattr(diffgc_course, "_plan_memo", OrderedDict())
    course = Course("short", WAYPOINTS, 0.4, START)
    delayed = dataclasses.replace(CFG, delay=0.018)
    first = DiffGCCourse(CFG, course)
    _fly(course, first)
    reusing = DiffGCCourse(delayed, course)
    info, _ = _fly(course, reusing, delay=0.018)
    assert reusing.plans[0] is first.plans[0]
    monkeypatch.setattr(diffgc_course, "_plan_memo", OrderedDict())
    fresh = DiffGCCourse(delayed, course)
    fresh_info, _ = _fly(course, fresh, delay=0.018)
    assert fresh.plans[0] is not first.plans[0]
    assert np.array_equal(fresh.plans[0].coef, reusing.plans[0].coef)
    assert info["completed"] and info["course_time"] == fresh_info["course_time"]
    assert info["completion_time"] == fresh_info["completion_time"]
