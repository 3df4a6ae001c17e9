"""The expert is also a policy: it flies the environment and answers state queries (DAgger)."""

import gymnasium as gym
import numpy as np
import pytest

import quad2d_env  # noqa: F401  (registers Quad2DTarget-v0)
from expert.policy import ExpertPolicy
from expert.quadrotor_ocp import solve_one

K = 41
X0 = np.array([5.0, -3.0, 1.0, 2.0, 0.3, 0.0])
TARGET = np.array([1.0, 2.0])


def _fly(policy, state, target, env=None):
    env = env or gym.make("Quad2DTarget-v0")
    obs, info = env.reset(options={"state": state, "target": target})
    policy.reset()
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        if terminated or truncated:
            return info


@pytest.mark.slow
def test_expert_policy_flies_to_the_target_in_the_optimal_time():
    policy = ExpertPolicy(eps=0.2, K=K)
    info = _fly(policy, np.r_[X0[:2] + TARGET, X0[2:]], TARGET)
    tf = solve_one(X0, 0.2, K=K).tf
    assert info["arrival_time"] is not None and not info["failed"]
    # arrival (within 0.1 m and 0.1 m/s) comes just before the optimal tf, never much after
    assert tf - 0.3 <= info["arrival_time"] <= tf + 0.05
    assert policy.failures == 0 and policy.solves > 50


def test_expert_policy_re_plans_from_off_plan_states():
    """Jump the drone elsewhere mid-episode without reset: the next call re-plans from there."""
    policy = ExpertPolicy(eps=0.5, K=K)
    env = gym.make("Quad2DTarget-v0")
    obs, _ = env.reset(options={"state": X0, "target": [0.0, 0.0]})
    policy.reset()
    for _ in range(20):
        obs, *_ = env.step(policy(obs))
    jump = np.array([-4.0, 3.0, 0.0, -1.0, -0.2, 0.5])
    obs, _ = env.reset(options={"state": jump, "target": [0.0, 0.0]})
    action = policy(obs)  # no reset: the warm start is wrong, the ladder still finds the plan
    assert policy.last_result.success
    np.testing.assert_allclose(policy.last_result.x[0], jump, atol=1e-6)
    assert action.shape == (2,) and action.dtype == np.float32


def test_label_answers_independent_state_queries_with_the_optimal_node_control():
    policy = ExpertPolicy(eps=0.2, K=K)
    states = np.array([X0, [-2.0, 1.0, 0.5, -0.5, 0.1, 3.0], [np.nan] * 6])
    labels = policy.label(states)
    assert labels.shape == (3, 2)
    np.testing.assert_allclose(labels[0], np.clip(solve_one(X0, 0.2, K=K).u[0], 0, 1), atol=1e-6)
    assert np.all((labels[1] >= 0) & (labels[1] <= 1))
    assert np.isnan(labels[2]).all()
    np.testing.assert_allclose(policy(states[:2]), labels[:2])  # a batch is a query


def test_expert_policy_has_the_policy_interface():
    policy = ExpertPolicy(K=21)
    assert policy.name == "expert(eps=0.2)"  # names state the cost, as the G&CNets do
    u = policy(np.zeros(6, dtype=np.float32) + 0.5)
    assert u.shape == (2,) and np.all((u >= 0) & (u <= 1))
    policy.reset()
    assert policy.last_result is None
    with pytest.raises(ValueError, match="eps"):
        ExpertPolicy(eps=2.0)
