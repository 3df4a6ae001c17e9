"""The evaluation measures are right on hand-made flights."""

import gymnasium as gym
import numpy as np
import pytest

from evaluate.metrics import arrival_time, control_effort, optimality_gap, sigma, tracking_error
from evaluate.rollout import fly, fly_batch
from policies.cascaded_pd import CascadedPD
from quad2d_env import Quad2DConfig


def _approach(T=3.0, dt=0.01):
    """x(t) = 3 - t until it stops at the target x = 0, z = 0 (speed 1 m/s, then 0)."""
    t = np.arange(0, T + 5 * dt, dt)
    states = np.zeros((len(t), 6))
    states[:, 0] = np.maximum(3.0 - t, 0.0)
    states[:, 2] = np.where(t < 3.0, -1.0, 0.0)
    return t, states


def test_arrival_time_needs_both_position_and_speed_inside_the_tolerances():
    t, states = _approach()
    # 0.1 m away at t = 2.9 but still at 1 m/s: not arrived until it stops.
    assert arrival_time(t, states, (0.0, 0.0), radius=0.1, speed=0.1) == pytest.approx(3.0, abs=1e-9)
    # a loose speed tolerance arrives at the radius
    assert arrival_time(t, states, (0.0, 0.0), radius=0.105, speed=2.0) == pytest.approx(2.9, abs=1e-9)
    assert np.isnan(arrival_time(t, states, (5.0, 5.0)))


def test_tracking_error_is_the_mean_distance_to_the_reference():
    t, states = _approach()
    offset = states[:, :2] + [0.0, 0.1]  # flown 10 cm above the reference
    assert tracking_error(t, offset, t, states[:, :2], (0.0, 0.0)) == pytest.approx(0.1)
    # reference shorter than the flight: held at the target afterwards
    t_ref = t[t <= 1.0]
    err = tracking_error(t, states[:, :2], t_ref, states[: len(t_ref), :2], (0.0, 0.0), until=2.0)
    late = t[(t > 1.0) & (t <= 2.0)]
    expected = np.sum(np.maximum(3.0 - late, 0.0)) / np.sum(t <= 2.0)
    assert err == pytest.approx(expected, rel=1e-9)


def test_control_effort_integrates_squared_throttles():
    t = np.linspace(0.0, 2.0, 201)
    u = np.full((200, 2), 0.5)
    assert control_effort(t, u) == pytest.approx(1.0)
    assert control_effort(t, u, until=1.0) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="controls"):
        control_effort(t, u[:10])


def test_gap_and_sigma_have_the_papers_sign_conventions():
    assert optimality_gap(2.2, 2.0) == pytest.approx(0.1)
    assert sigma(4.0, 3.0) == pytest.approx(0.25)  # the policy is faster than DiffG&C
    assert sigma(4.0, 5.0) < 0


def test_batched_rollout_ends_each_flight_where_the_single_environment_does():
    cfg = Quad2DConfig()
    starts = np.array([[0.0, -1.5, 0, 0, 0, 0]] * 3)
    targets = np.array([[5.0, 2.5], [5.0, 1.5], [5.0, 0.5]])
    flights = fly_batch(CascadedPD(cfg.params), cfg, starts, targets)
    env = gym.make("Quad2DTarget-v0", config=cfg)
    for i in range(3):
        frame = fly(env, CascadedPD(cfg.params), options={"state": starts[i], "target": targets[i]})
        t, states, controls = flights.flight(i)
        assert flights.arrived[i] and not flights.failed[i]
        assert t[-1] == pytest.approx(frame.t.iloc[-1])
        np.testing.assert_allclose(states[-1], frame[["x", "z", "vx", "vz", "theta", "q"]].iloc[-1], atol=1e-6)
        assert arrival_time(t, states, targets[i]) == pytest.approx(t[-1])


def test_batched_rollout_records_failures():
    cfg = Quad2DConfig(flight_box=(12.0, 12.0))
    flights = fly_batch(
        lambda obs: np.zeros((len(obs), 2), np.float32), cfg, np.array([[0.0, 0.0, 0, 0, 0, 0]]), np.array([[0.0, 5.0]])
    )
    assert flights.failed[0] and not flights.arrived[0]  # falls out of the box
    assert flights.end[0] < cfg.max_episode_steps


def test_fly_takes_any_object_with_the_policy_interface():
    import gymnasium as gym

    from quad2d_env import Quad2DConfig

    class Hover:  # not a Policy subclass, not callable: only act / reset / name
        name = "hover"

        def __init__(self):
            self.resets = 0

        def reset(self):
            self.resets += 1

        def act(self, obs):
            obs = np.asarray(obs)
            return np.full(obs.shape[:-1] + (2,), Quad2DConfig().hover_throttle, np.float32)

    hover = Hover()
    frame = fly(gym.make("Quad2DTarget-v0"), hover, options={"state": np.zeros(6)})
    assert bool(frame.arrived.iloc[-2]) and hover.resets == 1
    flights = fly_batch(hover, Quad2DConfig(), np.zeros((2, 6)), np.zeros(2))
    assert flights.arrived.all() and hover.resets == 2
