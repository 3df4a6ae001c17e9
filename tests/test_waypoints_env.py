"""Quad2DWaypoints-v0: courses, gate passage, completion, rewards, batching and the API checkers."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import quad2d_env  # noqa: F401  (registers the environments)
from policies.cascaded_pd import CascadedPD
from quad2d_env import Quad2DConfig, hover_state
from quad2d_env.course_episode import check_course, segment_passes
from quad2d_env.courses import NAMED_COURSES, Course, named_course, random_course
from quad2d_env.quad2d_waypoints import Quad2DWaypointsEnv
from quad2d_env.waypoints_vector import Quad2DWaypointsVectorEnv

PD = CascadedPD()

# A short course for flights: two gates and a stop, 2-3 m legs (the PD flies it in a few seconds).
SHORT = Course("short", np.array([(2.0, 0.0), (2.0, 2.5), (0.0, 2.5)]), 0.3, hover_state(0.0, 0.0))


def fly(env, steps, policy=PD, **reset):
    """Rows (obs, reward, terminated, truncated, info) of an episode flown by ``policy`` on the state part."""
    obs, _ = env.reset(**reset)
    rows = []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs[:6]))
        rows.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return rows


def pass_by(height, radius=0.5, speed=5.0, **overrides):
    """Fly level at ``speed`` (m/s, decaying by drag) at ``height`` past a gate at the origin; the infos."""
    course = Course("pass-by", np.array([(0.0, 0.0), (0.0, 20.0)]), radius, hover_state(-1.5, height))
    env = Quad2DWaypointsEnv(course=course, **overrides)
    start = hover_state(-1.5, height)
    start[2] = speed
    env.reset(options={"state": start})
    u = env.config.hover_throttle
    infos = [env.step(np.array([u, u]))[4] for _ in range(round(0.6 / env.config.dt))]
    return infos


# -- courses --------------------------------------------------------------------------------
def test_named_courses_are_the_three_fixed_read_only_courses():
    assert sorted(NAMED_COURSES) == ["climb_dive", "slalom", "zigzag"]
    for name, course in NAMED_COURSES.items():
        assert named_course(name) is course
        assert not course.gates.flags.writeable and not course.start.flags.writeable
        with pytest.raises(ValueError):
            course.gates[0, 0] = 1.0


def test_named_courses_lie_inside_the_flight_box_and_start_at_rest():
    config = Quad2DConfig()
    for course in NAMED_COURSES.values():
        check_course(course, config)
        assert np.all(np.abs(np.vstack([course.gates, course.start[:2]])) < np.asarray(config.flight_box))
        np.testing.assert_array_equal(course.start[2:], 0.0)


def test_a_named_course_episode_is_the_same_for_every_seed():
    env = gym.make("Quad2DWaypoints-v0", course="slalom")
    first = [env.reset(seed=s)[0] for s in (0, 1, 2)]
    for obs in first[1:]:
        np.testing.assert_array_equal(obs, first[0])


def test_random_courses_are_deterministic_per_seed():
    assert random_course(7) == random_course(7)
    assert random_course(7) != random_course(8)
    a, b = random_course(np.random.default_rng(3)), random_course(np.random.default_rng(3))
    np.testing.assert_array_equal(a.gates, b.gates)


def test_random_env_courses_are_deterministic_per_seed():
    env = gym.make("Quad2DWaypoints-v0", course="random")
    env.reset(seed=5)
    gates = env.unwrapped.course.gates
    env.reset(seed=6)
    assert not np.array_equal(env.unwrapped.course.gates, gates)
    env.reset(seed=5)
    np.testing.assert_array_equal(env.unwrapped.course.gates, gates)


def test_random_courses_follow_the_stated_distribution():
    config = Quad2DConfig()
    half = np.asarray(config.flight_box) - 20.0  # the default margin
    counts = set()
    for seed in range(200):
        course = random_course(seed, config=config)
        counts.add(course.num_waypoints)
        points = np.vstack([course.start[:2], course.gates])
        legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
        assert np.all((legs >= 3.0) & (legs <= 8.0))
        assert np.all(np.abs(points) <= half)
        np.testing.assert_array_equal(course.start[2:], 0.0)
        assert course.radius == 0.5
    assert counts == {3, 4, 5, 6}


# -- gate passage -----------------------------------------------------------------------------
def test_gate_counts_as_passed_within_its_radius():
    infos = pass_by(0.45)
    assert sum(i["passed"] for i in infos) == 1
    assert infos[-1]["gate"] == 1 and infos[-1]["gates_passed"] == 1


def test_gate_does_not_count_as_passed_outside_its_radius():
    infos = pass_by(0.55)
    assert not any(i["passed"] for i in infos)
    assert infos[-1]["gate"] == 0


def test_gate_crossed_between_two_steps_counts_as_passed():
    # 0.1 s steps at 10 m/s: about 1 m per step, so no step ends within the 0.2 m radius.
    infos = pass_by(0.1, radius=0.2, speed=10.0, dt=0.1, substeps=50)
    ends = np.array([i["state"][:2] for i in infos])
    assert np.all(np.linalg.norm(ends, axis=1) > 0.2)
    assert sum(i["passed"] for i in infos) == 1


def test_segment_check_measures_the_closest_approach_of_the_step():
    p0, p1 = np.array([[-1.0, 0.3], [-1.0, 0.3], [1.0, 1.0]]), np.array([[1.0, 0.3], [-0.5, 0.3], [2.0, 2.0]])
    hit, s = segment_passes(p0, p1, np.zeros((3, 2)), 0.3)
    np.testing.assert_array_equal(hit, [True, False, False])
    np.testing.assert_allclose(s, [0.5, 1.0, 0.0])


def test_a_gate_reached_at_rest_is_passed_without_ending_the_episode_or_the_time_cost():
    course = Course("at-gate", np.array([(0.0, 0.0), (3.0, 0.0)]), 0.3, hover_state(0.0, 0.0))
    env = Quad2DWaypointsEnv(course=course, progress_weight=0.0, gate_bonus=0.0)  # hold_time 0: arrival would end
    env.reset()
    u = env.config.hover_throttle
    _, reward, terminated, truncated, info = env.step(np.array([u, u]))
    assert info["passed"] and info["gate"] == 1
    assert not (terminated or truncated)
    assert reward == pytest.approx(-env.config.dt)


# -- completion and episode end ---------------------------------------------------------------
def test_course_is_complete_only_after_the_last_waypoint_is_held():
    env = gym.make("Quad2DWaypoints-v0", course=SHORT, hold_time=0.3)
    rows = fly(env, 2000)
    infos = [r[4] for r in rows]
    first_arrival = next(k for k, i in enumerate(infos) if i["arrived"])
    assert infos[first_arrival]["gates_passed"] == SHORT.num_waypoints - 1
    assert not any(r[2] for r in rows[:-1]) and rows[-1][2]
    assert infos[-1]["completed"] and infos[-1]["held"]
    assert infos[-1]["hold"] == pytest.approx(0.3)
    # The course time is the first arrival at the stop; the completion time the hold's end.
    assert infos[-1]["completion_time"] == pytest.approx(infos[-1]["t"])
    assert infos[-1]["course_time"] == infos[first_arrival]["t"]
    assert infos[first_arrival]["course_time"] == infos[first_arrival]["t"]
    assert all(i["course_time"] is None for i in infos[:first_arrival])
    assert all(i["completion_time"] is None for i in infos[:-1])
    assert len(rows) - 1 - first_arrival >= env.unwrapped.config.hold_steps


def test_resting_at_the_stop_before_passing_the_gates_does_not_complete_the_course():
    course = Course("stop-first", np.array([(3.0, 0.0), (0.0, 0.0)]), 0.3, hover_state(0.0, 0.0))
    env = gym.make("Quad2DWaypoints-v0", course=course, max_episode_steps=100)
    env.reset()
    u = env.unwrapped.config.hover_throttle
    for _ in range(100):
        _, _, terminated, truncated, info = env.step(np.array([u, u], dtype=np.float32))
        assert not terminated and not info["completed"]
    assert truncated


def test_without_terminate_on_arrival_the_completed_course_hovers_on_to_the_time_limit():
    env = gym.make("Quad2DWaypoints-v0", course=SHORT, terminate_on_arrival=False, max_episode_steps=1500)
    rows = fly(env, 1500)
    assert rows[-1][3] and not rows[-1][2]
    info = rows[-1][4]
    assert info["completed"] and info["course_time"] <= info["completion_time"] < info["t"]


def test_leaving_the_flight_box_around_the_waypoint_in_force_fails_with_the_penalty():
    course = Course("edge", np.array([(0.0, 0.0), (3.0, 0.0)]), 0.3, hover_state(-29.9, 0.0))
    env = Quad2DWaypointsEnv(course=course, progress_weight=0.0, gate_bonus=0.0)
    start = hover_state(-29.9, 0.0)
    start[2] = -20.0
    env.reset(options={"state": start})
    u = env.config.hover_throttle
    _, reward, terminated, _, info = env.step(np.array([u, u]))
    assert terminated and info["failed"]
    assert reward == pytest.approx(-env.config.dt - env.config.failure_penalty)


# -- observation and reward -------------------------------------------------------------------
def test_observation_is_the_state_relative_to_the_next_waypoint_then_the_offsets_ahead():
    course = named_course("zigzag")
    env = Quad2DWaypointsEnv(course=course, lookahead=2)
    obs, _ = env.reset()
    g = course.gates
    np.testing.assert_allclose(obs[:6], np.r_[course.start[:2] - g[0], course.start[2:]], atol=1e-6)
    np.testing.assert_allclose(obs[6:], np.r_[g[1] - g[0], g[2] - g[1]], atol=1e-6)
    assert env.observation_space.shape == (10,)


def test_offsets_past_the_last_waypoint_are_zeros():
    env = Quad2DWaypointsEnv(course=SHORT, lookahead=2)
    obs, _ = env.reset(options={"state": hover_state(*SHORT.gates[0])})
    u = env.config.hover_throttle
    obs = env.step(np.array([u, u]))[0]  # passes gate 0 at once
    np.testing.assert_allclose(obs[6:], np.r_[SHORT.gates[2] - SHORT.gates[1], 0.0, 0.0], atol=1e-6)


def test_offsets_are_all_zeros_when_the_next_waypoint_is_the_stop():
    course = Course("one-gate", np.array([(0.0, 0.0), (3.0, 0.0)]), 0.3, hover_state(0.0, 0.0))
    env = Quad2DWaypointsEnv(course=course, lookahead=2)
    env.reset()
    u = env.config.hover_throttle
    obs = env.step(np.array([u, u]))[0]
    np.testing.assert_array_equal(obs[6:], 0.0)


def test_return_without_progress_and_bonus_is_minus_the_course_time():
    env = gym.make("Quad2DWaypoints-v0", course=SHORT, progress_weight=0.0, gate_bonus=0.0)
    rows = fly(env, 2000)
    info = rows[-1][4]
    assert info["completed"]
    # The time cost stops on the step that arrives at the stop (hold_time 0: the last step).
    assert sum(r[1] for r in rows) == pytest.approx(-(info["course_time"] - env.unwrapped.config.dt))


def test_gate_bonus_is_paid_for_each_gate_and_for_completion():
    returns = [
        sum(r[1] for r in fly(gym.make("Quad2DWaypoints-v0", course=SHORT, gate_bonus=b), 2000)) for b in (0.0, 2.0)
    ]
    assert returns[1] - returns[0] == pytest.approx(2.0 * SHORT.num_waypoints)


def test_progress_pays_the_distance_gained_on_the_waypoint_in_force():
    rows = [fly(gym.make("Quad2DWaypoints-v0", course=SHORT, progress_weight=w), 2000) for w in (0.0, 1.5)]
    _, info0 = gym.make("Quad2DWaypoints-v0", course=SHORT).reset()
    previous = info0["state"][:2]
    for (_, r0, *_), (_, r1, _, _, info) in zip(*rows):
        # The waypoint in force during the step is the one before any pass in it.
        target = SHORT.gates[info["gate"] - int(info["passed"])]
        gained = np.linalg.norm(previous - target) - np.linalg.norm(info["state"][:2] - target)
        assert r1 - r0 == pytest.approx(1.5 * gained, abs=1e-9)
        previous = info["state"][:2]


# -- batching -----------------------------------------------------------------------------------
def test_single_and_vector_env_give_identical_trajectories_from_the_same_seed():
    n, seed, limit, steps = 3, 11, 150, 400
    kwargs = {"course": "random", "param_noise": {"mass": 0.1}, "max_episode_steps": limit}
    vec = Quad2DWaypointsVectorEnv(num_envs=n, **kwargs)
    vobs, _ = vec.reset(seed=seed)
    vrows = []
    for _ in range(steps):
        vobs, vr, vterm, vtrunc, _ = vec.step(PD(vobs[:, :6]))
        vrows.append((vobs, vr, vterm, vtrunc))
    ends = 0
    for i in range(n):
        env = gym.make("Quad2DWaypoints-v0", **kwargs)
        obs, _ = env.reset(seed=seed + i)
        for vobs, vr, vterm, vtrunc in vrows:
            obs, r, term, trunc, _ = env.step(PD(obs[:6]))
            if term or trunc:
                obs, _ = env.reset()  # the vector's same-step autoreset: the next episode's first obs
                ends += 1
            np.testing.assert_array_equal(obs, vobs[i])
            assert (r, term, trunc) == (vr[i], vterm[i], vtrunc[i])
    assert ends >= n  # every drone went through at least one autoreset


def test_sb3_vec_env_gives_the_single_env_trajectories_from_the_same_seed():
    from quad2d_env.waypoints_sb3_vec_env import Quad2DWaypointsSB3VecEnv

    n, seed, steps = 2, 4, 250
    kwargs = {"course": "random", "lookahead": 2, "max_episode_time": 1.0}
    vec = Quad2DWaypointsSB3VecEnv(num_envs=n, seed=seed, **kwargs)
    vobs = vec.reset()
    assert vobs.shape == (n, 10) and vec.observation_space.shape == (10,)
    rows = []
    for _ in range(steps):
        vec.step_async(PD(vobs[:, :6]))
        vobs, vr, vdone, vinfos = vec.step_wait()
        rows.append((vobs, vr, vdone, vinfos))
    for i in range(n):
        env = Quad2DWaypointsEnv(**kwargs)
        obs, _ = env.reset(seed=seed + i)
        for vobs, vr, vdone, vinfos in rows:
            last, r, term, trunc, _ = env.step(PD(obs[:6]))
            obs = env.reset()[0] if term or trunc else last
            np.testing.assert_array_equal(obs, vobs[i])
            assert (np.float32(r), term or trunc) == (vr[i], vdone[i])
            if vdone[i]:
                np.testing.assert_array_equal(vinfos[i]["terminal_observation"], last)
                assert vinfos[i]["TimeLimit.truncated"] == (trunc and not term)


def test_make_vec_builds_the_native_batch():
    kwargs = {"course": "slalom", "lookahead": 2}
    if int(gym.__version__.split(".")[0]) >= 1:
        venv = gym.make_vec("Quad2DWaypoints-v0", num_envs=4, **kwargs)
    else:  # gymnasium 0.29: "custom" mode, options through vector_kwargs
        venv = gym.make_vec("Quad2DWaypoints-v0", num_envs=4, vectorization_mode="custom", vector_kwargs=kwargs)
    assert isinstance(venv.unwrapped, Quad2DWaypointsVectorEnv)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (4, 10) and obs.dtype == np.float32


# -- API checkers -------------------------------------------------------------------------------
def test_gymnasium_check_env_passes():
    env = gym.make("Quad2DWaypoints-v0")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped, skip_render_check=False)
    # Left: the unbounded observation space, as for Quad2DTarget-v0 (see tests/test_env_api.py).
    unexpected = [
        str(w.message)
        for w in caught
        if "observation space m" not in str(w.message) or "infinity" not in str(w.message)
    ]
    assert unexpected == []


def test_stable_baselines3_check_env_passes():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("Quad2DWaypoints-v0", course="zigzag", lookahead=3)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True)
    # Left: SB3's advice of a symmetric action space; the throttles stay [0, 1] as in Quad2DTarget-v0.
    unexpected = [str(w.message) for w in caught if "symmetric and normalized Box action space" not in str(w.message)]
    assert unexpected == []


# -- refusals -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"gates": np.zeros((0, 2))}, "gates"),
        ({"gates": np.zeros((3, 3))}, "gates"),
        ({"gates": [(0.0, 0.0), (np.nan, 1.0)]}, "gates"),
        ({"gates": [(0.0, 0.0), (0.5, 0.0)]}, "waypoints 0 and 1"),
        ({"radius": -0.1}, "radius"),
        ({"start": np.zeros(5)}, "start"),
        ({"name": ""}, "name"),
    ],
)
def test_bad_course_data_is_refused_naming_what_is_wrong(kwargs, words):
    fields = {"name": "bad", "gates": [(0.0, 0.0), (3.0, 0.0)], "radius": 0.3, "start": hover_state()}
    with pytest.raises(ValueError, match=words):
        Course(**{**fields, **kwargs})


def test_unflyable_courses_are_refused_naming_the_waypoint():
    far = Course("far", np.array([(0.0, 0.0), (40.0, 0.0)]), 0.5, hover_state())
    with pytest.raises(ValueError, match="'far': waypoint 1 is further than flight_box"):
        Quad2DWaypointsEnv(course=far)
    tilted = Course("tilted", np.array([(1.0, 0.0)]), 0.5, np.array([0.0, 0, 0, 0, 7.0, 0]))
    with pytest.raises(ValueError, match="start pitch"):
        Quad2DWaypointsEnv(course=tilted)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"num_waypoints": (0, 3)}, "num_waypoints"),
        ({"num_waypoints": (2.5, 3)}, "num_waypoints"),
        ({"spacing": (0.5, 2.0)}, "spacing must exceed 2 \\* radius"),
        ({"spacing": (3.0, 30.0)}, "does not fit"),
        ({"margin": 40.0}, "margin"),
    ],
)
def test_bad_random_course_options_are_refused_naming_the_option(kwargs, words):
    with pytest.raises(ValueError, match=words):
        random_course(0, **kwargs)
    with pytest.raises(ValueError, match=words):
        Quad2DWaypointsEnv(random_options=kwargs)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"course": "figure8"}, "unknown course 'figure8'"),
        ({"course": 3}, "course must be"),
        ({"lookahead": -1}, "lookahead"),
        ({"progress_weight": -1.0}, "progress_weight"),
        ({"gate_bonus": np.nan}, "gate_bonus"),
        ({"random_options": {"config": Quad2DConfig()}}, "random_options"),
        ({"mass2": 1.0}, "mass2"),
    ],
)
def test_bad_environment_arguments_are_refused_naming_the_argument(kwargs, words):
    with pytest.raises(ValueError, match=words):
        Quad2DWaypointsEnv(**kwargs)


@pytest.mark.parametrize(
    "options, words",
    [
        ({"target": (0.0, 0.0)}, "unknown \\['target'\\]"),
        ({"course": "figure8"}, "unknown course"),
        ({"course": ["slalom", "zigzag"]}, "one course or 1"),
        ({"state": np.zeros(4)}, "'state' must be 6"),
        ({"state": hover_state(40.0, 0.0)}, "outside flight_box"),
    ],
)
def test_bad_reset_options_are_refused_naming_the_option(options, words):
    env = Quad2DWaypointsEnv(course="slalom")
    with pytest.raises(ValueError, match=words):
        env.reset(options=options)


def test_reset_options_pick_the_course_and_the_start():
    env = Quad2DWaypointsEnv(course="slalom")
    start = hover_state(1.0, 1.0)
    _, info = env.reset(options={"course": "zigzag", "state": start})
    assert env.course is named_course("zigzag")
    np.testing.assert_array_equal(info["state"], start)
    env.reset()
    assert env.course is named_course("slalom")
