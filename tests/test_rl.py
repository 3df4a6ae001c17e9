"""RL baselines: the action mapping is exact and each training command runs a tiny budget end to end."""

import json

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

from policies.rl_runs import load_rl_policy
from quad2d_env.sb3_vec_env import Quad2DTargetSB3VecEnv
from quad2d_env.wrappers import SymmetricActions, to_symmetric, to_throttle
from train.rl import main


def test_symmetric_action_bounds_map_exactly_to_the_throttle_range():
    assert to_throttle(-1.0) == 0.0 and to_throttle(1.0) == 1.0 and to_throttle(0.0) == 0.5
    u = np.random.default_rng(0).uniform(0, 1, (100, 2))
    np.testing.assert_allclose(to_throttle(to_symmetric(u)), u, atol=1e-15)
    env = SymmetricActions(gym.make("Quad2DTarget-v0"))
    assert env.action_space.low.tolist() == [-1.0, -1.0] and env.action_space.high.tolist() == [1.0, 1.0]
    ref = gym.make("Quad2DTarget-v0")
    env.reset(seed=0)
    ref.reset(seed=0)
    for a in ([-1.0, 1.0], [0.0, -0.5], [1.0, 1.0]):
        obs, *_ = env.step(np.array(a, dtype=np.float32))
        obs_ref, *_ = ref.step(to_throttle(a))
        np.testing.assert_array_equal(obs, obs_ref)


def test_symmetric_wrapper_refuses_other_action_spaces():
    with pytest.raises(ValueError, match="Box"):
        SymmetricActions(gym.make("CartPole-v1"))


def test_sb3_vecenv_symmetric_actions_reach_the_same_throttles():
    a = Quad2DTargetSB3VecEnv(4, seed=1, symmetric_actions=True)
    b = Quad2DTargetSB3VecEnv(4, seed=1)
    a.reset()
    b.reset()
    act = np.random.default_rng(0).uniform(-1, 1, (4, 2)).astype(np.float32)
    np.testing.assert_array_equal(a.step(act)[0], b.step(to_throttle(act))[0])


@pytest.mark.slow
@pytest.mark.parametrize("algo, steps", [("ppo", 512), ("sac", 300)])
def test_training_command_runs_a_tiny_budget_end_to_end(tmp_path, algo, steps):
    main(
        [
            "--algo",
            algo,
            "--steps",
            str(steps),
            "--envs",
            "4",
            "--eval-n",
            "3",
            "--checkpoint-every",
            "200",
            "--out",
            str(tmp_path),
        ]
    )
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["env_steps"] >= steps and summary["eval_starts"] == 3
    assert 0.0 <= summary["success_rate"] <= 1.0
    for name in ("model.zip", "learning_curve.csv", "learning_curve.png"):
        assert (tmp_path / name).is_file()
    assert any((tmp_path / "checkpoints").iterdir())


@pytest.mark.slow
def test_a_stopped_run_resumes_from_its_last_checkpoint(tmp_path, capsys):
    args = ["--algo", "ppo", "--envs", "4", "--eval-n", "2", "--checkpoint-every", "512", "--out", str(tmp_path)]
    first = main(["--steps", "1024", *args])
    second = main(["--steps", "2048", "--overwrite", *args])  # the first run finished: going on replaces it
    assert "resuming ppo from 1024 env steps" in capsys.readouterr().err
    assert first["env_steps"] == 1024 and second["env_steps"] == 2048
    assert second["wall_time_s"] > first["wall_time_s"]
    saved = sorted(int(f.stem.split("_")[1]) for f in (tmp_path / "checkpoints").glob("ppo_*_steps.zip"))
    assert saved == [512, 1024, 1536, 2048]


def test_saved_run_loads_as_a_policy_that_normalises_like_training(tmp_path):
    main(["--algo", "ppo", "--steps", "512", "--envs", "4", "--eval-n", "2", "--out", str(tmp_path)])
    policy = load_rl_policy(tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    obs = np.random.default_rng(0).uniform(-3, 3, (5, 6))
    norm = summary["obs_norm"]
    z = np.clip((obs - norm["obs_mean"]) / np.sqrt(np.asarray(norm["obs_var"]) + norm["epsilon"]), -10, 10)
    raw, _ = policy.model.predict(z.astype(np.float32), deterministic=True)
    np.testing.assert_allclose(policy.act(obs), np.clip((raw + 1) / 2, 0, 1), atol=1e-6)
    assert policy.act(obs[0]).shape == (2,)


def test_loading_a_missing_run_names_the_files_it_needs(tmp_path):
    with pytest.raises(FileNotFoundError, match="summary.json and model.zip"):
        load_rl_policy(tmp_path)


@pytest.mark.slow
def test_the_shipped_model_is_the_checkpoint_that_flew_best_on_validation_starts(tmp_path):
    summary = main(
        [
            "--algo",
            "ppo",
            "--steps",
            "1024",
            "--envs",
            "4",
            "--eval-n",
            "2",
            "--checkpoint-every",
            "512",
            "--out",
            str(tmp_path),
        ]
    )
    table = pd.read_csv(tmp_path / "checkpoint_selection.csv")
    assert sorted(table.timesteps) == [512, 1024]
    best = table.sort_values(["success_rate", "median_arrival_time_s"], ascending=[False, True], kind="stable").iloc[0]
    assert summary["selected_checkpoint_steps"] == best.timesteps
    assert "validation box starts" in summary["selection"]


@pytest.mark.parametrize(
    "args, phrase",
    [
        (["--steps", "0"], "--steps must be >= 1, got 0"),
        (["--eval-n", "0"], "--eval-n must be >= 1, got 0"),
        (["--envs", "0"], "--envs must be >= 1"),
        (["--checkpoint-every", "0"], "--checkpoint-every must be >= 1"),
        (["--threads", "0"], "--threads must be >= 1"),
        (["--shaping", "nan"], "--shaping must be a finite number"),
        (["--out", "{tmp}/a_file"], "is a file"),
    ],
)
def test_rl_user_errors_are_argparse_errors_before_any_training(tmp_path, capsys, args, phrase):
    (tmp_path / "a_file").write_text("x")
    args = [a.format(tmp=tmp_path) for a in args]
    with pytest.raises(SystemExit) as exc:  # the last of a repeated option wins
        main(["--algo", "ppo", "--envs", "4", "--steps", "512", "--out", str(tmp_path / "run"), *args])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and phrase in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing trained, nothing written
