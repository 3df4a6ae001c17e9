"""The expert ends at a specified final velocity (issue 24, requirement 1), and its dataset samples one.

Real IPOPT throughout, small K; the default (at rest) must stay what it was.
"""

import json
import math

import numpy as np
import pytest

from expert.dataset import DatasetSpec, final_velocity, generate, initial_state, load_dataset, load_manifest, main
from expert.quadrotor_ocp import FinalCondition, get_ocp, solve_one, verify
from expert.relabel import solve_states

X0 = np.array([6.0, -4.0, -2.0, 3.0, 0.4, 0.0])
VF = (2.0, -1.0)
SMALL = dict(eps=0.2, seed=3, K=21, shard_size=3, library_size=0, final_speed=(1.0, 2.5))


def _quiet(spec, out):
    return generate(spec, out, workers=1, progress=False, log=lambda m: None)


# --- the OCP ----------------------------------------------------------------
def test_final_velocity_solve_verifies_by_resimulation_and_ends_at_the_requested_velocity():
    r = solve_one(X0, 0.2, 41, final_velocity=VF)
    assert r.success and r.verification.ok, r.cause
    np.testing.assert_allclose(r.x[-1], [0, 0, *VF, 0, 0], atol=1e-9)
    # The open-loop flight lands within the arrival criterion of the requested velocity, not of rest.
    assert r.verification.miss_speed <= 0.1 and r.verification.miss_position <= 0.1
    assert r.final == FinalCondition(VF)


def test_verification_measures_the_speed_miss_from_the_requested_velocity():
    r = solve_one(X0, 0.2, 41, final_velocity=VF)
    at_rest = verify(r.solution)  # the same flight judged against rest misses by |VF|
    assert not at_rest.ok and at_rest.miss_speed == pytest.approx(math.hypot(*VF), abs=0.1)


def test_free_final_attitude_verifies_and_costs_no_more_than_a_level_arrival():
    level = solve_one(X0, 0.2, 41, final_velocity=VF)
    free = solve_one(X0, 0.2, 41, final_velocity=VF, free_attitude=True)
    assert free.success and free.verification.ok, free.cause
    assert abs(free.x[-1, 4]) > 1e-3  # the pitch was really left free
    assert free.cost <= level.cost + 1e-6


def test_velocity_continuation_solves_a_final_velocity_that_every_direct_guess_calls_infeasible():
    """Descending at 4.5 m/s, level: the direct rungs report infeasible; stepping the velocity up from rest works."""
    x0, vf = initial_state(0, 46), final_velocity(0, 46, (0.0, 5.0))
    direct = solve_one(x0, 0.2, 41, final_velocity=vf, rungs=["pd_rollout", "straight_line"])
    stepped = solve_one(x0, 0.2, 41, final_velocity=vf, rungs=["velocity_continuation"])
    assert not direct.success and direct.cause.startswith("solver:")
    assert stepped.success and stepped.verification.ok, stepped.cause


def test_the_velocity_continuation_rung_is_not_on_the_ladder_of_a_problem_at_rest():
    r = solve_one(X0, 0.2, 21, rungs=["velocity_continuation"])
    assert not r.attempts and not r.success


def test_zero_final_velocity_reproduces_todays_solution():
    """Bit-identical to the default call, and to the values the code gave before final velocities existed."""
    default = solve_one(X0, 0.2, 21)
    zero = solve_one(X0, 0.2, 21, final_velocity=(0.0, 0.0))
    assert np.array_equal(default.x, zero.x) and np.array_equal(default.u, zero.u) and default.tf == zero.tf
    # Recorded at commit 5eafd2c (before this change), same K, x0 and eps.
    assert zero.tf == pytest.approx(2.0135374977033336, rel=1e-6)
    assert zero.cost == pytest.approx(1.9092159368904917, rel=1e-6)
    np.testing.assert_allclose(
        zero.x[10],
        [
            2.6668815828949444,
            -1.1758988661677379,
            -4.364876962558954,
            2.360395587333298,
            0.4131725250873782,
            -0.03538830133402199,
        ],
        atol=1e-5,
    )


def test_the_nlp_is_not_rebuilt_for_a_final_velocity():
    ocp = get_ocp(K=21)
    solver = ocp.cold.solver
    solve_one(X0, 0.2, 21, final_velocity=VF, retry=False)
    assert get_ocp(K=21) is ocp and ocp.cold.solver is solver


@pytest.mark.parametrize(
    "vf, match",
    [((1.0,), "two numbers"), ((math.nan, 0.0), "finite"), ("fast", "two numbers"), ((1.0, 2.0, 3.0), "two numbers")],
)
def test_bad_final_velocity_is_a_clear_error(vf, match):
    with pytest.raises(ValueError, match=f"final velocity must be .*{match}"):
        solve_one(X0, 0.2, 21, final_velocity=vf)


