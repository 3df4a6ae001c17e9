"""The course suite on a tiny budget: two random courses, both delays, a small expert grid."""

import numpy as np
import pytest

from evaluate.course_suite import course_optimum, course_suite, course_summary, suite_courses
from policies.diffgc_course import DiffGCCourse
from policies.gcnet import GCNetConfig, GCNetPolicy
from policies.waypoint_policy import ClosedFormPassVelocities, WaypointPolicy


def _untrained(cfg):
    import torch

    from policies.gcnet_torch import GCNet

    torch.manual_seed(0)
    net = GCNetPolicy(GCNet(GCNetConfig(hidden=(8,), inputs=8)), "untrained")
    return WaypointPolicy(net, lambda c: ClosedFormPassVelocities(c, cfg.params), dt=cfg.dt)


@pytest.mark.slow
def test_course_suite_tiny_budget(tmp_path):
    policies = {"DiffG&C": lambda cfg: DiffGCCourse(cfg), "untrained": _untrained}
    kwargs = dict(n_random=2, seed=5, K=21, cache=tmp_path, named=False, time_limit=60.0)
    results = course_suite(policies, **kwargs)
    assert len(results) == 2 * 2 * 2  # policies x delays x courses
    assert set(results["delay"]) == {0.0, 0.018} and set(results["course"]) == {"random-5", "random-6"}
    diffgc = results[results.policy == "DiffG&C"]
    assert diffgc["completed"].all() and not diffgc["faster_than_diffgc"].any()
    assert np.all(diffgc["gap"] > 0)  # no faster than the multi-phase optimum
    assert np.all(diffgc["optimal_time"] <= diffgc["stop_to_stop_time"])
    untrained = results[results.policy == "untrained"]
    assert not untrained["completed"].any() and untrained["course_time"].isna().all()
    summary = course_summary(results)
    completion = summary.set_index(["policy", "delay"])["completion"]
    assert completion.to_dict() == {
        ("DiffG&C", 0.0): 100.0,
        ("untrained", 0.0): 0.0,
        ("DiffG&C", 0.018): 100.0,
        ("untrained", 0.018): 0.0,
    }
    # The expert's times were cached, one file per course, and are read back as they were.
    assert len(list((tmp_path / "course_optimum").glob("*.json"))) == 2
    again = course_optimum(suite_courses(2, 5, named=False), 0.2, 21, cache=tmp_path)
    np.testing.assert_array_equal(again["optimal_time"], diffgc["optimal_time"].iloc[:2])


def test_course_suite_refuses_bad_budgets():
    with pytest.raises(ValueError, match="n_random"):
        suite_courses(-1, 0)
    with pytest.raises(ValueError, match="delays"):
        course_suite({"DiffG&C": lambda cfg: DiffGCCourse(cfg)}, n_random=0, delays=(-0.01,))
    with pytest.raises(ValueError, match="at least one"):
        course_suite({}, n_random=0)
