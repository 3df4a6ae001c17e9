"""Multi-start (issue 31): the expert keeps the cheapest verified solution over several starts.

Real IPOPT throughout; a small library (K = 41) keeps each claim to a few seconds.
"""

from pathlib import Path

import numpy as np
import pytest

from expert.multistart import (
    DEFAULT_STARTS,
    START_NAMES,
    mirror_solution,
    mirror_state,
    parse_starts,
)
from expert.quadrotor_ocp import Tolerance, get_ocp, solve_one, verify
from expert.transcription import Guess
from expert.warmstart import SolutionLibrary, Trajectory
from quad2d_env import PAPER_INITIAL_BOX

K = 41
REFERENCE = Path(__file__).parent / "reference" / "multistart_library.npz"


def _box_sample(n, seed):
    box = np.asarray(PAPER_INITIAL_BOX)
    return np.random.default_rng(seed).uniform(box[:, 0], box[:, 1], size=(n, 6))


@pytest.fixture(scope="module")
def library():
    """Twelve solved box starts, as a dataset's library holds them (K = 41)."""
    return SolutionLibrary(
        [Trajectory.from_solution(solve_one(x0, 0.2, K).solution) for x0 in _box_sample(12, seed=31)], eps=0.2
    )


# --- the issue's reproductions -------------------------------------------------------------
# tests/reference/multistart_library.npz holds, for each start, the worse local optimum the
# issue's library led the single start to (recorded by tests/reference/record_multistart_library.py).
REPRODUCTIONS = [
    ([1.101, 6.292, 2.055, 3.032, -0.008, 0.008], 3.012),
    ([4.988, 9.144, 3.181, 4.411, 0.286, 0.005], 3.431),
]


@pytest.fixture(scope="module")
def issue_library():
    return SolutionLibrary.load(REFERENCE)


@pytest.mark.parametrize("x0, tf", REPRODUCTIONS, ids=["first", "second"])
def test_the_recorded_library_leads_the_single_start_to_a_slower_optimum(issue_library, x0, tf):
    r = solve_one(x0, 0.2, library=issue_library, starts="single")
    assert r.success and r.start == "nearest"
    assert r.tf > tf + 0.3


@pytest.mark.parametrize("x0, tf", REPRODUCTIONS, ids=["first", "second"])
def test_the_default_starts_find_the_faster_optimum_of_the_issues_reproductions(issue_library, x0, tf):
    r = solve_one(x0, 0.2, library=issue_library)
    assert r.success and r.start != "nearest"
    assert r.tf == pytest.approx(tf, abs=0.005)


# --- the mirror ----------------------------------------------------------------------------
def test_the_mirror_of_a_solution_solves_the_mirrored_problem_with_the_same_cost():
    x0 = np.array([6.0, -4.0, -2.0, 3.0, 0.4, 0.0])
    sol = solve_one(x0, 0.2, K).solution
    image = mirror_solution(sol)
    np.testing.assert_allclose(image.x[0], mirror_state(x0))
    assert verify(image).ok
    # IPOPT started on the image, primal and dual, stays on it as on the solution itself
    ocp = get_ocp(K=K)
    itself = ocp.solve(x0, 0.2, guess=Guess(tf=sol.tf, x=sol.x, u=sol.u, lam_g=sol.lam_g, lam_x=sol.lam_x))
    warm = Guess(tf=image.tf, x=image.x, u=image.u, lam_g=image.lam_g, lam_x=image.lam_x)
    again = ocp.solve(mirror_state(x0), 0.2, guess=warm)
    assert again.success and again.iterations == itself.iterations
    assert again.cost == pytest.approx(sol.cost, rel=1e-6)
    np.testing.assert_allclose(again.x, image.x, atol=1e-4)  # IPOPT's tolerance moves flat directions
    np.testing.assert_allclose(again.x, mirror_state(itself.x), atol=1e-8)  # ... by the same, mirrored


# --- choosing among starts -----------------------------------------------------------------
def test_multi_start_never_returns_a_higher_cost_than_its_single_start(library):
    for x0 in _box_sample(6, seed=32):
        single = solve_one(x0, 0.2, K, library=library, starts="single")
        multi = solve_one(x0, 0.2, K, library=library)
        assert single.success and multi.success
        assert multi.cost <= single.cost * (1 + 1e-9)
        assert multi.starts_tried[0].name == "nearest"


def test_every_start_runs_without_the_early_stop_and_the_cheapest_wins(library):
    x0 = np.array([6.0, -4.0, -2.0, 3.0, 0.4, 0.0])
    r = solve_one(x0, 0.2, K, library=library, agree=None)
    assert [s.name for s in r.starts_tried] == list(DEFAULT_STARTS)
    assert r.starts_tried[0].verified  # the first start is always re-simulated
    costs = [s.cost for s in r.starts_tried if s.verified is not False]
    assert r.cost == pytest.approx(min(costs), rel=1e-6)
    assert r.cost_spread == pytest.approx((max(costs) - min(costs)) / min(costs))


