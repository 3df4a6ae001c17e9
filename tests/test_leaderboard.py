"""The leaderboard command runs end to end on a tiny suite and ranks what it measured."""

import numpy as np
import pandas as pd
import pytest
import torch

from evaluate import suites
from evaluate.leaderboard import main, rank
from evaluate.registry import make_factories, shipped_gcnet
from policies.gcnet import GCNet, GCNetConfig, save_gcnet
from quad2d_env import Quad2DConfig


@pytest.mark.slow
def test_leaderboard_command_runs_on_a_tiny_suite(tmp_path):
    table = main(
        [
            "--no-expert",
            "--box-n",
            "6",
            "--delay-n",
            "3",
            "--robust-n",
            "2",
            "--grid",
            "2",
            "2",
            "--policies",
            "DiffG&C",
            "cascaded-PD",
            "--out",
            str(tmp_path),
        ]
    )
    assert list(table["rank"]) == [1, 2]
    assert set(table.policy) == {"DiffG&C", "cascaded-PD"}
    success = table["box success %"].to_numpy()
    assert success[0] >= success[1]
    for name in (
        "leaderboard.csv",
        "leaderboard.md",
        "box.csv",
        "sigma-grid.csv",
        "flight-test.csv",
        "delay.csv",
        "robustness.csv",
        "sigma_grid.png",
        "flight_test.png",
        "box.png",
        "delay.png",
        "robustness.png",
    ):
        assert (tmp_path / name).stat().st_size > 0, name
    saved = pd.read_csv(tmp_path / "leaderboard.csv")
    assert saved.policy.tolist() == table.policy.tolist()


def test_unknown_policy_or_suite_is_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown policies"):
        make_factories(["G&CNet(eps=0.9)"], tmp_path)
    with pytest.raises(SystemExit):
        main(["--suites", "moon", "--out", str(tmp_path)])


def test_a_gcnet_file_in_the_models_folder_joins_the_board(tmp_path):
    torch.manual_seed(0)
    model = GCNet(GCNetConfig(hidden=(8,), metadata={"eps": 0.2}))
    save_gcnet(model, shipped_gcnet(0.2, tmp_path))
    factories = make_factories(None, tmp_path)
    assert "G&CNet(eps=0.2)" in factories
    policy = factories["G&CNet(eps=0.2)"](Quad2DConfig())
    assert policy.eps == 0.2 and policy(np.zeros(6)).shape == (2,)


def test_sigma_is_zero_for_the_baseline_and_ranks_follow_box_success():
    table = suites.sigma_grid(make_factories(["DiffG&C", "cascaded-PD"]), nx=2, nz=1)
    base = table[table.policy == "DiffG&C"]
    np.testing.assert_allclose(base.sigma, 0.0)
    fake = {
        "box": pd.DataFrame(
            {
                "policy": ["a", "a", "b", "b"],
                "success": [True, False, True, True],
                "arrival_time": [1.0, np.nan, 3.0, 4.0],
                "gap": [np.nan] * 4,
            }
        )
    }
    assert rank(fake).policy.tolist() == ["b", "a"]


def test_every_robustness_case_leaves_the_drone_able_to_hover():
    for label, case in suites.ROBUSTNESS_CASES.items():
        params = suites.perturbed(Quad2DConfig(), case).params
        assert 0.0 < params.hover_throttle < 1.0, label


@pytest.mark.slow
def test_robustness_suite_flies_each_case_without_telling_the_policy():
    seen = []

    def make(cfg):
        seen.append(cfg)
        return make_factories(["cascaded-PD"])["cascaded-PD"](cfg)

    cases = {"nominal": {}, "heavy": {"scale": {"mass": 1.1}}, "biased": {"observation_bias": (0, 0, 0, 0, 0.3, 0)}}
    table = suites.robustness({"pd": make}, n=4, cases=cases)
    assert all(cfg == Quad2DConfig() for cfg in seen)
    assert table.groupby("case", sort=False).size().to_dict() == {"nominal": 4, "heavy": 4, "biased": 4}
    nominal, heavy = (table[table.case == c].arrival_time.to_numpy() for c in ("nominal", "heavy"))
    assert not np.allclose(nominal, heavy, equal_nan=True)


def test_a_robustness_case_naming_an_unknown_field_is_refused():
    with pytest.raises(ValueError, match="unknown Quad2DConfig fields"):
        suites.perturbed(Quad2DConfig(), {"wind": 3.0})


@pytest.mark.slow
def test_a_ppo_run_in_the_models_folder_joins_the_board(tmp_path):
    from train.rl import main as train_rl_main

    train_rl_main(["--algo", "ppo", "--steps", "256", "--envs", "2", "--eval-n", "1", "--out", str(tmp_path / "ppo")])
    factories = make_factories(None, tmp_path)
    assert "PPO" in factories
    policy = factories["PPO"](Quad2DConfig())
    assert policy.name == "PPO" and policy(np.zeros((3, 6))).shape == (3, 2)


