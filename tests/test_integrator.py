"""The physics step: the motor lag in closed form, RK4's drag limit, and lag-free flights unchanged.

Over a physics step the command is constant, so the first-order motor lag has the exact
solution ``m(t) = a + (m0 - a) exp(-t / tau)``; the kernel steps the motors by it and feeds
the rigid-body RK4 from it (``quad2d_env.simulator.lag_weights``). RK4 on the lag itself
diverged once the physics step exceeded about 2.8 tau (a 0.5 ms lag: motor state -6e6 at
step 2).
"""

import importlib.util
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from quad2d_env import Quad2DConfig, Simulator, dynamics, hover_state, make_config
from quad2d_env.simulator import lag_weights

REFERENCE = Path(__file__).with_name("reference")
SUB_MS = [5e-4, 1e-4]  # a physics step of 2 ms is 4 and 20 lags


def _fly(cfg: Quad2DConfig, start, commands) -> tuple[np.ndarray, np.ndarray]:
    """States and motor states after each control step of a single drone flying ``commands``."""
    sim = Simulator(cfg, 1)
    sim.reset(0, np.asarray(start, dtype=float), np.zeros(2))
    states, motors = [], []
    for u in commands:
        sim.step(np.ascontiguousarray(u, dtype=float)[None])
        states.append(sim.states[0])
        motors.append(sim.motor_throttles[0])
    return np.array(states), np.array(motors)


def _wide(**overrides) -> Quad2DConfig:
    """A config whose failure rules never stop the flights of these tests."""
    return make_config(flight_box=(1e3, 1e3), max_pitch=1e3, **overrides)


