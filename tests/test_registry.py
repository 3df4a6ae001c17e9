"""evaluate.registry: one registry of controllers, keyed by task."""

import pytest

from evaluate.registry import TASKS, available_policies, course_factories, make_factories
from quad2d_env.config import Quad2DConfig


def test_each_task_has_its_controllers_and_the_old_names_are_the_same_registry():
    target, course = (available_policies(task=t) for t in TASKS)
    assert TASKS == ("target", "course")
    assert set(available_policies()) == set(target)  # the target task is the default
    assert {"DiffG&C", "cascaded-PD", "expert(eps=0.2)"} <= set(target)
    assert "DiffG&C" in course and "cascaded-PD" not in course
    assert set(course_factories()) == set(course)
    assert set(make_factories(None, task="course")) == set(course)


def test_course_controllers_take_the_env_s_info():
    policy = make_factories(["DiffG&C"], task="course")["DiffG&C"](Quad2DConfig())
    assert policy.reads_info and type(policy).__name__ == "DiffGCCourse"
    assert type(make_factories(["DiffG&C"])["DiffG&C"](Quad2DConfig())).__name__ == "DiffGC"


def test_unknown_task_or_name_is_refused():
    with pytest.raises(ValueError, match="task"):
        available_policies(task="hover")
    with pytest.raises(ValueError, match="unknown policies"):
        make_factories(["cascaded-PD"], task="course")
