"""The expert's caches and shipped tables give each problem its own answer, never another's.

A change of physics, of the order of a start's numbers, of the starts' order or of a course
gives a fresh solve or the right stored row; a file that a kill, a writer or a hand has
altered is named and solved again.
"""

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import evaluate.course_suite as cs
from evaluate import expert_cache, references
from evaluate.references import BOX_TABLE_PREFIX, expert_tf, start_keys
from evaluate.suites import box_starts
from expert.quadrotor_ocp import solve_one, solver_inputs
from quad2d_env.config import Quad2DConfig, make_config
from quad2d_env.courses import NAMED_COURSES, Course, random_course

CONFIG = Quad2DConfig()
SHIPPED_BOX = f"{BOX_TABLE_PREFIX}eps0.2_box1000_seed0.csv"


@pytest.fixture
def small_library(monkeypatch):
    """Reference solves warm-started from a 16-problem library (part of every key, so never the shipped rows)."""
    monkeypatch.setattr(references, "REFERENCE_LIBRARY_SIZE", 16)


def _fresh(starts, eps=0.2, config=CONFIG):
    return expert_tf(starts, eps, cache=None, progress=False, config=config, shipped=False)


def test_another_drone_gets_its_own_times_not_the_default_drones(tmp_path, small_library):
    starts = box_starts(CONFIG, 3, 0)
    default = expert_tf(starts, 0.2, cache=tmp_path, progress=False)
    heavy = make_config(mass=0.45, drag=1.5)
    other = expert_tf(starts, 0.2, cache=tmp_path, progress=False, config=heavy)
    np.testing.assert_array_equal(other["tf"], _fresh(starts, config=heavy)["tf"])
    assert not np.allclose(other["tf"], default["tf"])
    assert list(other.source) == ["solved"] * 3


def test_reversed_starts_get_their_own_times_in_reversed_order(tmp_path, small_library):
    starts = box_starts(CONFIG, 3, 41)
    forward = expert_tf(starts, 0.2, cache=tmp_path, progress=False)
    backward = expert_tf(starts[::-1], 0.2, cache=tmp_path, progress=False)
    np.testing.assert_array_equal(backward["tf"].to_numpy(), forward["tf"].to_numpy()[::-1])


def test_a_start_with_two_numbers_swapped_is_another_problem(tmp_path, small_library):
    a = np.array([[-4.0, 5.0, 0, 0, 0, 0]])
    b = np.array([[5.0, -4.0, 0, 0, 0, 0]])
    first = expert_tf(a, 0.2, cache=tmp_path, progress=False)
    second = expert_tf(b, 0.2, cache=tmp_path, progress=False)
    assert second["tf"].iloc[0] == _fresh(b)["tf"].iloc[0] != first["tf"].iloc[0]


def test_a_course_with_two_gates_swapped_gets_its_own_optimum(tmp_path):
    course = NAMED_COURSES["zigzag"]
    gates = course.gates.copy()
    gates[[0, 1]] = gates[[1, 0]]
    swapped = Course("zigzag", gates, course.radius, course.start)
    assert cs.course_keys([course], 0.2, 21, CONFIG) != cs.course_keys([swapped], 0.2, 21, CONFIG)
    table = cs.course_optimum([course, swapped], 0.2, 21, cache=tmp_path)
    fresh = cs.course_optimum([swapped], 0.2, 21, cache=None, shipped=False)
    assert table["optimal_total"].iloc[1] == fresh["optimal_total"].iloc[0] != table["optimal_total"].iloc[0]


def test_the_course_optimum_of_another_drone_is_solved_not_read_from_the_shipped_file():
    course = NAMED_COURSES["slalom"]  # in the shipped optimum
    light = make_config(mass=0.35)
    table = cs.course_optimum([course], 0.2, 81, light, cache=None)
    assert list(table.source) == ["solved"]
    shipped = cs.course_optimum([course], 0.2, 81, CONFIG, cache=None)
    assert shipped.source.iloc[0].startswith(f"shipped {cs.SHIPPED_OPTIMUM}")
    assert table["optimal_time"].iloc[0] != shipped["optimal_time"].iloc[0]


