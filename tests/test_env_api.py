"""Quad2DTarget-v0 behaves as a Gymnasium environment should."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import quad2d_env
from quad2d_env import Quad2DTargetEnv, hover_state


def test_gymnasium_check_env_passes():
    env = gym.make("Quad2DTarget-v0")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped, skip_render_check=False)
    messages = [str(w.message) for w in caught]
    # The warnings left: the observation bounds are infinite. A drone's velocities and pitch
    # rate have no hard limit, and the relative position crosses the failure box on the step
    # that fails, so any finite bound would be violated by real observations.
    unexpected = [m for m in messages if "observation space m" not in m or "infinity" not in m]
    assert unexpected == []


def test_stable_baselines3_check_env_passes():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("Quad2DTarget-v0")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True)
    messages = [str(w.message) for w in caught]
    # The one warning left: SB3 recommends a symmetric [-1, 1] action space. The paper's
    # throttles live in [0, 1], which is what the G&CNet and the expert use; RL training
    # wraps the env to rescale (SB3's own advice), so the env keeps the physical range.
    unexpected = [m for m in messages if "symmetric and normalized Box action space" not in m]
    assert unexpected == []


def test_same_seed_gives_identical_rollouts():
    def rollout(seed):
        env = gym.make("Quad2DTarget-v0", param_noise={"mass": 0.1, "drag": 0.2})
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs]
        for _ in range(200):
            obs, r, term, trunc, _ = env.step(env.action_space.sample())
            out.append(np.append(obs, r))
            if term or trunc:
                obs, _ = env.reset()
        return np.concatenate(out)

    np.testing.assert_array_equal(rollout(7), rollout(7))
    assert not np.array_equal(rollout(7), rollout(8))


def test_observation_is_state_relative_to_target():
    env = gym.make("Quad2DTarget-v0")
    s = np.array([1.0, 2.0, 0.5, -0.5, 0.1, 0.02])
    obs, info = env.reset(options={"state": s, "target": (4.0, -1.0)})
    assert obs.dtype == np.float32 and obs.shape == (6,)
    np.testing.assert_allclose(obs, [-3.0, 3.0, 0.5, -0.5, 0.1, 0.02], rtol=1e-6)
    np.testing.assert_array_equal(info["state"], s)
    assert info["t"] == 0.0 and info["arrived"] is False
    obs, _, _, _, info = env.step(np.array([0.3, 0.3], dtype=np.float32))
    np.testing.assert_allclose(obs[:2], info["state"][:2] - [4.0, -1.0], rtol=1e-6)
    assert info["t"] == pytest.approx(0.01)


def test_default_reset_samples_the_papers_box():
    env = gym.make("Quad2DTarget-v0")
    obs = np.array([env.reset(seed=s)[0] for s in range(400)])
    lo = np.array([b[0] for b in quad2d_env.PAPER_INITIAL_BOX])
    hi = np.array([b[1] for b in quad2d_env.PAPER_INITIAL_BOX])
    assert np.all(obs >= lo - 1e-6) and np.all(obs <= hi + 1e-6)
    # uniform: it fills the box
    assert np.all(obs.min(0) < lo + 0.1 * (hi - lo)) and np.all(obs.max(0) > hi - 0.1 * (hi - lo))


def test_bad_reset_options_name_the_problem():
    env = gym.make("Quad2DTarget-v0")
    with pytest.raises(ValueError, match="'state'"):
        env.reset(options={"state": [0.0, 1.0]})
    with pytest.raises(ValueError, match="'state'"):
        env.reset(options={"state": [0, 0, 0, 0, np.nan, 0]})
    with pytest.raises(ValueError, match="'target'"):
        env.reset(options={"target": (1.0, np.inf)})
    with pytest.raises(ValueError, match="unknown"):
        env.reset(options={"start": [0] * 6})


def test_arrival_terminates_and_records_the_arrival_time():
    env = gym.make("Quad2DTarget-v0")
    env.reset(options={"state": hover_state(0.05, 0.0), "target": (0.0, 0.0)})
    u = env.unwrapped.config.hover_throttle
    _, reward, terminated, truncated, info = env.step(np.array([u, u], dtype=np.float32))
    assert terminated and not truncated and info["arrived"]
    assert info["arrival_time"] == pytest.approx(0.01)
    assert reward == 0.0  # no time cost for a step that ends at the target


def test_hover_mode_keeps_the_episode_going_after_arrival():
    env = gym.make("Quad2DTarget-v0", terminate_on_arrival=False, max_episode_steps=50)
    env.reset(options={"state": hover_state(), "target": (0.0, 0.0)})
    u = env.unwrapped.config.hover_throttle
    flags = []
    for _ in range(50):
        _, reward, terminated, truncated, info = env.step(np.array([u, u], dtype=np.float32))
        assert not terminated and info["arrived"] and reward == 0.0
        flags.append(truncated)
    assert flags == [False] * 49 + [True]


def test_leaving_the_flight_box_fails_with_the_penalty():
    env = gym.make("Quad2DTarget-v0", flight_box=(10.0, 10.0), initial_box=((-1, 1),) * 6)
    env.reset(options={"state": [9.99, 0, 5.0, 0, 0, 0], "target": (0.0, 0.0)})
    _, reward, terminated, _, info = env.step(np.array([0.25, 0.25], dtype=np.float32))
    assert terminated and info["failed"]
    assert reward == pytest.approx(-0.01 - env.unwrapped.config.failure_penalty)


def test_exceeding_the_pitch_limit_fails():
    env = gym.make("Quad2DTarget-v0", max_pitch=0.5)
    env.reset(options={"state": [3, 0, 0, 0, 0.49, 2.0]})
    _, _, terminated, _, info = env.step(np.array([0.25, 0.25], dtype=np.float32))
    assert terminated and info["failed"]


def test_time_limit_truncates():
    env = gym.make("Quad2DTarget-v0", max_episode_steps=10)
    env.reset(options={"state": hover_state(5.0, 0.0)})
    u = env.unwrapped.config.hover_throttle
    flags = [env.step(np.array([u, u], dtype=np.float32))[2:4] for _ in range(10)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])


def test_one_steps_reward_is_minus_its_time_and_power_cost():
    """Reward per step -(1-eps) dt - eps int(u^2) dt for a step that does not arrive."""
    eps = 0.2
    env = gym.make("Quad2DTarget-v0", power_weight=eps)
    env.reset(options={"state": hover_state(1.0, 0.0)})
    u = np.array([0.4, 0.3])
    _, reward, *_ = env.step(u)
    assert reward == pytest.approx(-(1 - eps) * 0.01 - eps * (0.4**2 + 0.3**2) * 0.01, rel=1e-12)


def test_return_of_an_arriving_episode_is_minus_the_papers_cost():
    """Flown to arrival by the shipped G&CNet: the return is -J = -((1-eps) t_f + eps int(u1^2 + u2^2) dt)."""
    from evaluate.registry import shipped_gcnet
    from policies.gcnet import GCNetPolicy

    eps = 0.2
    policy = GCNetPolicy.load(shipped_gcnet(eps))
    env = gym.make("Quad2DTarget-v0", power_weight=eps)
    obs, _ = env.reset(options={"state": [2.0, 1.0, 0.5, 0.0, 0.1, 0.0], "target": (0.0, 0.0)})
    rewards, actions, done = [], [], False
    while not done:
        action = policy.act(np.asarray(obs, np.float64))
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward), actions.append(action)
        done = terminated or truncated
    assert info["arrived"] and not info["failed"] and len(rewards) > 50
    dt = env.unwrapped.config.dt
    t_f = (len(rewards) - 1) * dt  # the step that ends inside the arrival region costs no time
    power = sum(float(a @ a) for a in np.clip(actions, 0.0, 1.0)) * dt
    assert sum(rewards) == pytest.approx(-((1 - eps) * t_f + eps * power), rel=1e-9)


def test_potential_shaping_rewards_progress_toward_the_target():
    env = gym.make("Quad2DTarget-v0", shaping=1.0)
    env.reset(options={"state": [2.0, 0, -3.0, 0, 0, 0]})
    before = np.hypot(*env.unwrapped.state[:2])
    _, reward, _, _, info = env.step(np.array([0.25, 0.25], dtype=np.float32))
    after = np.hypot(*info["state"][:2])
    assert reward == pytest.approx(-0.01 + (before - after), rel=1e-9)


def test_speed_term_of_the_shaping_potential_rewards_slowing_down():
    env = gym.make("Quad2DTarget-v0", shaping=1.0, shaping_speed=0.5)
    env.reset(options={"state": [2.0, 0, -3.0, 0, 0, 0]})
    before = np.hypot(*env.unwrapped.state[:2]) + 0.5 * np.hypot(*env.unwrapped.state[2:4])
    _, reward, _, _, info = env.step(np.array([0.25, 0.25], dtype=np.float32))
    after = np.hypot(*info["state"][:2]) + 0.5 * np.hypot(*info["state"][2:4])
    assert reward == pytest.approx(-0.01 + (before - after), rel=1e-9)


def test_near_term_of_the_shaping_potential_is_steepest_at_the_target():
    env = gym.make("Quad2DTarget-v0", shaping=1.0, shaping_near=2.0)
    env.reset(options={"state": [0.5, 0, -2.0, 0, 0, 0]})
    phi = lambda s: np.hypot(*s[:2]) + 2.0 * np.log1p(np.hypot(*s[:2]) / 0.1)  # noqa: E731
    before = phi(env.unwrapped.state)
    _, reward, _, _, info = env.step(np.array([0.25, 0.25], dtype=np.float32))
    assert reward == pytest.approx(-0.01 + (before - phi(info["state"])), rel=1e-9)


def test_discounted_shaping_pays_phi_before_minus_gamma_phi_after():
    env = gym.make("Quad2DTarget-v0", shaping=2.0, shaping_discount=0.9)
    env.reset(options={"state": [2.0, 0, -3.0, 0, 0, 0]})
    before = np.hypot(*env.unwrapped.state[:2])
    _, reward, _, _, info = env.step(np.array([0.25, 0.25], dtype=np.float32))
    assert reward == pytest.approx(-0.01 + 2.0 * (before - 0.9 * np.hypot(*info["state"][:2])), rel=1e-9)


def test_observation_bias_shifts_what_the_policy_sees_but_not_the_physics():
    bias = (0.1, -0.2, 0.3, -0.4, 0.05, -0.06)
    plain = gym.make("Quad2DTarget-v0")
    biased = gym.make("Quad2DTarget-v0", observation_bias=bias)
    start = {"state": [2.0, 1.0, -1.0, 0.5, 0.2, 0.0]}
    o_plain, _ = plain.reset(options=start)
    o_biased, _ = biased.reset(options=start)
    np.testing.assert_allclose(o_biased - o_plain, bias, atol=1e-6)
    u = np.array([0.6, 0.4], dtype=np.float32)
    o_plain, r_plain, *_, i_plain = plain.step(u)
    o_biased, r_biased, *_, i_biased = biased.step(u)
    np.testing.assert_array_equal(i_plain["state"], i_biased["state"])
    assert r_plain == r_biased
    np.testing.assert_allclose(o_biased - o_plain, bias, atol=1e-6)


def test_observation_bias_needs_six_values():
    with pytest.raises(ValueError, match="observation_bias must hold 6 values"):
        gym.make("Quad2DTarget-v0", observation_bias=(0.0, 0.1))


def test_parameter_randomisation_redraws_each_episode_within_bounds():
    env = gym.make("Quad2DTarget-v0", param_noise={"mass": 0.2}).unwrapped
    masses = []
    for s in range(20):
        env.reset(seed=s)
        masses.append(env.params.mass)
    assert len(set(masses)) == 20
    assert all(0.8 * 0.389 <= m <= 1.2 * 0.389 for m in masses)


def test_rgb_array_render_shows_drone_and_target():
    env = gym.make("Quad2DTarget-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (600, 600, 3) and frame.dtype == np.uint8
    env.step(env.action_space.sample())
    frame2 = env.render()
    assert (frame != frame2).any()  # the drone moved
    assert (frame2 == [40, 160, 40]).all(axis=-1).any()  # the target marker is drawn
    env.close()


def test_human_render_opens_a_window():
    env = gym.make("Quad2DTarget-v0", render_mode="human")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    assert env.unwrapped._renderer.window is not None
    env.close()


def test_unknown_render_mode_is_rejected():
    with pytest.raises(ValueError, match="render_mode"):
        Quad2DTargetEnv(render_mode="ascii")


@pytest.mark.slow
def test_plot_trajectory_draws_path_pitch_and_throttles(tmp_path):
    from evaluate.rollout import fly
    from policies.cascaded_pd import CascadedPD

    env = gym.make("Quad2DTarget-v0")
    frame = fly(env, CascadedPD(), options={"state": [0, -1.5, 0, 0, 0, 0], "target": (5.0, 2.5)})
    assert frame.arrived.iloc[-2]
    fig = quad2d_env.plot_trajectory(
        frame.t,
        frame[list(quad2d_env.STATE_NAMES)],
        frame[["u1", "u2"]][:-1],
        target=(5.0, 2.5),
        path=tmp_path / "flight.png",
    )
    assert len(fig.axes) == 3 and (tmp_path / "flight.png").stat().st_size > 10_000
    with pytest.raises(ValueError, match="states"):
        quad2d_env.plot_trajectory(frame.t, frame[["x", "z"]])


def test_human_rendering_without_a_display_warns_once_and_still_steps(monkeypatch):
    import warnings

    from quad2d_env import rendering

    for var in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.setenv(var, "")  # recorded, so that teardown restores what the fallback sets
        monkeypatch.delenv(var)
    monkeypatch.setattr(rendering, "_WARNED_HEADLESS", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(2):
            env = gym.make("Quad2DTarget-v0", render_mode="human", disable_env_checker=True)
            env.reset(seed=0)
            env.step(np.full(2, 0.25, np.float32))
            env.close()
    ours = [w for w in caught if "no display" in str(w.message)]
    assert len(ours) == 1 and "rgb_array" in str(ours[0].message)
