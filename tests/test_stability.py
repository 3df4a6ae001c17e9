"""The delay margin from the linearised closed loop."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from evaluate.stability import delay_margin_linear, hover_equilibrium, policy_delay_margin
from policies.cascaded_pd import CascadedPD
from quad2d_env import Quad2DConfig, dynamics


def test_integrator_with_delayed_proportional_feedback_has_margin_pi_over_2k():
    for k in (0.5, 2.0, 10.0):
        assert delay_margin_linear([[0.0]], [[1.0]], [[-k]]) == pytest.approx(np.pi / (2 * k), rel=1e-6)


def test_unstable_loop_without_delay_is_refused():
    with pytest.raises(ValueError, match="unstable without delay"):
        delay_margin_linear([[1.0]], [[1.0]], [[-0.5]])


def test_hover_equilibrium_is_a_rest_point_of_the_closed_loop():
    policy = CascadedPD()
    x = hover_equilibrium(policy)
    np.testing.assert_allclose(dynamics(x, policy(x)), 0.0, atol=1e-9)


def _perturbation_growth(delay):
    cfg = Quad2DConfig(
        dt=0.002,
        substeps=1,
        delay=delay,
        max_episode_time=30.0,
        terminate_on_arrival=False,
        flight_box=(1e3, 1e3),
        max_pitch=10.0,
    )
    env = gym.make("Quad2DTarget-v0", config=cfg)
    policy = CascadedPD()
    obs, _ = env.reset(options={"state": [0.0, 0.0, 0.0, 0.0, 0.02, 0.0], "target": (0.0, 0.0)})
    peaks = []
    for _ in range(3000):  # 6 s
        obs, *_ = env.step(policy(obs))
        peaks.append(abs(obs[4]))
    return max(peaks[-500:]) / 0.02


def test_margin_separates_decaying_from_growing_oscillations_in_the_simulator():
    tau = policy_delay_margin(CascadedPD())
    assert 0.005 < tau < 0.2
    below = round(0.7 * tau / 0.002) * 0.002
    above = round(1.4 * tau / 0.002) * 0.002
    assert _perturbation_growth(below) < 0.5
    assert _perturbation_growth(above) > 2.0


PPO = Path(__file__).resolve().parents[1] / "policies" / "models" / "ppo"
_PPO_MARGIN = (
    "import sys, torch; torch.set_num_threads(int(sys.argv[1])); "
    "from policies.rl_runs import load_rl_policy; from evaluate.stability import policy_delay_margin; "
    f"print(repr(policy_delay_margin(load_rl_policy({str(PPO)!r}))))"
)


@pytest.mark.slow
def test_ppo_delay_margin_is_the_same_in_two_fresh_processes():
    pytest.importorskip("stable_baselines3")
    # Different torch thread counts: float32 kernels may then round differently; the margin must not move.
    margins = [
        float(
            subprocess.run(
                [sys.executable, "-c", _PPO_MARGIN, str(threads)], check=True, capture_output=True, text=True
            )
            .stdout.strip()
            .splitlines()[-1]
        )
        for threads in (1, 2)
    ]
    assert margins[0] == pytest.approx(margins[1], rel=1e-9)
    assert round(1e3 * margins[0], 1) == round(1e3 * margins[1], 1)


@pytest.mark.slow
def test_ppo_delay_margin_is_the_float64_networks_and_a_float32_appropriate_step_agrees():
    pytest.importorskip("stable_baselines3")
    import casadi as ca

    from evaluate.stability import _jacobian
    from policies.rl_runs import load_rl_policy
    from quad2d_env.config import QuadParams
    from quad2d_env.dynamics import casadi_dynamics

    policy = load_rl_policy(PPO)
    exact = policy.float64()
    x = np.random.default_rng(0).normal(size=(50, 6))
    np.testing.assert_allclose(exact(x), policy(x), atol=1e-6)  # the same network, in float64
    margin = policy_delay_margin(policy)
    # Independently: the float32 policy itself, differentiated with a step its rounding allows.
    x_eq = hover_equilibrium(exact)
    f, s, u = casadi_dynamics(QuadParams()), ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    A, B = (
        np.asarray(M)
        for M in ca.Function("lin", [s, u], [ca.jacobian(f(s, u), s), ca.jacobian(f(s, u), u)])(x_eq, exact(x_eq))
    )
    assert delay_margin_linear(A, B, _jacobian(policy, x_eq, h=1e-3)) == pytest.approx(margin, rel=1e-3)
