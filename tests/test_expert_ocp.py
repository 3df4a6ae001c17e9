"""The optimal-control expert solves the paper's problem, and its solutions are physically right.

Real IPOPT throughout; small K where the claim allows it.
"""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from expert.quadrotor_ocp import DEFAULT_TF_BOUNDS, Tolerance, get_ocp, solve_one, verify
from expert.transcription import OCP, Guess, HermiteSimpson
from expert.warmstart import SolutionLibrary, Trajectory
from quad2d_env import PAPER_INITIAL_BOX, Quad2DConfig, Simulator

X0 = np.array([6.0, -4.0, -2.0, 3.0, 0.4, 0.0])


def _box_sample(n, seed):
    box = np.asarray(PAPER_INITIAL_BOX)
    return np.random.default_rng(seed).uniform(box[:, 0], box[:, 1], size=(n, 6))


# --- the generic transcription ---------------------------------------------
def test_double_integrator_plugs_into_the_generic_transcription():
    """The docstring's example: time-optimal x'' = u, |u| <= 1, from (1, 0) to rest at 0 takes 2 s."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    f = ca.Function("f", [x, u], [ca.vertcat(x[1], u)])
    ocp = OCP(dynamics=f, u_bounds=([-1.0], [1.0]), tf_bounds=(0.1, 10.0), mayer=lambda tf, xf, p: tf)
    hs = HermiteSimpson(ocp, K=41)
    sol = hs.solve(x0=[1.0, 0.0], xf=[0.0, 0.0])
    assert sol.success
    assert abs(sol.tf - 2.0) < 1e-2
    # bang-bang: full push, then full brake
    assert sol.u[2, 0] == pytest.approx(-1.0, abs=1e-3) and sol.u[-3, 0] == pytest.approx(1.0, abs=1e-3)


def test_transcription_docstring_example_runs():
    import expert.transcription as tr

    example = tr.__doc__.split("x'' = u``::")[1]
    exec(compile("\n".join(line[4:] for line in example.splitlines()), "docstring", "exec"), {})


def _double_integrator():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    return ca.Function("f", [x, u], [ca.vertcat(x[1], u)])


def test_generic_transcription_honours_state_bounds():
    """|v| <= 0.5: accelerate 0.5 s, cruise 1.5 s, brake 0.5 s: tf = 2.5 s."""
    ocp = OCP(
        dynamics=_double_integrator(),
        u_bounds=([-1.0], [1.0]),
        x_bounds=([-5, -0.5], [5, 0.5]),
        tf_bounds=(0.1, 10.0),
        mayer=lambda tf, xf, p: tf,
    )
    sol = HermiteSimpson(ocp, K=51).solve([1.0, 0.0], [0.0, 0.0])
    assert sol.success and sol.tf == pytest.approx(2.5, abs=2e-2)
    assert np.all(np.abs(sol.x[:, 1]) <= 0.5 + 1e-6)


@pytest.mark.parametrize("control", ["linear", "quadratic"])
def test_generic_transcription_integrates_the_lagrange_term(control):
    """Minimum energy, fixed tf = 2 (equal bounds), rest to rest over 1 m: cost 12 d^2 / T^3 = 1.5."""
    ocp = OCP(dynamics=_double_integrator(), lagrange=lambda x, u, p: u[0] ** 2, tf_bounds=(2.0, 2.0))
    sol = HermiteSimpson(ocp, K=21, control=control).solve([1.0, 0.0], [0.0, 0.0])
    assert sol.success and sol.cost == pytest.approx(1.5, rel=1e-6)
    np.testing.assert_allclose(sol.control_at(sol.t)[:, 0], sol.u[:, 0], atol=1e-12)


def test_nlp_is_built_once_and_re_solved_with_new_initial_states():
    ocp = get_ocp(K=21)
    solver = ocp.cold.solver
    a = ocp.solve(X0, 0.2)
    b = ocp.solve(-X0, 0.5)
    assert get_ocp(K=21) is ocp and ocp.cold.solver is solver
    assert a.success and b.success and a.tf != b.tf
    np.testing.assert_allclose(a.x[0], X0) and np.testing.assert_allclose(b.x[0], -X0)


# --- solve_one ---------------------------------------------------------------
def test_solve_one_returns_grid_nodes_midpoints_tf_cost_and_statistics():
    r = solve_one(X0, 0.2, K=41)
    assert r.success and r.cause is None and r.status == "Solve_Succeeded"
    assert r.t.shape == (41,) and r.x.shape == (41, 6) and r.u.shape == (41, 2)
    assert r.x_mid.shape == (40, 6) and r.u_mid.shape == (40, 2) and r.t_mid.shape == (40,)
    np.testing.assert_allclose(r.t, np.linspace(0, r.tf, 41))
    np.testing.assert_allclose(r.x[0], X0)
    np.testing.assert_allclose(r.x[-1], 0.0, atol=1e-12)  # x(tf) = 0: the target
    assert np.all(r.u >= -1e-6) and np.all(r.u <= 1 + 1e-6)
    assert r.iterations > 0 and r.solve_time > 0 and r.wall_time >= r.solve_time
    # cost = (1 - eps) tf + eps * int(u1^2 + u2^2) dt (trapezoid on the fine grid is close to Simpson)
    t, _, u = r.solution.fine()
    energy = np.trapezoid((u**2).sum(axis=1), t) if hasattr(np, "trapezoid") else np.trapz((u**2).sum(axis=1), t)
    assert r.cost == pytest.approx(0.8 * r.tf + 0.2 * energy, rel=1e-3)


@pytest.mark.parametrize("eps", [0.2, 0.5])
def test_solved_controls_flown_through_the_simulator_land_on_the_target(eps):
    """The acceptance check: IPOPT's controls, flown open loop in the env's simulator, arrive."""
    tol = Tolerance().resolve(Quad2DConfig())
    assert (tol.position, tol.speed) == (Quad2DConfig().arrival_radius, Quad2DConfig().arrival_speed)
    for x0 in _box_sample(4, seed=3):
        r = solve_one(x0, eps, K=81)
        assert r.success, r.cause
        v = r.verification
        assert v.ok and v.dt <= Quad2DConfig().dt
        assert v.miss_position <= tol.position and v.miss_speed <= tol.speed
        assert v.miss_position < 0.5 * tol.position  # typical misses are millimetres
        # independently, with a 4x finer control period and the env's own stepping code
        h = r.tf / (r.K - 1)
        m = math.ceil(h / 0.0025)
        sim = Simulator(Quad2DConfig(dt=h / m, substeps=2, flight_box=(1e6, 1e6), max_pitch=1e3), 1)
        sim.reset(0, x0, (0.0, 0.0))
        for k in range((r.K - 1) * m):
            sim.step(np.ascontiguousarray(r.control_at((k + 0.5) * h / m)[0]))
        end = sim.states[0]
        assert np.hypot(end[0], end[1]) <= tol.position and np.hypot(end[2], end[3]) <= tol.speed


def test_verification_rejects_controls_that_do_not_reach_the_target():
    r = solve_one(X0, 0.2, K=41)
    bad = dataclasses.replace(
        r.solution, u=np.clip(r.solution.u + 0.05, 0, 1), u_mid=np.clip(r.solution.u_mid + 0.05, 0, 1)
    )
    assert verify(r.solution).ok
    assert not verify(bad).ok


def test_bellman_remaining_time_matches_half_way_resolve():
    """Optimality principle: from the state half-way along, the optimal time left is tf - t_half."""
    r = solve_one(X0, 0.2, K=81)
    k = 40
    r2 = solve_one(r.x[k], 0.2, K=81)
    assert r.success and r2.success
    assert r2.tf == pytest.approx(r.tf - r.t[k], abs=5e-3)
    # and the cost-to-go is the remaining part of the cost
    assert r2.cost < r.cost


def test_time_optimal_controls_are_bang_bang():
    """eps = 0: the Hamiltonian is linear in u, so each throttle sits on a bound between switches."""
    r = solve_one(X0, 0.0, K=81)
    assert r.success, r.cause
    at_bound = np.minimum(np.abs(r.u), np.abs(1 - r.u)) < 0.02
    assert at_bound.mean() > 0.9
    for i in range(2):
        off = np.flatnonzero(~at_bound[:, i])
        switches = np.count_nonzero(np.diff(np.round(r.u[at_bound[:, i], i])))
        # the few off-bound nodes are switching instants: no singular arc, no chattering
        assert len(off) <= 2 * switches + 1 and switches <= 4


def test_final_time_converges_with_K():
    tf = {K: solve_one(X0, 0.2, K=K).tf for K in (41, 81, 161)}
    assert abs(tf[41] - tf[81]) < 2e-3 * tf[81]
    assert abs(tf[81] - tf[161]) < 1e-3 * tf[81]


@pytest.mark.slow
def test_library_warm_start_converges_in_fewer_iterations_than_a_cold_start():
    K = 41
    trajs = [Trajectory.from_solution(solve_one(x0, 0.2, K=K).solution) for x0 in _box_sample(40, seed=11)]
    lib = SolutionLibrary(trajs, eps=0.2)
    cold, warm = [], []
    for x0 in _box_sample(10, seed=12):
        cold.append(solve_one(x0, 0.2, K=K, retry=False).iterations)
        r = solve_one(x0, 0.2, K=K, library=lib, starts="single")
        assert r.success and r.rung == "neighbour"
        warm.append(r.iterations)
    assert np.median(warm) < np.median(cold)


# --- the retry ladder ----------------------------------------------------------
def test_retry_ladder_recovers_when_the_first_guess_fails():
    K = 21
    nan_guess = Guess(tf=2.0, x=np.full((K, 6), np.nan), u=np.full((K, 2), 0.5))
    r = solve_one(X0, 0.2, K=K, guess=nan_guess)
    assert r.success and r.rung != "given"
    assert r.attempts[0].rung == "given" and not r.attempts[0].solver_ok


def test_continuation_in_eps_solves_the_time_optimal_problem_from_a_smoother_one():
    from expert.retry import _continuation_eps

    assert _continuation_eps(0.0) == pytest.approx([0.8, 0.4, 0.0])
    r = solve_one(X0, 0.0, K=41, rungs=["eps_continuation"])
    assert r.success and r.rung == "eps_continuation" and len(r.attempts) == 1
    direct = solve_one(X0, 0.0, K=41)
    assert r.tf == pytest.approx(direct.tf, rel=1e-4)


def test_warm_start_from_a_solved_neighbour_is_a_rung_of_the_ladder():
    K = 41
    lib = SolutionLibrary(
        [Trajectory.from_solution(solve_one(x0, 0.2, K=K).solution) for x0 in _box_sample(5, seed=21)], eps=0.2
    )
    r = solve_one(X0, 0.2, K=K, library=lib, rungs=["neighbour_2"])
    assert r.success and r.rung == "neighbour_2"
    with pytest.raises(ValueError, match="unknown rung"):
        solve_one(X0, 0.2, K=K, rungs=["magic"])


# --- bad input ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "x0, match",
    [
        ([np.nan, 0, 0, 0, 0, 0], "finite"),
        ([0, 0, 0, np.inf, 0, 0], "finite"),
        ([1, 2, 3], "6 entries"),
    ],
)
def test_bad_initial_state_is_a_clear_error(x0, match):
    with pytest.raises(ValueError, match=match):
        solve_one(x0, 0.2, K=21)


def test_out_of_box_initial_state_is_a_clear_error_when_a_box_is_given():
    with pytest.raises(ValueError, match=r"outside the box: x=11"):
        solve_one([11.0, 0, 0, 0, 0, 0], 0.2, K=21, box=PAPER_INITIAL_BOX)


@pytest.mark.parametrize("eps", [-0.1, 1.5, math.nan, "a"])
def test_eps_outside_unit_interval_is_a_clear_error(eps):
    with pytest.raises(ValueError, match="eps"):
        solve_one(X0, eps, K=21)


@pytest.mark.parametrize("bounds", [(3.0, 1.0), (0.0, 5.0), (1.0, math.inf)])
def test_inconsistent_time_bounds_are_a_clear_error(bounds):
    with pytest.raises(ValueError, match="tf_bounds"):
        solve_one(X0, 0.2, K=21, tf_bounds=bounds)


def test_impossible_time_bounds_are_a_recorded_failure_not_a_crash():
    """6 m away, at most 0.5 s: consistent bounds, impossible problem."""
    r = solve_one(X0, 0.2, K=21, tf_bounds=(0.1, 0.5))
    assert not r.success and r.cause.startswith("solver:")
    assert r.x.shape == (0, 6) and math.isnan(r.tf)
    assert len(r.attempts) >= 4  # the whole ladder was tried


def test_default_time_bounds_cover_the_paper_box():
    lo, hi = DEFAULT_TF_BOUNDS
    r = solve_one([10.0, 10.0, 5.0, 5.0, np.pi / 3, 0.01], 0.2, K=41)  # a far corner
    assert r.success and lo < r.tf < hi


def test_solve_one_refuses_fewer_than_three_nodes():
    from expert.quadrotor_ocp import solve_one

    with pytest.raises(ValueError, match="K .* >= 3"):
        solve_one([1.0, 0, 0, 0, 0, 0], eps=0.2, K=2)
