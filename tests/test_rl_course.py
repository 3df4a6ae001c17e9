"""PPO on the course environment (``python -m train.rl --env waypoints``): tiny real runs end to end."""

import json

import numpy as np
import pandas as pd
import pytest

from evaluate.course_suite import fly_courses, suite_courses
from policies.rl_runs import SB3CoursePolicy, load_rl_policy
from quad2d_env.config import Quad2DConfig
from quad2d_env.courses import random_course
from train import rl
from train.rl import main

TINY = ["--algo", "ppo", "--env", "waypoints", "--envs", "4", "--eval-n", "2", "--checkpoint-every", "512"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo_course")
    summary = main([*TINY, "--steps", "1024", "--out", str(out)])
    return out, summary


def test_a_tiny_course_run_loads_as_a_policy_acting_on_a_batch_of_course_observations(tiny_run):
    out, _ = tiny_run
    policy = load_rl_policy(out, "PPO (course)")
    assert isinstance(policy, SB3CoursePolicy) and policy.name == "PPO (course)" and not hasattr(policy, "set_courses")
    obs = np.random.default_rng(0).uniform(-3, 3, (5, 8))
    u = policy.act(obs)
    assert u.shape == (5, 2) and np.all((u >= 0) & (u <= 1))
    assert policy.act(obs[0]).shape == (2,)


def test_the_course_policy_normalises_its_8_inputs_like_training(tiny_run):
    out, summary = tiny_run
    policy = load_rl_policy(out)
    norm = summary["obs_norm"]
    assert len(norm["obs_mean"]) == 8 and summary["env"] == "Quad2DWaypoints-v0" and summary["lookahead"] == 1
    obs = np.random.default_rng(1).uniform(-3, 3, (4, 8))
    z = np.clip((obs - norm["obs_mean"]) / np.sqrt(np.asarray(norm["obs_var"]) + norm["epsilon"]), -10, 10)
    raw, _ = policy.model.predict(z.astype(np.float32), deterministic=True)
    np.testing.assert_allclose(policy.act(obs), np.clip((raw + 1) / 2, 0, 1), atol=1e-6)


def test_the_course_policy_refuses_target_env_observations(tiny_run):
    with pytest.raises(ValueError, match=r"shape \(8,\) or \(n, 8\)"):
        load_rl_policy(tiny_run[0]).act(np.zeros((3, 6)))


def test_the_course_policy_flies_the_course_suites_batch(tiny_run):
    courses = suite_courses(2, 0)
    flown = fly_courses(load_rl_policy(tiny_run[0]), Quad2DConfig(max_episode_time=1.0), courses)
    assert list(flown.course) == [c.name for c in courses]


def test_course_checkpoints_are_chosen_on_validation_courses_by_completion_then_course_time(tiny_run):
    out, summary = tiny_run
    table = pd.read_csv(out / "checkpoint_selection.csv")
    assert list(table.columns) == ["timesteps", "completion_rate", "mean_course_time_s", "waypoint_rate"]
    assert sorted(table.timesteps) == [512, 1024]
    order = ["completion_rate", "mean_course_time_s", "waypoint_rate"]
    best = table.sort_values(order, ascending=[False, True, False], kind="stable").iloc[0]
    assert summary["selected_checkpoint_steps"] == best.timesteps
    assert "validation courses (random_course seeds 5000..5049)" in summary["selection"]


def test_validation_courses_are_none_the_course_suite_flies():
    suite = {c.name for c in suite_courses(200, 0)} | {f"random-{s}" for s in range(1000, 1020)}
    validation = [c.name for c in rl.validation_courses()]
    assert validation == [f"random-{5000 + i}" for i in range(50)] and not suite & set(validation)


def test_training_courses_are_not_the_course_suites_first_courses():
    config = rl.training_config("waypoints", 0.0, 0.0, 0.0)
    venv = rl.training_vec_env("waypoints", 64, 0, config)
    venv.reset()
    suite = [random_course(s) for s in range(200)]
    assert not any(c == s for c in venv.episodes.courses for s in suite)
    assert config.hold_time == 2.0 and venv.observation_space.shape == (8,)


def test_a_stopped_course_run_resumes_from_its_last_checkpoint(tmp_path, capsys):
    # 4 drones x 256 steps: PPO's rollouts are 1024 steps; --last skips the (here irrelevant) selection
    first = main([*TINY, "--steps", "1024", "--last", "--out", str(tmp_path)])
    # the first run finished (its summary is written): going on replaces it, so it takes --overwrite
    second = main([*TINY, "--steps", "2048", "--last", "--overwrite", "--out", str(tmp_path)])
    assert "resuming ppo from 1024 env steps" in capsys.readouterr().err
    assert first["env_steps"] == 1024 and second["env_steps"] == 2048
    assert second["env"] == "Quad2DWaypoints-v0"
    assert second["wall_time_s"] > first["wall_time_s"]


def test_rerunning_with_fewer_steps_selects_among_the_checkpoints_without_training(tiny_run, capsys):
    out, before = tiny_run
    saved = sorted(p.name for p in (out / "checkpoints").iterdir())
    again = main([*TINY, "--steps", "512", "--overwrite", "--out", str(out)])
    assert "resuming ppo from 1024 env steps" in capsys.readouterr().err
    assert again["env_steps"] == 1024 and again["wall_time_s"] == before["wall_time_s"]
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == saved
    assert sorted(pd.read_csv(out / "checkpoint_selection.csv").timesteps) == [512, 1024]


def test_the_target_env_stays_the_default_with_its_shaping_and_box_selection(tmp_path):
    summary = main(["--algo", "ppo", "--steps", "512", "--envs", "4", "--eval-n", "2", "--out", str(tmp_path)])
    assert "env" not in summary and (summary["shaping"], summary["shaping_speed"], summary["shaping_near"]) == (
        1.0,
        0.0,
        1.0,
    )
    assert "validation box starts" in summary["selection"] and "success_rate" in summary
    assert len(summary["obs_norm"]["obs_mean"]) == 6


def test_a_summary_naming_an_unknown_env_is_refused(tiny_run, tmp_path):
    out, summary = tiny_run
    (tmp_path / "model.zip").write_bytes((out / "model.zip").read_bytes())
    (tmp_path / "summary.json").write_text(json.dumps({**summary, "env": "CartPole-v1"}))
    with pytest.raises(ValueError, match="names env 'CartPole-v1'"):
        load_rl_policy(tmp_path)
