"""One executor for every parallel job: in this process, a local process pool and Ray give the same results.

The pool and Ray are the real ones (Ray: a local instance of two CPUs, started once for this
module); the jobs are the ported ones on tiny budgets. The task functions live at module level
so that spawned workers import them; Ray's workers find this module through ``PYTHONPATH``.
"""

from __future__ import annotations

import functools
import importlib
import os
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from evaluate import suites as S
from evaluate.expert_cache import ExpertTable, lookup
from evaluate.registry import make_factories
from expert.executor import Executor
from quad2d_env.config import Quad2DConfig

HERE = Path(__file__).resolve().parent


# --- tasks (module level: a spawned worker or a Ray worker imports them) ----------------------------
def _square(x: int) -> int:
    return x * x


def _square_after(x: int, seconds: float) -> int:
    time.sleep(seconds)
    return x * x


def _total(values: list[int], extra: int) -> int:
    return sum(values) + extra


def _fail_on(i: int, bad: int) -> int:
    if i == bad:
        raise ValueError(f"task input {i} is bad")
    return i


_STARTS: Counter = Counter()
"""Per process: how often the initializer ran, by label."""


def _record_start(label: str) -> None:
    _STARTS[label] += 1


def _starts_seen(label: str, seconds: float) -> tuple[int, int]:
    time.sleep(seconds)  # long enough that every worker gets tasks
    return os.getpid(), _STARTS[label]


_SCALE: dict[str, float] = {}
"""Per process: the state a table's ``prepare`` builds (here) and ``install`` puts (in a worker)."""


def _prepare_scale(value: float) -> float:
    _SCALE["v"] = value
    return value


def _install_scale(value: float) -> None:
    _SCALE["v"] = value


def _scaled_rows(items: list[float]) -> list[dict]:
    return [{"y": float(x) * _SCALE["v"]} for x in items]


def _scale_table(value: float) -> ExpertTable:
    return ExpertTable(
        kind="scaled",
        columns=("y",),
        solve=_scaled_rows,
        numbers=("y",),
        prepare=functools.partial(_prepare_scale, value),
        install=_install_scale,
    )


# --- fixtures -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_instance():
    """A local Ray of two CPUs whose workers can import this module; shut down after the module."""
    ray = pytest.importorskip("ray")
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(HERE), old or ""])
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        yield ray
    finally:
        ray.shutdown()
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


@pytest.fixture(scope="module")
def tiny_library(tmp_path_factory) -> Path:
    """A warm-start library of one cold solve (K=21), as a file."""
    from expert.quadrotor_ocp import solve_one
    from expert.warmstart import SolutionLibrary, Trajectory

    r = solve_one(S.box_starts(Quad2DConfig(), 1, 7)[0], 0.5, 21, starts="cold")
    assert r.success and r.solution is not None
    path = tmp_path_factory.mktemp("library") / "library.npz"
    SolutionLibrary([Trajectory.from_solution(r.solution)], 0.5).save(path)
    return path


def _in_order(ex: Executor, fn, args) -> list:
    return [value for _, value in sorted(ex.map_indexed(fn, args))]


# --- the executor ---------------------------------------------------------------------------------
def test_a_local_pool_gives_the_in_process_results_for_the_same_tasks():
    args = [(i,) for i in range(7)]
    with Executor() as here, Executor("local", 2) as pool:
        assert _in_order(pool, _square, args) == _in_order(here, _square, args) == [i * i for i in range(7)]


def test_a_pool_yields_each_result_as_it_completes_with_its_tasks_index():
    with Executor("local", 2) as pool:
        got = list(pool.map_indexed(_square_after, [(1, 3.0), (2, 0.0), (3, 0.0)]))
    assert got[-1] == (0, 1)  # the slow first task finishes last
    assert sorted(got) == [(0, 1), (1, 4), (2, 9)]


def test_map_returns_the_results_in_task_order_and_reports_each_as_it_completes():
    seen: list[int] = []
    with Executor("local", 2) as pool:
        results = pool.map(_square_after, [(1, 3.0), (2, 0.0), (3, 0.0)], seen.append)
    assert results == [1, 4, 9]
    assert sorted(seen) == [1, 4, 9] and seen[-1] == 1


