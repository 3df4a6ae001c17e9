"""The batched simulator is the single environment, N times, at native speed."""

import gymnasium as gym
import numpy as np
import pytest

import quad2d_env
from quad2d_env import Quad2DConfig, Simulator, make_config
from quad2d_env.episode import Episodes
from quad2d_env.sb3_vec_env import Quad2DTargetSB3VecEnv
from quad2d_env.vector import GYMNASIUM_1, Quad2DTargetVectorEnv


@pytest.mark.parametrize("overrides", [{}, {"delay": 0.018}, {"motor_time_constant": 0.02, "drag": 0.2}])
def test_batch_agrees_with_single_environments_to_rounding(overrides):
    """N = 300 drones (more than one SIMD block) against 300 single environments."""
    rng = np.random.default_rng(0)
    n, steps = 300, 120
    cfg = make_config(flight_box=(1e3, 1e3), max_pitch=1e3, **overrides)
    states = rng.uniform(-1, 1, (n, 6)) * [10, 10, 5, 5, 1, 0.01]
    targets = rng.uniform(-3, 3, (n, 2))
    actions = rng.uniform(-0.2, 1.2, (steps, n, 2)).astype(np.float32)
    batch = Simulator(cfg, n)
    batch.reset(slice(None), states, targets)
    rewards = []
    for k in range(steps):
        batch.step(actions[k])
        rewards.append(batch.reward.copy())
    for i in range(0, n, 37):
        env = gym.make("Quad2DTarget-v0", config=cfg).unwrapped
        obs, _ = env.reset(options={"state": states[i], "target": targets[i]})
        r = [env.step(actions[k, i])[1] for k in range(steps)]
        # Same kernel; SIMD and scalar sin/cos may differ in the last bit.
        np.testing.assert_allclose(env.state, batch.states[i], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(r, np.array(rewards)[:, i], rtol=1e-10, atol=1e-12)


def test_make_vec_uses_the_native_vector_entry_point():
    if GYMNASIUM_1:
        venv = gym.make_vec("Quad2DTarget-v0", num_envs=16, delay=0.018)
    else:  # gymnasium 0.29: "custom" mode, options through vector_kwargs
        venv = gym.make_vec("Quad2DTarget-v0", num_envs=16, vectorization_mode="custom", vector_kwargs={"delay": 0.018})
    assert isinstance(venv.unwrapped, Quad2DTargetVectorEnv)
    assert venv.unwrapped.config.delay_steps == 9
    obs, info = venv.reset(seed=3)
    assert obs.shape == (16, 6) and obs.dtype == np.float32
    obs2, reward, term, trunc, info = venv.step(venv.action_space.sample())
    assert obs2.shape == (16, 6) and reward.shape == (16,) and term.dtype == bool


def test_vector_env_same_seed_same_rollout():
    def run(seed):
        venv = quad2d_env.make_vec(32)
        obs, _ = venv.reset(seed=seed)
        rng = np.random.default_rng(seed)
        out = [obs]
        for _ in range(50):
            obs, r, *_ = venv.step(rng.uniform(0, 1, (32, 2)).astype(np.float32))
            out.append(obs)
        return np.array(out)

    np.testing.assert_array_equal(run(1), run(1))


def test_vector_env_autoresets_finished_drones_in_the_same_step():
    venv = quad2d_env.make_vec(4, max_episode_time=0.05)
    venv.reset(seed=0)
    u = np.full((4, 2), venv.config.hover_throttle, np.float32)
    for _ in range(4):
        _, _, term, trunc, info = venv.step(u)
        assert not trunc.any()
    obs, reward, term, trunc, info = venv.step(u)
    assert trunc.all() and not term.any()
    key = "final_obs" if GYMNASIUM_1 else "final_observation"
    assert info["_" + key].all()
    assert not np.allclose(info[key], obs)  # obs already belongs to the next episode
    assert (venv.episodes.sim.steps == 0).all()


def test_vector_env_reset_options_place_every_drone():
    venv = quad2d_env.make_vec(3)
    states = np.array([[0, -1.5, 0, 0, 0, 0]] * 3, dtype=float)
    obs, _ = venv.reset(options={"state": states, "target": [[5, 2.5], [5, 1.5], [5, 0.5]]})
    np.testing.assert_allclose(obs[:, 1], [-4.0, -3.0, -2.0])
    with pytest.raises(ValueError, match="shape"):
        venv.reset(options={"state": states[:2]})


def test_vector_env_rejects_bad_actions():
    venv = quad2d_env.make_vec(8)
    venv.reset(seed=0)
    bad = np.full((8, 2), 0.3, np.float32)
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="drone 5"):
        venv.step(bad)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((7, 2), np.float32))


def test_sb3_vecenv_trains_ppo_for_a_few_steps():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    venv = VecMonitor(Quad2DTargetSB3VecEnv(64, seed=0, max_episode_time=0.3))
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=256, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=64 * 16 * 2)
    assert model.num_timesteps == 64 * 16 * 2
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (64, 2)


def test_sb3_vecenv_reports_terminal_observation_and_time_limit():
    venv = Quad2DTargetSB3VecEnv(4, seed=0, max_episode_time=0.02)
    venv.reset()
    u = np.full((4, 2), 0.25, np.float32)
    venv.step(u)
    obs, rewards, dones, infos = venv.step(u)
    assert dones.all() and rewards.dtype == np.float32
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert all(info["terminal_observation"].shape == (6,) for info in infos)


def test_batched_episodes_draw_parameters_per_drone():
    task = Episodes(Quad2DConfig(param_noise={"inertia": 0.3}), 50)
    task.seed(list(range(50)))
    task.reset()
    inertias = {p.inertia for p in task.sim.params}
    assert len(inertias) == 50
