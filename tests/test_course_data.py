"""The course dataset: phases of multi-phase optima as final-velocity training pairs, and DAgger's labels."""

import numpy as np
import pandas as pd
import pytest

from expert.course_data import CourseDataSpec, load_course_splits, make_course_data
from expert.course_ocp import solve_course
from quad2d_env.courses import random_course
from quad2d_env.dynamics import STATE_NAMES
from train.bc import load_splits

SPEC = CourseDataSpec(courses=3, eps=0.2, seed=20_000, plan_radius=0.3, K=21, chunk=2)


@pytest.fixture(scope="module")
def course_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("course_data")
    make_course_data(SPEC, out, progress=False)
    return out


def test_each_phase_ends_at_its_pass_point_with_the_pass_velocity(course_data):
    frame = pd.concat([pd.read_parquet(p) for p in sorted((course_data / "chunks").glob("courses-*.parquet"))])
    course = random_course(SPEC.seed)
    sol = solve_course(course.start, course.gates, SPEC.eps, SPEC.K, gate_radius=SPEC.plan_radius)
    first = frame[frame["course"] == 0]
    assert first["phase"].nunique() == course.num_waypoints
    for p, rows in first.groupby("phase"):
        last = rows[rows["node"] == rows["node"].max()].iloc[0]
        np.testing.assert_allclose([last["x"], last["z"]], 0.0, atol=1e-9)  # relative to the pass point
        np.testing.assert_allclose([last["vx"], last["vz"]], sol.pass_velocities[p], atol=1e-6)
        np.testing.assert_allclose(rows[["vx_f", "vz_f"]].to_numpy(), np.tile(sol.pass_velocities[p], (len(rows), 1)))
    np.testing.assert_allclose(sol.pass_velocities[-1], 0.0, atol=1e-6)  # the last phase stops


def test_splits_are_by_course_and_leave_out_each_phases_pass_node(course_data):
    splits, manifest = load_splits(course_data)
    assert manifest["counts"]["solved"] == 3
    courses = [set(s["course"]) for s in splits.values()]
    assert sum(len(c) for c in courses) == 3 and not set.intersection(*courses[:2])
    every = pd.concat(splits.values())
    assert every.groupby("traj_id")["node"].max().max() == SPEC.K - 2


def test_a_rerun_solves_nothing_again_and_another_spec_is_refused(course_data):
    chunk = course_data / "chunks" / "courses-00000.parquet"
    before = chunk.stat().st_mtime_ns
    make_course_data(SPEC, course_data, progress=False)
    assert chunk.stat().st_mtime_ns == before
    with pytest.raises(ValueError, match="another spec"):
        make_course_data(CourseDataSpec(courses=3, eps=0.5, K=21, chunk=2), course_data, progress=False)


def test_an_unfinished_course_dataset_is_refused_by_name(course_data, tmp_path):
    import shutil

    partial = tmp_path / "partial"
    shutil.copytree(course_data, partial)
    (partial / "chunks" / "courses-00001.parquet").unlink()
    with pytest.raises(ValueError, match="1 of 2 chunks missing"):
        load_course_splits(partial)


def test_starts_solve_the_rest_of_the_course_from_the_visited_state(tmp_path):
    course = random_course(30_000)
    state = np.r_[course.gates[0] + [0.5, -0.5], 1.0, 0.5, 0.1, 0.0]
    starts = pd.DataFrame({"seed": [30_000], "gate": [1], "t": [2.0], **{n: [v] for n, v in zip(STATE_NAMES, state)}})
    path = tmp_path / "starts.parquet"
    starts.to_parquet(path)
    spec = CourseDataSpec(courses=1, eps=0.2, plan_radius=0.3, K=21, starts=str(path))
    make_course_data(spec, tmp_path / "labels", progress=False)
    splits, _ = load_course_splits(tmp_path / "labels")
    rows = pd.concat(splits.values())
    assert rows["phase"].nunique() == course.num_waypoints - 1  # from waypoint 1 on
    first = rows[(rows["phase"] == 0) & (rows["node"] == 0)].iloc[0]
    np.testing.assert_allclose(first[["vx", "vz", "theta", "q"]].to_numpy(float), state[2:], atol=1e-6)
    starts.assign(gate=[2]).to_parquet(path)
    with pytest.raises(ValueError, match="changed since"):
        CourseDataSpec(courses=1, eps=0.2, plan_radius=0.3, K=21, starts=str(path), starts_sha256=spec.starts_sha256)


def test_bad_course_data_settings_are_named():
    with pytest.raises(ValueError, match="plan_radius"):
        CourseDataSpec(courses=3, eps=0.2, plan_radius=0.0)
    with pytest.raises(ValueError, match="eps"):
        CourseDataSpec(courses=3, eps=1.5)


@pytest.mark.slow
def test_course_dagger_labels_states_the_network_visited_and_resumes(tmp_path):
    from evaluate.registry import MODELS
    from policies.gcnet import add_goal_inputs, load_gcnet, save_gcnet
    from train.course_dagger import main

    net = tmp_path / "gate_to_gate"
    save_gcnet(add_goal_inputs(load_gcnet(MODELS / "gcnet_eps0.2"), np.zeros((1, 2))), net)
    args = ["--model", str(net), "--courses", "2", "--states", "3", "--every", "20", "--out", str(tmp_path / "r1")]
    manifest = main(args)
    starts = pd.read_parquet(tmp_path / "r1" / "starts.parquet")
    flights = pd.read_csv(tmp_path / "r1" / "flights.csv")
    assert len(starts) == 3 and set(starts["seed"]) <= {30_000, 30_001} and len(flights) == 2
    assert manifest["counts"]["solved"] + manifest["counts"]["failed"] == 3
    splits, _ = load_splits(tmp_path / "r1")
    assert sum(len(s) for s in splits.values()) > 0
    assert main(args)["counts"] == manifest["counts"]  # a rerun flies and solves nothing new


def test_per_course_draws_take_as_many_states_from_a_long_flight_as_from_a_short_one():
    from train.course_dagger import draw_starts

    visits = pd.DataFrame({"seed": [1] * 100 + [2] * 10, "gate": 0, "t": np.arange(110.0)})
    drawn = draw_starts(visits, 10, seed=0, per_course=True)
    assert drawn["seed"].value_counts().to_dict() == {1: 5, 2: 5}
    assert draw_starts(visits, 10, seed=0, per_course=True).equals(drawn)  # same seed, same draw
    assert len(draw_starts(visits, 500, seed=0)) == 110  # never more than were visited
