"""The simulator integrates exactly the paper's equations of motion."""

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from quad2d_env import Quad2DConfig, QuadParams, Simulator, casadi_dynamics, dynamics, hover_state

finite = st.floats(-50, 50, allow_nan=False)
states = st.tuples(finite, finite, finite, finite, st.floats(-np.pi, np.pi), st.floats(-20, 20))
controls = st.tuples(st.floats(0, 1), st.floats(0, 1))


@st.composite
def quad_params(draw) -> QuadParams:
    """Every QuadParams field varied, within its validity rules (thrust_min < thrust_max)."""
    thrust_min = draw(st.floats(0.0, 3.0))
    return QuadParams(
        mass=draw(st.floats(0.1, 1.0)),
        inertia=draw(st.floats(5e-4, 5e-3)),
        arm_length=draw(st.floats(0.03, 0.2)),
        thrust_min=thrust_min,
        thrust_max=thrust_min + draw(st.floats(0.1, 3.0)),
        drag=draw(st.floats(0.0, 1.0)),
        gravity=draw(st.floats(1.0, 20.0)),
    )


def test_the_params_strategy_covers_every_field():
    import dataclasses

    varied = {"mass", "inertia", "arm_length", "thrust_min", "thrust_max", "drag", "gravity"}
    assert {f.name for f in dataclasses.fields(QuadParams)} == varied


def _rk4(x, u, h, params):
    k1 = dynamics(x, u, params)
    k2 = dynamics(x + h / 2 * k1, u, params)
    k3 = dynamics(x + h / 2 * k2, u, params)
    k4 = dynamics(x + h * k3, u, params)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@settings(max_examples=60, deadline=None)
@given(states, controls, quad_params())
def test_casadi_model_equals_numpy_model(x, u, params):
    f = casadi_dynamics(params)
    np.testing.assert_allclose(
        np.asarray(f(x, u)).ravel(), dynamics(np.array(x), np.array(u), params), rtol=1e-13, atol=1e-11
    )


@settings(max_examples=60, deadline=None)
@given(states, controls, quad_params())
def test_native_step_is_rk4_of_the_numpy_model(x, u, params):
    """One control step with one substep is one classical RK4 step of dynamics(), for any QuadParams."""
    cfg = Quad2DConfig(params=params, dt=1e-3, substeps=1, flight_box=(1e3, 1e3), max_pitch=10.0)
    sim = Simulator(cfg, 1)
    sim.reset(0, x, (0.0, 0.0))
    sim.step(np.array(u))
    np.testing.assert_allclose(sim.states[0], _rk4(np.array(x), np.array(u), 1e-3, params), rtol=1e-12, atol=1e-12)