def _copy_shipped(tmp_path, monkeypatch, edit, rehash):
    """A copy of the shipped box table with ``edit`` applied, as the package's shipped folder."""
    frame, _ = expert_cache.read_shipped(SHIPPED_BOX)
    frame = edit(frame.reset_index())
    if rehash:
        expert_cache.write_shipped(tmp_path / SHIPPED_BOX, frame)
    else:
        text = (expert_cache.shipped_dir() / SHIPPED_BOX).read_text()
        head = text.partition("\n")[0]
        (tmp_path / SHIPPED_BOX).write_text(f"{head}\n{frame.to_csv(index=False)}")
    monkeypatch.setattr(expert_cache, "shipped_dir", lambda: tmp_path)


def _halve(frame):
    frame[["tf", "arrival"]] *= 0.5
    return frame


def test_a_shipped_table_edited_by_hand_is_refused_by_its_content_hash(tmp_path, monkeypatch):
    (tmp_path / "shipped").mkdir()
    _copy_shipped(tmp_path / "shipped", monkeypatch, _halve, rehash=False)
    starts = box_starts(CONFIG, 2, 0)
    with pytest.warns(UserWarning, match="does not match its content hash"):
        table = expert_tf(starts, 0.2, cache=None, progress=False)
    np.testing.assert_array_equal(table["tf"], _fresh(starts)["tf"])
    assert list(table.source) == ["solved"] * 2


def test_a_rehashed_table_with_wrong_rows_fails_its_spot_checks(tmp_path, monkeypatch):
    (tmp_path / "shipped").mkdir()
    _copy_shipped(tmp_path / "shipped", monkeypatch, _halve, rehash=True)
    starts = box_starts(CONFIG, 2, 0)
    with pytest.warns(UserWarning, match="does not match the expert"):
        table = expert_tf(starts, 0.2, cache=None, progress=False)
    np.testing.assert_array_equal(table["tf"], _fresh(starts)["tf"])


def test_a_cached_row_from_a_shipped_table_that_changed_since_is_not_kept(tmp_path, monkeypatch):
    (tmp_path / "shipped").mkdir()
    starts = box_starts(CONFIG, 2, 0)
    expert_tf(starts, 0.2, cache=tmp_path / "cache", progress=False)  # cached from the real shipped table

    def bump(frame):
        frame.loc[frame.index[-1], "tf"] += 1.0  # a row not asked for: the rows asked for are the same
        return frame

    _copy_shipped(tmp_path / "shipped", monkeypatch, bump, rehash=True)
    table = expert_tf(starts, 0.2, cache=tmp_path / "cache", progress=False)
    assert all(s.startswith(f"shipped {SHIPPED_BOX} sha256 ") for s in table.source)
    new_digest = expert_cache.read_shipped(SHIPPED_BOX)[1]
    assert all(s.endswith(new_digest) for s in table.source)


