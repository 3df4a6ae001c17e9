"""The course suite's expert optimum: shipped as package data, spot-checked, solved and cached where it is not."""

import numpy as np
import pandas as pd
import pytest

import evaluate.course_suite as cs
from evaluate import expert_cache
from evaluate.expert_cache import read_shipped, write_shipped
from quad2d_env.config import Quad2DConfig
from quad2d_env.courses import NAMED_COURSES, random_course

NUMBERS = ["optimal_time", "optimal_total", "stop_to_stop_time"]


def _shipped() -> pd.DataFrame:
    shipped = read_shipped(cs.SHIPPED_OPTIMUM)
    assert shipped is not None, "the shipped optimum is missing or fails its content hash"
    return shipped[0].reset_index()


def test_the_shipped_optimum_holds_the_named_and_200_random_courses_keyed_as_the_cache():
    table = _shipped()
    courses = cs.suite_courses(cs.SHIPPED_N, 0)
    assert list(table.course) == [c.name for c in courses]
    assert list(table.key) == cs.course_keys(courses, 0.2, 81, Quad2DConfig())
    assert (table.eps == 0.2).all() and (table.K == 81).all() and table.solved.all()


def test_the_shipped_optimum_equals_a_fresh_solve_of_a_course_in_it():
    course = NAMED_COURSES["climb_dive"]
    row = _shipped().set_index("course").loc[course.name]
    fresh = cs._solve_row(course, 0.2, 81, Quad2DConfig())
    assert fresh["solved"] and row.solved
    np.testing.assert_allclose([fresh[c] for c in NUMBERS], row[NUMBERS].to_numpy(float), rtol=1e-7, atol=1e-7)


def test_a_course_in_the_shipped_optimum_is_read_not_solved(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("solved a course the shipped optimum holds")

    digest = read_shipped(cs.SHIPPED_OPTIMUM)[1]
    monkeypatch.setitem(expert_cache._checked, (cs.SHIPPED_OPTIMUM, digest), True)  # spot checks (they solve) done
    monkeypatch.setattr(expert_cache, "_solve_all", refuse)
    courses = [NAMED_COURSES["slalom"], random_course(17)]
    table = cs.course_optimum(courses, 0.2, 81, cache=tmp_path)
    shipped = _shipped().set_index("course").loc[["slalom", "random-17"]]
    np.testing.assert_array_equal(table[NUMBERS].to_numpy(float), shipped[NUMBERS].to_numpy(float))
    assert len(list((tmp_path / "course_optimum").glob("*.json"))) == 2  # and cached, as a solve would be


def test_a_course_not_in_the_shipped_optimum_is_solved_and_cached(tmp_path, monkeypatch):
    course = random_course(cs.SHIPPED_N + 7)  # seeds 0-199 are shipped
    table = cs.course_optimum([course], 0.2, 81, cache=tmp_path)
    files = list((tmp_path / "course_optimum").glob("*.json"))
    assert [f.stem for f in files] == cs.course_keys([course], 0.2, 81, Quad2DConfig()) and table.solved.all()
    assert list(table.source) == ["solved"]

    def refuse(*args, **kwargs):
        raise AssertionError("solved a cached course again")

    monkeypatch.setattr(expert_cache, "_solve_all", refuse)
    again = cs.course_optimum([course], 0.2, 81, cache=tmp_path)
    np.testing.assert_array_equal(again[NUMBERS].to_numpy(float), table[NUMBERS].to_numpy(float))


def test_a_shipped_optimum_that_differs_from_the_expert_is_not_used(tmp_path, monkeypatch):
    course = NAMED_COURSES["climb_dive"]
    wrong = _shipped()
    wrong["optimal_time"] += 0.5
    write_shipped(tmp_path / cs.SHIPPED_OPTIMUM, wrong)  # a consistent content hash: only the spot checks can tell
    monkeypatch.setattr(expert_cache, "shipped_dir", lambda: tmp_path)
    with pytest.warns(UserWarning, match="does not match the expert"):
        table = cs.course_optimum([course], 0.2, 81, cache=None)
    fresh = cs._solve_row(course, 0.2, 81, Quad2DConfig())
    assert table["optimal_time"].iloc[0] == pytest.approx(fresh["optimal_time"], rel=1e-9)
    assert list(table.source) == ["solved"]