@pytest.mark.parametrize("tau", SUB_MS + [0.05])
@pytest.mark.parametrize("grid", [(0.01, 5), (1e-4, 1)], ids=["default-2ms", "fine-0.1ms"])
def test_the_motor_state_is_the_exact_first_order_step_response(tau, grid):
    dt, substeps = grid
    cfg = _wide(motor_time_constant=tau, dt=dt, substeps=substeps, max_episode_time=1.0)
    a = np.array([0.9, 0.1])
    _, motors = _fly(cfg, hover_state(), np.tile(a, (40, 1)))
    t = dt * np.arange(1, 41)[:, None]
    expected = a + (cfg.hover_throttle - a) * np.exp(-t / tau)
    np.testing.assert_allclose(motors, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("tau", SUB_MS + [0.05])
def test_pitch_and_pitch_rate_are_the_closed_form_of_the_lagged_motors(tau):
    """q' = L dF / I (m2 - m1) is linear in the motors, so the step integrates it exactly."""
    cfg = _wide(motor_time_constant=tau)
    p = cfg.params
    rot = p.arm_length * p.thrust_range / p.inertia
    th0, q0 = 0.1, 0.3
    a = np.array([0.55, 0.6])
    states, _ = _fly(cfg, [0, 0, 0, 0, th0, q0], np.tile(a, (30, 1)))
    t = cfg.dt * np.arange(1, 31)
    gap, settle = a[1] - a[0], 1.0 - np.exp(-t / tau)  # m2 - m1 starts at 0 (hover on both sides)
    q = q0 + rot * (gap * t - gap * tau * settle)
    theta = th0 + q0 * t + rot * (gap * t**2 / 2 - gap * tau * (t - tau * settle))
    np.testing.assert_allclose(states[:, 5], q, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(states[:, 4], theta, rtol=1e-12, atol=1e-12)


def _reference_flight(x0, throttles, cfg: Quad2DConfig) -> np.ndarray:
    """The ODE with the motor lag, zero-order-hold commands, by DOP853 at tight tolerance."""
    tau, y = cfg.motor_time_constant, np.concatenate([x0, np.full(2, cfg.hover_throttle)])
    out = []
    for u in throttles:

        def rhs(_t, y, u=u):
            return np.concatenate([dynamics(y[:6], y[6:], cfg.params), (u - y[6:]) / tau])

        y = solve_ivp(rhs, (0.0, cfg.dt), y, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        out.append(y[:6].copy())
    return np.array(out)


@pytest.mark.parametrize("tau", SUB_MS)
def test_sub_millisecond_motor_lags_fly_as_the_high_accuracy_integration_does(tau):
    cfg = _wide(motor_time_constant=tau)
    x0 = np.array([1.0, -2.0, 0.5, 1.0, 0.2, 0.0])
    throttles = np.random.default_rng(3).uniform(0, 1, (100, 2))
    states, _ = _fly(cfg, x0, throttles)
    np.testing.assert_allclose(states, _reference_flight(x0, throttles, cfg), rtol=0, atol=1e-7)


@pytest.mark.parametrize("tau", SUB_MS)
def test_a_sub_millisecond_motor_lag_hovers_without_failing(tau):
    env = gym.make("Quad2DTarget-v0", motor_time_constant=tau).unwrapped
    env.reset(options={"state": hover_state(2.0, 1.0)})
    hover = np.full(2, env.config.hover_throttle, dtype=np.float32)
    for _ in range(300):
        _, _, terminated, _, info = env.step(hover)
        assert not terminated and not info["failed"]
    np.testing.assert_allclose(info["state"], hover_state(2.0, 1.0), atol=1e-6)


@pytest.mark.parametrize("tau", [1e6, 0.05, 2e-3, 5e-4, 1e-4, 1e-300])
def test_the_stage_weights_make_rk4_integrate_the_decay_and_its_moment_exactly(tau):
    """RK4 weighs stages 1/6, 2/6, 2/6, 1/6 for the step, and 1/6, 1/6, 1/6 times h for its first moment."""
    cfg = make_config(motor_time_constant=tau)
    h, w = cfg.physics_dt, lag_weights(cfg)
    mean = quad(lambda t: math.exp(-t / tau), 0, h, epsabs=1e-300, epsrel=1e-13)[0] / h
    moment = quad(lambda t: (h - t) * math.exp(-t / tau), 0, h, epsabs=1e-300, epsrel=1e-13)[0] / h**2
    assert (w["lag_w0"] + 4 * w["lag_wh"] + w["lag_w1"]) / 6 == pytest.approx(mean, rel=1e-12, abs=1e-15)
    assert (w["lag_w0"] + 2 * w["lag_wh"]) / 6 == pytest.approx(moment, rel=1e-12, abs=1e-15)
    assert w["lag_e1"] == pytest.approx(math.exp(-h / tau), rel=1e-15, abs=1e-300)


def test_lag_free_flights_equal_the_recorded_reference():
    """Recorded before the lag was integrated in closed form (see the recorder's docstring); bit-identical on
    the machine that recorded it. The kernel is built for the CPU it runs on (-march=native, -ffast-math), so
    another CPU may round differently in the last bits: the test allows that, and nothing more."""
    spec = importlib.util.spec_from_file_location("record", REFERENCE / "record_lag_free_flights.py")
    assert spec is not None and spec.loader is not None
    recorder = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recorder)
    reference = np.load(REFERENCE / "lag_free_flights.npz")
    flights = recorder.flights()
    assert set(flights) == set(reference.files) - {"commit"}
    for name, states in flights.items():
        np.testing.assert_allclose(states, reference[name], rtol=1e-12, atol=1e-12, err_msg=name)


def test_a_drag_just_below_the_rk4_limit_still_damps_the_velocity():
    cfg = Quad2DConfig()
    stiff = make_config(cfg, drag=0.99 * cfg.max_drag, flight_box=(1e3, 1e3), gravity=1e-9, thrust_min=0.0)
    # No thrust, (almost) no gravity: only the drag acts on the velocity.
    states, _ = _fly(stiff, [0, 0, 5.0, -3.0, 0, 0], np.zeros((20, 2)))
    speed = np.linalg.norm(states[:, 2:4], axis=1)
    assert np.all(np.diff(speed) < 0) and speed[-1] < 0.05 * speed[0]