@pytest.mark.parametrize(
    "damage",
    [
        lambda text: "",
        lambda text: text[: len(text) // 2],
        lambda text: text.replace('"tf": ', '"tf": 1', 1),
        lambda text: json.dumps({**json.loads(text), "key": "0" * 24}),
    ],
    ids=["empty", "truncated", "edited", "another key"],
)
def test_a_damaged_cache_file_is_named_and_solved_again(tmp_path, small_library, damage):
    starts = box_starts(CONFIG, 1, 77)
    first = expert_tf(starts, 0.2, cache=tmp_path, progress=False)
    (path,) = (tmp_path / "expert_tf").glob("*.json")
    path.write_text(damage(path.read_text()))
    with pytest.warns(UserWarning, match=str(path.name)):
        again = expert_tf(starts, 0.2, cache=tmp_path, progress=False)
    np.testing.assert_array_equal(again["tf"], first["tf"])
    assert json.loads(path.read_text())["row"]["tf"] == first["tf"].iloc[0]  # and written back whole


def test_cache_writes_leave_no_temporary_files(tmp_path, small_library):
    expert_tf(box_starts(CONFIG, 3, 78), 0.2, cache=tmp_path, progress=False)
    assert sorted(p.suffix for p in (tmp_path / "expert_tf").iterdir()) == [".json"] * 3


_PHYSICS = ["mass", "inertia", "arm_length", "thrust_min", "thrust_max", "drag", "gravity"]


@settings(max_examples=60, deadline=None)
@given(
    start=st.lists(st.floats(-10, 10, allow_nan=False), min_size=6, max_size=6),
    field=st.sampled_from(_PHYSICS),
    factor=st.floats(1.001, 1.2),  # thrust_min stays below thrust_max
    eps=st.sampled_from([0.2, 0.5]),
)
def test_any_change_of_physics_order_or_eps_changes_the_key(start, field, factor, eps):
    x0 = np.array(start)
    key = start_keys(x0[None], eps, CONFIG)[0]
    assert start_keys(x0[None], eps, CONFIG)[0] == key  # the same problem, the same key
    params = dataclasses.replace(CONFIG.params, **{field: getattr(CONFIG.params, field) * factor})
    assert start_keys(x0[None], eps, dataclasses.replace(CONFIG, params=params))[0] != key
    assert start_keys(x0[None], 0.7 - eps, CONFIG)[0] != key
    if len(set(start)) > 1:
        assert start_keys(x0[::-1][None], eps, CONFIG)[0] != key
    for arrival in ("arrival_radius", "arrival_speed"):
        assert start_keys(x0[None], eps, dataclasses.replace(CONFIG, **{arrival: 0.05}))[0] != key


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), i=st.integers(0, 3), j=st.integers(0, 3))
def test_any_change_of_a_course_changes_its_key(seed, i, j):
    course = random_course(seed)
    key = cs.course_keys([course], 0.2, 81, CONFIG)[0]
    gates = course.gates.copy()
    n = len(gates)
    a, b = i % n, j % n
    if a != b and not np.array_equal(gates[a], gates[b]):
        gates[[a, b]] = gates[[b, a]]
        try:
            swapped = Course(course.name, gates, course.radius, course.start)
        except ValueError:  # the swap made gates overlap: no course to key
            swapped = None
        if swapped is not None:
            assert cs.course_keys([swapped], 0.2, 81, CONFIG)[0] != key
    moved = Course(course.name, course.gates, course.radius * 0.99, course.start)
    assert cs.course_keys([moved], 0.2, 81, CONFIG)[0] != key
    assert cs.course_keys([course], 0.2, 21, CONFIG)[0] != key
    renamed = Course("another name", course.gates, course.radius, course.start)
    assert cs.course_keys([renamed], 0.2, 81, CONFIG)[0] == key  # a name is no part of the problem


_UNREAD = {
    "delay": 0.036,
    "motor_time_constant": 0.05,
    "throttle_limits": (0.1, 0.9),
    "initial_throttle": 0.3,
    "target": (1.0, 2.0),
    "terminate_on_arrival": False,
    "max_pitch": 3.0,
    "max_episode_time": 7.0,
    "hold_time": 2.0,
    "power_weight": 0.5,
    "failure_penalty": 3.0,
    "shaping": 1.0,
    "observation_bias": (0.1, 0, 0, 0, 0, 0),
    "param_noise": {"mass": 0.1},
}


def test_the_expert_reads_no_config_field_outside_its_key():
    """Every field of the config that the key leaves out leaves the expert's answer as it is."""
    keyed = set(solver_inputs(CONFIG))
    fields = {f.name for f in dataclasses.fields(Quad2DConfig)} - keyed
    assert fields - set(_UNREAD) == {"initial_box"} | {
        f for f in fields if f.startswith("shaping_")
    }  # the rest: starts and rewards
    x0 = np.array([2.0, -1.0, 0.5, 0.0, 0.1, 0.0])
    base = solve_one(x0, 0.2, config=CONFIG)
    for name, value in _UNREAD.items():
        other = solve_one(x0, 0.2, config=dataclasses.replace(CONFIG, **{name: value}))
        assert other.tf == base.tf and np.array_equal(other.u, base.u), name
