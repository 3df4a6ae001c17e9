"""The waypoint in force reaches course policies through the info: single, vector and SB3 views."""

import gymnasium as gym
import numpy as np
import pytest

import quad2d_env  # noqa: F401  (registers the environments)
from policies.base import FunctionPolicy
from policies.course_tracking import CourseRows, course_info
from policies.diffgc_course import DiffGCCourse
from policies.waypoint_policy import ClosedFormPassVelocities, WaypointPolicy
from quad2d_env.courses import Course, named_course
from quad2d_env.waypoints_vector import Quad2DWaypointsVectorEnv

HOVER = FunctionPolicy(lambda x: np.full((*np.shape(x)[:-1], 2), 0.5), "hover")


def _closed_form(course: Course) -> ClosedFormPassVelocities:
    return ClosedFormPassVelocities(course)


def test_a_shipped_course_controller_flies_two_episodes_in_a_row_from_the_info_alone():
    from evaluate.registry import available_policies

    env = gym.make("Quad2DWaypoints-v0", course="zigzag", max_episode_steps=3000)
    config = env.unwrapped.config
    policy = available_policies(task="course")["DiffG&C"](config)  # no course, no set_courses, no reset
    guess = CourseRows(named_course("zigzag"), config.dt)  # what a policy used to infer
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        assert info["episode_start"] and info["waypoint"] == 0 and info["course"] is named_course("zigzag")
        guess.reset()
        while True:
            gate, _ = guess.locate(obs[None])
            assert gate[0] == info["waypoint"]  # the info's index is the one the observation gave
            obs, _, terminated, truncated, info = env.step(policy.act(obs, info).astype(np.float32))
            if terminated or truncated:
                break
        assert info["completed"] and not info["failed"], seed
        assert info["course_time"] <= info["completion_time"]


def test_vector_env_info_names_each_observation_s_course_and_waypoint_through_autoresets():
    n = 3
    env = Quad2DWaypointsVectorEnv(num_envs=n, course="random", max_episode_steps=60)
    obs, info = env.reset(seed=4)
    assert info["episode_start"].all() and (info["waypoint"] == 0).all() and info["_course"].all()
    policy = WaypointPolicy(HOVER, _closed_form)
    restarts = 0
    for _ in range(130):
        x = policy.inputs(obs, info)
        courses, waypoint, _ = course_info(info, n)
        for i in range(n):
            velocity = _closed_form(courses[i]).pass_velocity(int(waypoint[i]))
            np.testing.assert_array_equal(x[i, 6:], velocity)
        np.testing.assert_array_equal(waypoint, env.episodes.gate)
        assert all(c is k for c, k in zip(courses, env.episodes.courses))
        obs, _, terminated, truncated, info = env.step(np.full((n, 2), 0.5))
        done = terminated | truncated
        np.testing.assert_array_equal(info["episode_start"], done)
        assert (info["waypoint"][done] == 0).all()
        restarts += int(done.sum())
    assert restarts >= n  # every drone restarted (the limit), on a new random course


def test_sb3_vec_env_infos_and_reset_infos_name_the_waypoint():
    pytest.importorskip("stable_baselines3")
    from quad2d_env.waypoints_sb3_vec_env import Quad2DWaypointsSB3VecEnv

    env = Quad2DWaypointsSB3VecEnv(num_envs=2, course="slalom", max_episode_time=0.3)
    obs = env.reset()
    assert [(r["waypoint"], r["episode_start"], r["course"].name) for r in env.reset_infos] == [(0, True, "slalom")] * 2
    policy = WaypointPolicy(HOVER, _closed_form)
    policy.act(obs, env.reset_infos)
    restarted = False
    for _ in range(40):
        env.step_async(np.full((2, 2), 0.5))
        obs, _, done, infos = env.step_wait()
        policy.act(obs, infos)
        for i in range(2):
            assert {"waypoint", "course", "episode_start", "gate", "passed", "gates_passed"} <= set(infos[i])
            assert infos[i]["episode_start"] == done[i]
            if done[i]:
                assert "terminal_observation" in infos[i] and env.reset_infos[i]["episode_start"]
        restarted |= bool(done.any())
    assert restarted


def test_info_from_another_course_or_without_the_keys_is_refused():
    policy = DiffGCCourse()
    env = gym.make("Quad2DWaypoints-v0", course="zigzag")
    obs, info = env.reset()
    with pytest.raises(ValueError, match="waypoint"):
        policy.act(obs, {"t": 0.0})
    with pytest.raises(ValueError, match="offsets"):
        policy.act(obs, {**info, "course": named_course("slalom")})
    with pytest.raises(ValueError, match="outside"):
        policy.act(obs, {**info, "waypoint": 9})
