"""The course suite's expert optimum: shipped as package data, spot-checked, solved and cached where it is not."""

from importlib import resources

import numpy as np
import pandas as pd
import pytest

import evaluate.course_suite as cs
from quad2d_env.config import Quad2DConfig
from quad2d_env.courses import NAMED_COURSES, random_course

NUMBERS = ["optimal_time", "optimal_total", "stop_to_stop_time"]


def _shipped() -> pd.DataFrame:
    entry = resources.files("evaluate").joinpath("reference_times", cs.SHIPPED_OPTIMUM)
    with entry.open("r") as fh:
        return pd.read_csv(fh, dtype={"key": str})


def test_the_shipped_optimum_holds_the_named_and_200_random_courses_keyed_as_the_cache():
    table = _shipped()
    courses = cs.suite_courses(cs.SHIPPED_N, 0)
    assert list(table.course) == [c.name for c in courses]
    assert list(table.key) == [f"{cs._course_key(c, 0.2, 81, Quad2DConfig()):x}" for c in courses]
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

    monkeypatch.setattr(cs, "_checked", {cs.SHIPPED_OPTIMUM: True})  # spot checks done (they solve; tested below)
    monkeypatch.setattr(cs, "_solve_all", refuse)
    courses = [NAMED_COURSES["slalom"], random_course(17)]
    table = cs.course_optimum(courses, 0.2, 81, cache=tmp_path)
    shipped = _shipped().set_index("course").loc[["slalom", "random-17"]]
    np.testing.assert_array_equal(table[NUMBERS].to_numpy(float), shipped[NUMBERS].to_numpy(float))
    assert len(list((tmp_path / "course_optimum").glob("*.csv"))) == 2  # and cached, as a solve would be


def test_a_course_not_in_the_shipped_optimum_is_solved_and_cached(tmp_path, monkeypatch):
    course = random_course(cs.SHIPPED_N + 7)  # seeds 0-199 are shipped
    table = cs.course_optimum([course], 0.2, 81, cache=tmp_path)
    files = list((tmp_path / "course_optimum").glob(f"{course.name}_eps0.2_K81_*.csv"))
    assert len(files) == 1 and table.solved.all()
    assert pd.read_csv(files[0])["optimal_time"].iloc[0] == table["optimal_time"].iloc[0]

    def refuse(*args, **kwargs):
        raise AssertionError("solved a cached course again")

    monkeypatch.setattr(cs, "_solve_all", refuse)
    again = cs.course_optimum([course], 0.2, 81, cache=tmp_path)
    np.testing.assert_array_equal(again[NUMBERS].to_numpy(float), table[NUMBERS].to_numpy(float))


def test_a_shipped_optimum_that_differs_from_the_expert_is_not_used(tmp_path, monkeypatch):
    course = NAMED_COURSES["climb_dive"]
    wrong = _shipped().set_index("key")
    wrong["optimal_time"] += 0.5
    monkeypatch.setattr(cs, "_shipped_tables", lambda: {"course_optimum_wrong.csv": wrong})
    monkeypatch.setattr(cs, "_checked", {})
    with pytest.warns(UserWarning, match="does not match the expert"):
        table = cs.course_optimum([course], 0.2, 81, cache=None)
    assert cs._checked["course_optimum_wrong.csv"] is False
    fresh = cs._solve_row(course, 0.2, 81, Quad2DConfig())
    assert table["optimal_time"].iloc[0] == pytest.approx(fresh["optimal_time"], rel=1e-9)