# --- the dataset ------------------------------------------------------------
def test_a_dataset_without_final_speed_keeps_todays_spec_and_content_key():
    import hashlib
    import json

    spec = DatasetSpec(n=12, eps=0.2, K=11, shard_size=5, library_size=6)
    d = spec.to_json()
    assert "final_speed" not in d and "free_attitude" not in d
    # Issue 31 keyed every dataset on the expert's version and starts (an older folder is refused);
    # without those keys the spec is the one of commit 5eafd2c.
    for key in ("ocp_version", "starts", "agree", "min_starts"):
        del d[key]
    assert hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16] == "f232f54f4167ae1f"


def test_final_velocities_are_drawn_from_the_stated_speed_range_in_every_direction():
    v = np.array([final_velocity(3, i, (1.0, 2.5)) for i in range(200)])
    speed = np.hypot(v[:, 0], v[:, 1])
    assert speed.min() >= 1.0 and speed.max() <= 2.5
    assert (v[:, 0] > 0).any() and (v[:, 0] < 0).any() and (v[:, 1] > 0).any() and (v[:, 1] < 0).any()
    np.testing.assert_array_equal(v[7], final_velocity(3, 7, (1.0, 2.5)))  # from (seed, id) alone


def test_final_speed_dataset_has_velocity_columns_a_manifest_record_and_ends_at_them(tmp_path):
    """... and starts where the same seed starts without the option (a stream of its own)."""
    spec = DatasetSpec(n=4, **SMALL)
    m = _quiet(spec, tmp_path)
    assert m["complete"] and m["counts"]["trajectories_solved"] == 4
    assert m["spec"]["final_speed"] == [1.0, 2.5] and m["final_state"]["columns"] == ["vx_f", "vz_f"]
    df = load_dataset(tmp_path)
    last = df[df["node"] == spec.K - 1]
    np.testing.assert_allclose(last[["vx", "vz"]].to_numpy(), last[["vx_f", "vz_f"]].to_numpy(), atol=1e-8)
    expected = np.array([final_velocity(spec.seed, i, spec.final_speed) for i in last["traj_id"]])
    np.testing.assert_array_equal(last[["vx_f", "vz_f"]].to_numpy(), expected)
    first = df[df["node"] == 0]
    starts = np.array([initial_state(spec.seed, i, spec.box) for i in first["traj_id"]])
    np.testing.assert_allclose(first[["x", "z", "vx", "vz", "theta", "q"]].to_numpy(), starts, atol=1e-12)


def test_final_speed_dataset_resumes_to_the_same_files(tmp_path):
    spec = DatasetSpec(n=6, **SMALL)
    _quiet(spec, tmp_path / "a")
    shard = tmp_path / "a" / "shards" / "shard-00001.parquet"
    before = shard.read_bytes()
    shard.unlink()  # as if the run had been killed before writing it
    m = _quiet(spec, tmp_path / "a")
    assert m["complete"] and shard.read_bytes() == before


def test_a_dataset_with_another_final_speed_is_refused(tmp_path):
    _quiet(DatasetSpec(n=3, **SMALL), tmp_path)
    for other in (dict(final_speed=(1.0, 3.0)), dict(free_attitude=True), dict(final_speed=None)):
        with pytest.raises(ValueError, match="different dataset"):
            _quiet(DatasetSpec(n=3, **{**SMALL, **other}), tmp_path)


@pytest.mark.parametrize("speed", [["-1"], ["3", "1"], ["1", "2", "3"], ["nan"]])
def test_cli_rejects_a_bad_final_speed(tmp_path, capsys, speed):
    with pytest.raises(SystemExit):
        main(["--n", "2", "--eps", "0.2", "--out", str(tmp_path / "d"), "--final-speed", *speed])
    assert "final_speed" in capsys.readouterr().err and not (tmp_path / "d").exists()


def test_cli_records_final_speed_and_free_attitude_in_the_manifest(tmp_path):
    rc = main(
        [
            "--n",
            "2",
            "--eps",
            "0.2",
            "--K",
            "21",
            "--library-size",
            "0",
            "--workers",
            "1",
            "--no-progress",
            "--out",
            str(tmp_path),
            "--final-speed",
            "2",
            "--free-attitude",
        ]
    )
    spec = load_manifest(tmp_path)["spec"]
    assert rc == 0 and spec["final_speed"] == [0.0, 2.0] and spec["free_attitude"] is True
    assert json.loads((tmp_path / "manifest.json").read_text())["final_state"]["free_attitude"] is True


def test_relabelling_refuses_a_final_velocity_dataset():
    with pytest.raises(ValueError, match="end at rest only"):
        solve_states(np.zeros((1, 6)), DatasetSpec(n=1, **SMALL))
