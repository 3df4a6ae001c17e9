"""DiffG&C: minimum-snap polynomials, minimum feasible time, flatness, and tracking."""

from math import factorial

import gymnasium as gym
import numpy as np
import pytest

from evaluate.rollout import fly
from policies.diffgc import DiffGC, MinSnapPlan, _coefficients, flat_controls, initial_derivatives, plan_min_snap
from quad2d_env import Quad2DConfig

CFG = Quad2DConfig()
REST_START = np.array([-5.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # [0, 2.5] to [5, 2.5], the paper's example
MOVING_START = np.array([3.0, -2.0, 1.5, -1.0, 0.3, 0.005])


@pytest.mark.parametrize("obs", [REST_START, MOVING_START])
@pytest.mark.parametrize("start", ["state", "free"])
def test_polynomial_meets_its_boundary_conditions(obs, start):
    plan = plan_min_snap(obs, CFG, start=start)
    d0 = initial_derivatives(obs, CFG)
    fixed = 4 if start == "state" else 2
    for order in range(fixed):
        np.testing.assert_allclose(plan.derivatives([0.0], order)[0], d0[order], atol=1e-9)
    for order in range(4):
        np.testing.assert_allclose(plan.derivatives([plan.tf], order)[0], 0.0, atol=1e-9)


def test_plan_is_the_minimum_snap_curve_among_higher_degree_polynomials():
    """The degree-7 interpolant minimises snap: a degree-11 QP with the same conditions finds the same curve."""
    deg = 11

    def basis(s, order):
        return np.array(
            [factorial(k) / factorial(k - order) * s ** (k - order) if k >= order else 0.0 for k in range(deg + 1)]
        )

    Q = np.zeros((deg + 1, deg + 1))
    for i in range(4, deg + 1):
        for j in range(4, deg + 1):
            Q[i, j] = factorial(i) / factorial(i - 4) * factorial(j) / factorial(j - 4) / (i + j - 7)
    A = np.array([basis(0.0, d) for d in range(4)] + [basis(1.0, d) for d in range(4)])
    tf = 3.0
    start = initial_derivatives(MOVING_START, CFG)
    b = np.vstack([start * tf ** np.arange(4)[:, None], np.zeros((4, 2))])
    kkt = np.block([[2 * Q, A.T], [A, np.zeros((8, 8))]])
    c11 = np.linalg.solve(kkt, np.vstack([np.zeros((deg + 1, 2)), b]))[: deg + 1]
    s = np.linspace(0, 1, 50)
    p11 = np.array([basis(v, 0) for v in s]) @ c11
    p7 = MinSnapPlan(_coefficients(start, tf), tf, True, 0).position(s * tf)
    np.testing.assert_allclose(p7, p11, atol=1e-7)


@pytest.mark.parametrize("obs", [REST_START, np.array([-10.0, -2.5, 0, 0, 0, 0]), np.array([-1.0, 2.5, 0, 0, 0, 0])])
def test_thrusts_stay_inside_the_limits_at_the_time_found_and_leave_them_just_below(obs):
    plan = plan_min_snap(obs, CFG)
    assert plan.feasible
    t = np.linspace(0.0, plan.tf, 20_000)
    u = flat_controls(plan, t, CFG)["u"]
    thrust = CFG.params.thrust_min + u * CFG.params.thrust_range  # per side, N
    assert thrust.min() >= CFG.params.thrust_min - 1e-3 and thrust.max() <= CFG.params.thrust_max + 1e-3
    for mode in ("state", "free"):
        faster = plan_min_snap(obs, CFG, start=mode)
        shorter = MinSnapPlan(
            _coefficients(initial_derivatives(obs, CFG)[: 4 if mode == "state" else 2], faster.tf * 0.99),
            faster.tf * 0.99,
            False,
            0,
        )
        u = flat_controls(shorter, np.linspace(0.0, shorter.tf, 20_000), CFG)["u"]
        assert u.min() < 0.0 or u.max() > 1.0


def test_flatness_feed_forward_alone_flies_the_polynomial():
    """Open loop, the throttles recovered by flatness reproduce the planned path (drag included)."""
    cfg = Quad2DConfig(dt=0.001, substeps=1, max_episode_time=10.0)
    plan = plan_min_snap(REST_START, cfg)
    env = gym.make("Quad2DTarget-v0", config=cfg, terminate_on_arrival=False)
    env.reset(options={"state": [0.0, 2.5, 0, 0, 0, 0], "target": (5.0, 2.5)})
    steps = int(plan.tf / cfg.dt)
    # Each period gets the feed-forward at its midpoint (zero-order hold).
    u = flat_controls(plan, (np.arange(steps) + 0.5) * cfg.dt, cfg)["u"]
    for k in range(steps):
        obs = env.step(u[k])[0]
    planned = plan.position([steps * cfg.dt])[0]
    assert np.abs(obs[:2] - planned).max() < 0.05


def test_diffgc_flies_the_flight_test_scenario_to_the_targets():
    env = gym.make("Quad2DTarget-v0")
    policy = DiffGC(CFG)
    for target in ((5.0, 2.5), (5.0, 1.5), (5.0, 0.5)):
        frame = fly(env, policy, options={"state": [0.0, -1.5, 0, 0, 0, 0], "target": target})
        assert frame.arrived.iloc[-2]
        assert frame.t.iloc[-1] <= policy.plans[0].tf + 0.5


def test_batched_diffgc_matches_row_by_row():
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (3, 6)) * [5, 5, 1, 1, 0.2, 0.01]
    batch = DiffGC(CFG)
    singles = [DiffGC(CFG) for _ in range(3)]
    for _ in range(5):
        ub = batch.act(obs)
        us = np.array([p.act(o) for p, o in zip(singles, obs)])
        np.testing.assert_array_equal(ub, us)
    batch.reset([1])
    assert batch.plans[1] is None and batch.plans[0] is not None


def test_bad_state_is_refused():
    with pytest.raises(ValueError, match="finite"):
        plan_min_snap(np.array([np.nan, 0, 0, 0, 0, 0]), CFG)
    with pytest.raises(ValueError, match="start"):
        plan_min_snap(REST_START, CFG, start="sideways")