def test_the_initializer_runs_once_in_each_pool_worker_before_its_tasks():
    with Executor("local", 2, initializer=_record_start, initargs=("pool",)) as pool:
        seen = list(pool.map_unordered(_starts_seen, [("pool", 0.2)] * 6))
    assert all(count == 1 for _, count in seen)
    assert os.getpid() not in {pid for pid, _ in seen}


def test_in_process_the_initializer_runs_here_once_before_the_first_task():
    before = _STARTS["here"]
    with Executor(initializer=_record_start, initargs=("here",)) as here:
        seen = list(here.map_unordered(_starts_seen, [("here", 0.0)] * 3))
        seen += list(here.map_unordered(_starts_seen, [("here", 0.0)]))
    assert seen == [(os.getpid(), before + 1)] * 4


def test_an_exception_in_a_pool_task_reaches_the_caller_naming_the_task():
    with Executor("local", 2) as pool, pytest.raises(ValueError, match="task input 3 is bad") as caught:
        list(pool.map_unordered(_fail_on, [(i, 3) for i in range(5)]))
    assert any("task 3" in note and "_fail_on" in note for note in caught.value.__notes__)


def test_an_exception_in_an_in_process_task_reaches_the_caller_naming_the_task():
    with Executor() as here, pytest.raises(ValueError, match="task input 1 is bad") as caught:
        list(here.map_unordered(_fail_on, [(i, 1) for i in range(3)]))
    assert any("task 1" in note and "_fail_on" in note for note in caught.value.__notes__)


def test_an_unknown_backend_or_no_workers_is_refused():
    with pytest.raises(ValueError, match="backend"):
        Executor("dask")
    with pytest.raises(ValueError, match="workers"):
        Executor("local", 0)


# --- the ported jobs, in two processes --------------------------------------------------------------
def test_a_tables_prepared_state_reaches_spawned_workers_through_install():
    items = [1.0, 2.0, 3.0, 4.0, 5.0]
    keys = [f"k{i}" for i in range(len(items))]
    table = lookup(_scale_table(3.0), items, keys, cache=None, workers=2)
    assert table["y"].tolist() == [3.0, 6.0, 9.0, 12.0, 15.0]


def test_suite_cells_give_the_same_table_in_one_and_two_processes():
    factories = make_factories(["cascaded-PD", "DiffG&C"])  # closures: the pool's forked workers inherit them
    plan = S.paper_box_plan(factories, n=3, seed=1)
    pd.testing.assert_frame_equal(plan.run(factories, 1), plan.run(factories, 2))


def test_relabelled_states_are_the_same_in_one_and_two_processes(tiny_library):
    from expert.dataset import DatasetSpec
    from expert.relabel import solve_states

    spec = DatasetSpec(n=1, eps=0.5, seed=0, K=21, shard_size=1, library_size=0)
    states = S.box_starts(Quad2DConfig(), 4, 3)
    one = solve_states(states, spec, tiny_library, workers=1, progress=False)
    two = solve_states(states, spec, tiny_library, workers=2, progress=False)
    pd.testing.assert_frame_equal(one, two)
    assert one["solved"].all()


def _course_data(out: Path, **where) -> tuple[pd.DataFrame, dict]:
    """DAgger's kind of course data (two starts from a table, which each worker gets from the driver)."""
    from expert.course_data import CourseDataSpec, make_course_data
    from quad2d_env.courses import random_course
    from quad2d_env.dynamics import STATE_NAMES

    states = [np.r_[random_course(30_000).gates[0] + [0.5, -0.5], 1.0, 0.5, 0.1, 0.0], random_course(30_001).start]
    table = pd.DataFrame({"seed": [30_000, 30_001], "gate": [1, 0], **dict(zip(STATE_NAMES, np.transpose(states)))})
    path = out.parent / f"{out.name}-starts.parquet"
    table.to_parquet(path)
    spec = CourseDataSpec(courses=2, eps=0.2, K=21, chunk=1, starts=str(path))
    manifest = make_course_data(spec, out, progress=False, **where)
    frames = [pd.read_parquet(p) for p in sorted((out / "chunks").glob("*.parquet"))]
    return pd.concat(frames, ignore_index=True), manifest["counts"]