@pytest.mark.slow
def test_the_delay_sweep_and_held_columns_on_a_tiny_suite(tmp_path):
    from evaluate.leaderboard import run_leaderboard, sweep_limit
    from evaluate.suites import SWEEP_DELAYS
    from policies.cascaded_pd import CascadedPD

    policies = {"cascaded-PD": lambda cfg: CascadedPD(cfg.params)}
    table, results = run_leaderboard(policies, ("box", "delay-sweep"), box_n=3, delay_n=2, seed=0, log=lambda *_: None)
    sweep = results["delay-sweep"]
    assert sorted(sweep.delay_ms.unique()) == [round(1000 * t) for t in SWEEP_DELAYS] == list(range(0, 61, 6))
    assert {"success", "reached"} <= set(sweep.columns) and (sweep.success <= sweep.reached).all()
    row = table.iloc[0]
    assert row["box success %"] <= row["box reached once %"]
    assert row["sweep: held >= 98 % up to [ms]"] == sweep_limit(sweep)
    assert np.isfinite(table.attrs["margins"]["cascaded-PD"])


def test_sweep_limit_is_the_last_delay_before_held_success_first_drops():
    import pandas as pd

    from evaluate.leaderboard import sweep_limit

    frame = pd.DataFrame(
        {"delay_ms": [0, 0, 6, 6, 12, 12, 18, 18], "success": [True, True, True, True, True, False, True, True]}
    )
    assert sweep_limit(frame) == 6.0  # 12 ms drops to 50 %; 18 ms recovering does not count
    assert np.isnan(sweep_limit(frame.assign(success=False)))


def test_write_is_refused_for_anything_but_the_default_full_run(tmp_path, capsys):
    for argv, option in (
        (["--box-n", "5"], "--box-n"),
        (["--policies", "DiffG&C"], "--policies"),
        (["--hold", "1"], "--hold"),
    ):
        with pytest.raises(SystemExit):
            main(argv + ["--write", "--out", str(tmp_path)])
        err = capsys.readouterr().err
        assert "--write" in err and option in err
    assert not any(tmp_path.iterdir())


def test_a_missing_models_folder_is_an_error(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--models", str(tmp_path / "nope"), "--out", str(tmp_path / "out")])
    assert "--models" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_parallel_run_gives_the_serial_tables():
    from evaluate.leaderboard import run_leaderboard

    policies = make_factories(["cascaded-PD", "G&CNet(eps=0.2)"])
    kwargs = dict(
        suites=("flight-test", "box", "delay", "robustness"),
        box_n=4,
        delay_n=3,
        robust_n=2,
        log=lambda *_: None,
        flight_paths=True,
    )
    serial, serial_results = run_leaderboard(policies, workers=1, **kwargs)
    parallel, parallel_results = run_leaderboard(policies, workers=2, **kwargs)
    pd.testing.assert_frame_equal(serial, parallel)
    assert serial.attrs["margins"] == parallel.attrs["margins"]
    for suite, frame in serial_results.items():
        pd.testing.assert_frame_equal(frame, parallel_results[suite], obj=suite)
    for name, paths in serial.attrs["flight_paths"].items():
        for a, b in zip(paths, parallel.attrs["flight_paths"][name], strict=True):
            np.testing.assert_array_equal(a, b)


def test_cells_computing_the_same_flights_run_once_and_each_table_gets_its_own_copy():
    calls = []

    def count(make, value):
        calls.append(value)
        return pd.DataFrame({"v": [value]})

    cells = [suites.Cell("a", count, (1,)), suites.Cell("a", count, (2,)), suites.Cell("a", count, (1,))]
    first, second, again = suites.run_cells(cells, {"a": None})
    assert calls == [1, 2] and first.v[0] == again.v[0] == 1 and second.v[0] == 2
    again.loc[0, "v"] = 5
    assert first.v[0] == 1


def test_the_delay_suites_box_is_the_sweeps_box_at_the_same_delay():
    policies = make_factories(["cascaded-PD"])
    plans = [
        suites.delays_plan(policies, n=2),
        suites.delay_sweep_plan(policies, n=2),
        suites.robustness_plan(policies, n=2),
    ]
    keys = [c.key() for p in plans for c in p.cells]
    # 3 delay boxes + 3 flight tests, 11 sweep delays, 12 robustness cases: the sweep holds the delay suite's
    # boxes (0, 18, 36 ms), and the robustness suite's nominal and 36 ms cases are the sweep's 0 and 36 ms.
    assert len(keys) == 6 + 11 + 12 and len(set(keys)) == 3 + 11 + 10


@pytest.mark.slow
def test_the_course_suite_flies_every_course_controller_and_writes_its_tables(tmp_path, capsys):
    from evaluate.leaderboard import main
    from evaluate.registry import course_factories

    summary = main(["--suites", "course", "--course-n", "1", "--out", str(tmp_path)])
    flown = set(course_factories())
    assert set(summary.policy) == flown and {"G&CNet(eps=0.2), gate to gate", "DiffG&C"} <= flown
    assert set(summary.kind) == {"named", "random"} and set(summary.delay) == {0.0, 0.018}
    sure = summary[summary.policy.isin(["G&CNet(eps=0.2), gate to gate", "DiffG&C"])]
    assert (sure.completion == 100).all()  # the two that complete every course of the board
    results = pd.read_csv(tmp_path / "course.csv")  # policies x 2 delays x (3 named + 1 random) courses
    assert len(results) == len(flown) * 2 * 4 and results.diffgc_time.notna().all()
    assert results[results.completed].gap.notna().all()
    assert "Course time [s] on the named courses" in capsys.readouterr().out