def _reference_flight(x0, throttles, dt, params, motor_tau=0.0, u0=None):
    """The paper's ODE with zero-order-hold throttles, integrated by DOP853 at tight tolerance."""
    x = np.array(x0, dtype=float)
    if motor_tau > 0:
        x = np.concatenate([x, u0])
    out = []
    for u in throttles:

        def rhs(_t, y, u=u):
            if motor_tau > 0:
                return np.concatenate([dynamics(y[:6], y[6:], params), (u - y[6:]) / motor_tau])
            return dynamics(y, u, params)

        x = solve_ivp(rhs, (0.0, dt), x, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        out.append(x[:6].copy())
    return np.array(out)


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_simulator_matches_high_accuracy_integration_over_random_throttles(seed):
    rng = np.random.default_rng(seed)
    cfg = Quad2DConfig(flight_box=(1e3, 1e3), max_pitch=1e3)
    env = gym.make("Quad2DTarget-v0", config=cfg).unwrapped
    x0 = rng.uniform(-1, 1, 6) * [10, 10, 5, 5, 1, 0.01]
    throttles = rng.uniform(0, 1, (150, 2))
    env.reset(options={"state": x0})
    sim = [env.step(u.astype(np.float32))[4]["state"] for u in throttles]
    ref = _reference_flight(x0, throttles.astype(np.float32).astype(float), cfg.dt, cfg.params)
    np.testing.assert_allclose(np.array(sim), ref, rtol=0, atol=1e-7)


@pytest.mark.parametrize(
    "params",
    [
        QuadParams(),
        QuadParams(mass=0.45, inertia=0.0014, arm_length=0.08, thrust_min=1.6, thrust_max=2.4, drag=0.3, gravity=9.7),
    ],
    ids=["default", "all-fields-changed"],
)
def test_motor_lag_matches_high_accuracy_integration(params):
    rng = np.random.default_rng(3)
    tau = 0.03
    cfg = Quad2DConfig(params=params, motor_time_constant=tau, flight_box=(1e3, 1e3), max_pitch=1e3)
    env = gym.make("Quad2DTarget-v0", config=cfg).unwrapped
    x0 = np.array([1.0, -2.0, 0.5, 1.0, 0.2, 0.0])
    throttles = rng.uniform(0, 1, (100, 2)).astype(np.float32)
    env.reset(options={"state": x0})
    sim = [env.step(u)[4]["state"] for u in throttles]
    u0 = np.full(2, cfg.hover_throttle)
    ref = _reference_flight(x0, throttles.astype(float), cfg.dt, cfg.params, motor_tau=tau, u0=u0)
    np.testing.assert_allclose(np.array(sim), ref, rtol=0, atol=1e-7)


def test_hover_throttle_is_an_equilibrium(config):
    np.testing.assert_allclose(dynamics(hover_state(), np.full(2, config.hover_throttle)), 0, atol=1e-12)
    env = gym.make("Quad2DTarget-v0", max_episode_steps=10000)
    env.reset(options={"state": hover_state(3.0, -2.0), "target": (3.0, -2.0)})
    for _ in range(1000):  # 10 s
        obs, reward, terminated, truncated, info = env.step(np.full(2, config.hover_throttle))
    np.testing.assert_allclose(info["state"], hover_state(3.0, -2.0), atol=1e-5)


def _step_response(delay, dt, substeps, steps, hold_hover_steps=0):
    cfg = Quad2DConfig(delay=delay, dt=dt, substeps=substeps, max_episode_time=100.0)
    env = gym.make("Quad2DTarget-v0", config=cfg).unwrapped
    env.reset(options={"state": hover_state(), "target": (0.0, 5.0)})
    u_hover = np.full(2, cfg.hover_throttle)
    u_step = np.array([0.7, 0.6])  # climb and pitch
    out = []
    for k in range(steps):
        out.append(env.step(u_hover if k < hold_hover_steps else u_step)[4]["state"])
    return np.array(out)


def test_delay_of_whole_control_periods_shifts_the_step_response():
    delayed = _step_response(0.02, 0.01, 5, 60)  # tau = 2 control periods
    direct = _step_response(0.0, 0.01, 5, 58)
    np.testing.assert_allclose(delayed[:2], np.tile(hover_state(), (2, 1)), atol=1e-9)
    np.testing.assert_allclose(delayed[2:], direct, rtol=0, atol=1e-12)


def test_delay_acts_with_the_resolution_of_the_physics_step():
    """18 ms at 2 ms physics steps: the paper's delay, not a whole 10 ms control period."""
    delayed = _step_response(0.018, 0.01, 5, 50)
    # Same 2 ms RK4 grid, commanded every physics step, step issued 9 steps late.
    fine = _step_response(0.0, 0.002, 1, 250, hold_hover_steps=9)
    np.testing.assert_allclose(delayed, fine[4::5], rtol=0, atol=1e-12)
    assert np.abs(delayed[1] - hover_state()).max() > 1e-6  # it moved within the 2nd period


@pytest.mark.parametrize("delay", [0.03, 0.036])
def test_commands_in_the_delay_line_carry_the_state_to_where_the_next_command_acts(delay):
    """30 ms: 3 whole periods; 36 ms: 3.6 periods, so the line ends inside a period."""
    from quad2d_env.simulator import carry_forward

    env = gym.make("Quad2DTarget-v0", delay=delay).unwrapped
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(4):
        env.step(rng.uniform(0, 1, 2))
    pending = env.pending_commands()
    assert pending.shape == (env.config.delay_steps, 2)
    predicted = carry_forward(env.config, [env.state], pending[None])[0]
    # The line empties over the next delay_steps physics steps: the reference RK4 at that step.
    x = env.state
    for u in pending:
        x = _rk4(x, u, env.config.physics_dt, env.params)
    np.testing.assert_allclose(predicted, x, rtol=0, atol=1e-9)
    if delay == 0.03:  # whole periods: the env itself gets there while its own new commands are still queued
        for _ in range(3):
            env.step(rng.uniform(0, 1, 2))
        np.testing.assert_allclose(predicted, env.state, rtol=0, atol=1e-12)


def test_no_delay_means_an_empty_delay_line_and_no_carrying_forward():
    from quad2d_env.simulator import carry_forward

    env = gym.make("Quad2DTarget-v0").unwrapped
    env.reset(seed=3)
    assert env.pending_commands().shape == (0, 2)
    np.testing.assert_array_equal(carry_forward(env.config, [env.state], np.zeros((1, 0, 2)))[0], env.state)


def test_carrying_forward_refuses_motor_lag_and_mismatched_commands():
    from quad2d_env.simulator import carry_forward

    with pytest.raises(ValueError, match="motor lag"):
        carry_forward(Quad2DConfig(motor_time_constant=0.02), np.zeros((1, 6)), np.zeros((1, 3, 2)))
    with pytest.raises(ValueError, match=r"shape \(2, m, 2\)"):
        carry_forward(Quad2DConfig(), np.zeros((2, 6)), np.zeros((1, 3, 2)))


def test_out_of_range_actions_are_clipped_to_the_throttle_limits():
    a = gym.make("Quad2DTarget-v0", throttle_limits=(0.1, 0.6)).unwrapped
    b = gym.make("Quad2DTarget-v0", throttle_limits=(0.1, 0.6)).unwrapped
    a.reset(seed=1)
    b.reset(seed=1)
    for _ in range(20):
        sa = a.step(np.array([1.7, -3.0]))[4]["state"]
        sb = b.step(np.array([0.6, 0.1]))[4]["state"]
    np.testing.assert_array_equal(sa, sb)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises_and_leaves_the_state_unchanged(bad):
    env = gym.make("Quad2DTarget-v0").unwrapped
    env.reset(seed=0)
    before = env.state
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0.3, bad], dtype=np.float32))
    np.testing.assert_array_equal(env.state, before)


@pytest.mark.parametrize("action", [[0.5], [0.5, 0.5, 0.5], "up"])
def test_malformed_action_raises_value_error(action):
    env = gym.make("Quad2DTarget-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(action)


def test_list_and_float64_actions_are_accepted():
    env = gym.make("Quad2DTarget-v0").unwrapped
    env.reset(seed=0)
    s1 = env.step([0.3, 0.4])[4]["state"]
    env.reset(seed=0)
    s2 = env.step(np.array([0.3, 0.4]))[4]["state"]
    np.testing.assert_array_equal(s1, s2)


def test_drag_decelerates_a_coasting_drone():
    """With beta > 0 and thrust balancing gravity, horizontal speed decays as exp(-beta t)."""
    env = gym.make("Quad2DTarget-v0").unwrapped
    env.reset(options={"state": [0, 0, 2.0, 0, 0, 0]})
    for _ in range(100):
        info = env.step(np.full(2, env.config.hover_throttle))[4]
    assert info["state"][2] == pytest.approx(2.0 * np.exp(-0.5 * 1.0), rel=1e-9)