def test_course_data_written_by_two_processes_equals_the_in_process_data(tmp_path):
    one, counts_one = _course_data(tmp_path / "one", workers=1)
    two, counts_two = _course_data(tmp_path / "two", workers=2)
    pd.testing.assert_frame_equal(one, two)
    assert counts_one == counts_two and counts_one["solved"] == 2


# --- Ray ------------------------------------------------------------------------------------------
def test_ray_gives_the_in_process_results_for_the_same_tasks(ray_instance):
    args = [(i,) for i in range(7)]
    with Executor() as here, Executor("ray", 2) as remote:
        assert _in_order(remote, _square, args) == _in_order(here, _square, args)


def test_a_put_object_reaches_each_ray_task_as_its_value(ray_instance):
    with Executor("ray", 2) as remote:
        shared = remote.put([1, 2, 3])
        assert sorted(remote.map_unordered(_total, [(shared, 0), (shared, 10)])) == [6, 16]


def test_the_initializer_runs_once_in_each_ray_worker_process(ray_instance):
    with Executor("ray", 2, initializer=_record_start, initargs=("ray",)) as remote:
        seen = list(remote.map_unordered(_starts_seen, [("ray", 0.2)] * 6))
    assert all(count == 1 for _, count in seen)


def test_an_exception_in_a_ray_task_reaches_the_caller_naming_the_task(ray_instance):
    with Executor("ray", 2) as remote, pytest.raises(ValueError, match="task input 2 is bad") as caught:
        list(remote.map_unordered(_fail_on, [(i, 2) for i in range(4)]))
    assert any("task 2" in note and "_fail_on" in note for note in caught.value.__notes__)


def test_a_tables_prepared_state_reaches_ray_workers_through_install(ray_instance):
    items = [1.0, 2.0, 3.0]
    table = lookup(_scale_table(5.0), items, ["a", "b", "c"], cache=None, workers=2, backend="ray")
    assert table["y"].tolist() == [5.0, 10.0, 15.0]


def test_suite_cells_on_ray_give_the_in_process_table(ray_instance):
    factories = make_factories(["cascaded-PD", "DiffG&C"])  # closures: Ray sends them by cloudpickle
    plan = S.paper_box_plan(factories, n=3, seed=1)
    pd.testing.assert_frame_equal(plan.run(factories, 1), plan.run(factories, 2, backend="ray"))


def test_the_course_optimum_on_ray_equals_the_in_process_one(ray_instance):
    from evaluate.course_suite import course_optimum, suite_courses

    courses = suite_courses(2, 5, named=False)
    here = course_optimum(courses, 0.2, 21, cache=None, shipped=False)
    remote = course_optimum(courses, 0.2, 21, cache=None, shipped=False, workers=2, backend="ray")
    pd.testing.assert_frame_equal(here, remote)


def test_relabelled_states_on_ray_equal_the_in_process_ones(ray_instance, tiny_library):
    from expert.dataset import DatasetSpec
    from expert.relabel import solve_states

    spec = DatasetSpec(n=1, eps=0.5, seed=0, K=21, shard_size=1, library_size=0)
    states = S.box_starts(Quad2DConfig(), 4, 3)
    here = solve_states(states, spec, tiny_library, workers=1, progress=False)
    remote = solve_states(states, spec, tiny_library, workers=2, progress=False, backend="ray")
    pd.testing.assert_frame_equal(here, remote)


def test_course_data_written_on_ray_equals_the_in_process_data(ray_instance, tmp_path):
    here, _ = _course_data(tmp_path / "here", workers=1)
    remote, _ = _course_data(tmp_path / "ray", workers=2, backend="ray")
    pd.testing.assert_frame_equal(here, remote)


@pytest.mark.parametrize(
    "command", ["evaluate.references", "evaluate.course_suite", "evaluate.leaderboard", "expert.course_data"]
)
def test_each_ported_command_offers_the_ray_backend(command, capsys):
    with pytest.raises(SystemExit):
        importlib.import_module(command).main(["--help"])
    usage = capsys.readouterr().out
    assert "--backend {local,ray}" in usage and "--ray-address" in usage