def test_the_early_stop_skips_the_neighbours_once_the_first_three_starts_agree(library):
    x0 = np.array([6.0, -4.0, -2.0, 3.0, 0.4, 0.0])
    r = solve_one(x0, 0.2, K, library=library)
    assert [s.name for s in r.starts_tried] == ["nearest", "mirror", "cold"]
    assert r.cost_spread <= 1e-4


def test_with_min_starts_two_the_early_stop_may_end_after_the_nearest_and_the_mirror(library):
    x0 = np.array([6.0, -4.0, -2.0, 3.0, 0.4, 0.0])
    r = solve_one(x0, 0.2, K, library=library, min_starts=2)
    assert [s.name for s in r.starts_tried] == ["nearest", "mirror"] and r.cost_spread <= 1e-4
    with pytest.raises(ValueError, match="min_starts"):
        solve_one(x0, 0.2, K, library=library, min_starts=0)


def test_a_start_whose_solve_fails_is_recorded_and_not_used():
    bad = Guess(tf=2.0, x=np.full((K, 6), np.nan), u=np.full((K, 2), 0.5))
    r = solve_one([6.0, -4.0, -2.0, 3.0, 0.4, 0.0], 0.2, K, guess=bad, starts=("given", "cold"))
    given, cold = r.starts_tried
    assert given.name == "given" and given.verified is False and np.isnan(given.cost) and given.cause
    assert r.success and r.start == "cold" and cold.verified
    assert r.attempts[0].start == "given" and not r.attempts[0].solver_ok


def test_starts_that_miss_the_target_on_re_simulation_are_never_used(library):
    r = solve_one([6.0, -4.0, -2.0, 3.0, 0.4, 0.0], 0.2, K, library=library, tolerance=Tolerance(position=1e-9))
    assert not r.success and r.solution is None and r.start == ""
    assert r.cause.startswith("verification")
    assert all(s.verified is False for s in r.starts_tried)


def test_the_same_start_and_library_give_the_same_result(library):
    x0 = _box_sample(1, seed=33)[0]
    a = solve_one(x0, 0.2, K, library=library, agree=None)
    b = solve_one(x0, 0.2, K, library=library, agree=None)
    assert a.start == b.start and a.cost == b.cost and a.cost_spread == b.cost_spread
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert [s.cost for s in a.starts_tried] == [s.cost for s in b.starts_tried]


def test_without_a_library_the_cold_and_the_straight_line_starts_apply():
    r = solve_one([6.0, -4.0, -2.0, 3.0, 0.4, 0.0], 0.2, K)
    assert [s.name for s in r.starts_tried] == ["cold", "straight"] and r.start == "cold"
    assert r.cost_spread <= 1e-4


def test_a_guess_alone_is_tried_by_default_then_the_ladder():
    x0 = np.array([6.0, -4.0, -2.0, 3.0, 0.4, 0.0])
    first = solve_one(x0, 0.2, K)
    r = solve_one(x0, 0.2, K, guess=Guess(tf=first.tf, x=first.x, u=first.u))
    assert [s.name for s in r.starts_tried] == ["given"] and r.start == "given"


# --- naming starts -------------------------------------------------------------------------
def test_starts_are_named_by_a_preset_a_comma_list_or_a_sequence():
    assert parse_starts("default") == DEFAULT_STARTS
    assert parse_starts("single") == ("nearest",)
    assert parse_starts("mirror, cold") == ("mirror", "cold")
    assert parse_starts(["given", "nearest"]) == ("given", "nearest")


@pytest.mark.parametrize("bad", ["magic", "nearest,nearest", "", ["cold", 3]])
def test_unknown_or_repeated_starts_are_a_clear_error(bad):
    with pytest.raises(ValueError, match="starts"):
        parse_starts(bad)
    with pytest.raises(ValueError, match="starts"):
        solve_one([6.0, -4.0, -2.0, 3.0, 0.4, 0.0], 0.2, K, starts=bad)


def test_every_start_name_is_documented_in_the_module():
    import expert.multistart as ms

    assert all(f"``{name}``" in ms.__doc__ for name in START_NAMES)


# --- the cold start's guesses, many at once ---------------------------------------------------
def test_batched_pd_flights_of_eight_drones_are_the_same_alone_or_inside_a_larger_batch():
    from expert.pd_rollouts import pd_rollouts, prefetch_pd_rollouts

    ocp = get_ocp(K=K)
    states = _box_sample(24, seed=34)
    alone, among = pd_rollouts(ocp, states[8:16]), pd_rollouts(ocp, states)[8:16]
    for a, b in zip(alone, among):
        assert a.tf == b.tf and np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    one = ocp.pd_rollout(states[9])  # one drone at a time: the same flight to the last digits
    assert one.tf == alone[1].tf and np.allclose(one.x, alone[1].x, rtol=0, atol=1e-9)
    prefetch_pd_rollouts(ocp, states[8:16])
    assert ocp.pd_rollout(states[9]) is not None and len(ocp.rollouts) == 7  # each used once
    ocp.rollouts.clear()
