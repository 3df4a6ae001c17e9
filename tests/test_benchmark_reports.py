"""The benchmark report scripts: candidates scored with the leaderboard's own measures, chains stated."""

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from evaluate.references import optimal_tf_for_box
from evaluate.registry import shipped_gcnet
from evaluate.suites import paper_box
from policies.gcnet import GCNetPolicy, load_gcnet

ROOT = Path(__file__).resolve().parents[1]


def _script(request, name):
    """Import ``benchmarks/NAME.py`` (the scripts import their sibling ``sections.py``)."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    request.addfinalizer(lambda: sys.path.remove(str(ROOT / "benchmarks")))
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def compare_gcnets(request):
    return _script(request, "compare_gcnets")


@pytest.mark.slow
def test_candidate_gap_is_the_leaderboards_gap_on_the_same_starts(compare_gcnets, tmp_path, config):
    path = shipped_gcnet(0.2)
    table = compare_gcnets.main(
        [f"shipped={path}", "--n", "6", "--seeds", "3", "--robust-n", "0", "--out", str(tmp_path / "c.csv")]
    )
    make = {"shipped": lambda cfg: GCNetPolicy.load(path, "shipped")}
    box = paper_box(make, config, n=6, seed=3, optimal_tf=optimal_tf_for_box(make, 6, 3, config))
    row = table.iloc[0]
    assert row["p95 gap % (seed 3)"] == pytest.approx(np.nanpercentile(100 * box["gap"], 95))
    assert row["held % @0 ms (seed 3)"] == 100 * box["success"].mean()
    assert 0 <= row["held % @36 ms (seed 3)"] <= 100 and row["targets met"] >= 0 and bool(row["ship"])
    assert row["test MAE"] > 0 and row["delay margin [ms]"] > 0
    stored = {rec["split"]: rec for rec in load_gcnet(path).config.metadata["mae"]}
    assert row["val MAE"] == max(stored["val"]["mae_u1"], stored["val"]["mae_u2"])  # what the choice reads
    assert (tmp_path / "c.csv").stat().st_size > 0
    assert not any(c.startswith("robustness") for c in table.columns)


@pytest.mark.slow
def test_candidate_robustness_is_its_worst_leaderboard_robustness_case_on_the_choice_seed(compare_gcnets, config):
    from evaluate.suites import robustness

    path = shipped_gcnet(0.2)
    table = compare_gcnets.compare([("shipped", path)], seeds=[0, 5], n=1, config=config, robust_n=4)
    flown = robustness({"shipped": lambda cfg: GCNetPolicy.load(path, "shipped")}, config, n=4, seed=5)
    per_case = 100 * flown.groupby("case", sort=False)["success"].mean()
    row = table.iloc[0]
    assert row["robustness worst % (seed 5)"] == per_case.min()
    assert row["robustness worst case"] == per_case.idxmin()


def _candidate(name, eps=0.2, **changes):
    """A made-up candidate that meets every target of the flagship issue, but for ``changes``."""
    row = {
        "candidate": name,
        "eps": eps,
        "held % @0 ms (seed 7)": 100.0,
        "held % @18 ms (seed 7)": 100.0,
        "held % @36 ms (seed 7)": 100.0,
        "sweep held % (<= 48 ms) (seed 7)": 99.0,
        "delay margin [ms]": 70.0,
        "robustness worst % (seed 7)": 97.0,
        "median gap % (seed 7)": 0.15,
        "p95 gap % (seed 7)": 1.5,
        "max gap % (seed 7)": 6.0,
        "min sigma %": 2.0,
        "flight-test faster than DiffG&C": 3,
    }
    row.update(changes)
    return row


def test_a_candidate_missing_the_max_gap_by_far_loses_to_one_missing_several_targets_by_a_little(compare_gcnets):
    table = pd.DataFrame(
        [
            _candidate("all but the max gap", **{"max gap % (seed 7)": 34.0}),
            _candidate(
                "three small misses",
                **{"median gap % (seed 7)": 0.33, "p95 gap % (seed 7)": 2.2, "held % @36 ms (seed 7)": 98.5},
            ),
        ]
    )
    out = compare_gcnets.choose(table, seeds=[0, 7]).set_index("candidate")
    assert out.loc["all but the max gap", "targets met"] > out.loc["three small misses", "targets met"]
    assert out.ship[out.ship].index.tolist() == ["three small misses"]
    assert out.loc["all but the max gap", "worst miss"] == pytest.approx(2.4)  # (34 - 10) / 10
    assert "max gap % 34 (target <= 10)" in out.loc["all but the max gap", "misses"]


def test_of_two_candidates_missing_the_max_gap_alike_the_one_missing_nothing_else_ships(compare_gcnets):
    table = pd.DataFrame(
        [
            _candidate("misses the max gap by 3.05 and four more", **{
                "max gap % (seed 7)": 40.5, "median gap % (seed 7)": 0.69, "p95 gap % (seed 7)": 3.1,
                "min sigma %": -2.07, "robustness worst % (seed 7)": 92.0,
            }),
            _candidate("misses the max gap by 3.14 only", **{"max gap % (seed 7)": 41.4}),
            _candidate("misses the max gap by 4", **{"max gap % (seed 7)": 50.0}),
        ]
    )  # fmt: skip
    out = compare_gcnets.choose(table, seeds=[0, 7]).set_index("candidate")
    assert out.ship[out.ship].index.tolist() == ["misses the max gap by 3.14 only"]


def test_the_choice_ships_one_candidate_per_eps_and_names_each_miss(compare_gcnets):
    table = pd.DataFrame(
        [
            _candidate("meets every target"),
            _candidate("slower than DiffG&C on one grid point", **{"min sigma %": -2.07}),
            _candidate("shaky", **{"held % @36 ms (seed 7)": 40.0, "delay margin [ms]": 6.3}),
            _candidate("eps 0.5", eps=0.5, **{"max gap % (seed 7)": 50.0, "min sigma %": -5.0}),
        ]
    )
    out = compare_gcnets.choose(table, seeds=[0, 7]).set_index("candidate")
    assert out.ship[out.ship].index.tolist() == ["meets every target", "eps 0.5"]
    assert out.misses["meets every target"] == "none" and out.misses["eps 0.5"] == "none"  # its targets only
    assert "min sigma % -2.07 (target > 0)" in out.misses["slower than DiffG&C on one grid point"]
    assert "held % @36 ms 40 (target >= 99)" in out.misses["shaky"] and "delay margin [ms] 6.3" in out.misses["shaky"]


def test_a_measure_that_is_missing_counts_as_a_whole_miss(compare_gcnets):
    row = _candidate("no sigma")
    del row["min sigma %"]
    out = compare_gcnets.choose(pd.DataFrame([row]), seeds=[0, 7])
    assert out["worst miss"].iloc[0] == 1.0 and "min sigma % nan" in out["misses"].iloc[0]


def test_negative_robust_n_is_a_usage_error(compare_gcnets, capsys):
    assert "--robust-n" in _usage_error(
        compare_gcnets.main, [f"shipped={shipped_gcnet(0.2)}", "--robust-n", "-1"], capsys
    )


def _usage_error(main, argv, capsys) -> str:
    """What ``main(argv)`` wrote to stderr when it stopped with argparse's usage-error status 2."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_candidate_without_model_files_is_a_usage_error_naming_the_missing_file(compare_gcnets, tmp_path, capsys):
    assert "none.safetensors" in _usage_error(compare_gcnets.main, [f"ghost={tmp_path / 'none'}"], capsys)
    _usage_error(compare_gcnets.main, ["no-equals-sign"], capsys)


def test_report_of_a_fine_tuned_network_states_where_a_stage_was_copied(request):
    report = _script(request, "report_models")
    meta = {
        "command": "python -m train.bc --out data/c --init shipped/net",
        "init": {
            "path": "shipped/net",
            "command": "python -m train.bc --out data/b --init data/a",
            "init": {"path": "data/a", "command": "python -m train.bc --out data/a"},
        },
    }
    assert report._init_chain(meta) == [
        "`python -m train.bc --out data/a`",
        "`python -m train.bc --out data/b --init data/a`, its output copied to `shipped/net`",
    ]


def test_report_of_a_dagger_network_names_the_round_that_was_shipped(request):
    report = _script(request, "report_models")
    dagger = "python -m train.gcnet_dagger --init a --out data/d --rounds 2"
    assert (
        report._copied_to({"command": dagger, "dagger": {"round": 1}}, "policies/models/net")
        == ", its round 1 (`data/d.round1.*`) copied to `policies/models/net.*`"
    )
    assert (
        report._copied_to({"command": dagger, "dagger": {"round": 2}}, "policies/models/net")
        == ", its output copied to `policies/models/net.*`"
    )  # the last round is OUT itself
    assert report._copied_to({"command": "python -m train.bc --out policies/models/net"}, "policies/models/net") == ""
    meta = {
        "command": "python -m train.bc --out data/e --init shipped/net",
        "init": {"path": "shipped/net", "command": dagger, "dagger": {"round": 1}},
    }
    assert report._init_chain(meta) == [f"`{dagger}`, its round 1 (`data/d.round1.*`) copied to `shipped/net`"]
    # A stage that starts from a round's own files (--init OUT.roundR) was not copied anywhere.
    assert report._copied_to({"command": dagger, "dagger": {"round": 2}}, "data/d.round2") == ""


@pytest.fixture
def mae_profile(request):
    return _script(request, "mae_profile")


def test_switch_nodes_are_both_neighbours_of_a_jump_and_never_span_two_trajectories(mae_profile):
    import pandas as pd

    frame = pd.DataFrame(
        {
            "traj_id": [0, 0, 0, 0, 1, 1],
            "node": [0, 1, 2, 3, 0, 1],
            "u1": [0.0, 0.1, 0.9, 0.9, 0.0, 0.0],
            "u2": [1.0, 1.0, 1.0, 0.2, 1.0, 1.0],
        }
    )
    switch = mae_profile.switch_nodes(frame)
    np.testing.assert_array_equal(switch[:, 0], [False, True, True, False, False, False])
    np.testing.assert_array_equal(switch[:, 1], [False, False, True, True, False, False])  # 0.2 -> 1.0 across ids: no


def test_profile_shares_add_up_on_hand_made_errors(mae_profile):
    errors = np.zeros((100, 2))
    errors[0, 0] = 1.0  # one error of 1.0 among 200, the rest 0.01
    errors[errors == 0] = 0.01
    switch = np.zeros((100, 2), dtype=bool)
    switch[0, 0] = True
    row = mae_profile.profile(errors, switch)
    total = 1.0 + 199 * 0.01
    assert row["test MAE"] == pytest.approx(total / 200)
    assert row["share of the error in the largest 1%"] == pytest.approx((1.0 + 0.01) / total)
    assert row["share of the error at switch nodes"] == pytest.approx(1.0 / total)
    assert row["MAE at switch nodes"] == 1.0 and row["MAE elsewhere"] == pytest.approx(0.01)
    assert row["switch nodes %"] == pytest.approx(0.5)


def test_phase_mae_puts_each_node_in_one_phase_of_the_flight(mae_profile):
    import pandas as pd

    frame = pd.DataFrame({"t": [0.0, 0.05, 0.5, 0.95, 1.0], "tf": [1.0] * 5})
    errors = np.array([[1.0, 3.0], [2.0, 2.0], [5.0, 5.0], [7.0, 7.0], [9.0, 9.0]])
    row = mae_profile.by_phase(errors, frame)
    assert list(row.values())[0] == pytest.approx(2.0)  # [0, 0.1): the first two nodes
    assert np.isnan(list(row.values())[1])  # [0.1, 0.25): none
    assert list(row.values())[2] == 5.0 and list(row.values())[4] == 8.0  # [0.9, 1] keeps the final node


def test_mae_profile_without_a_dataset_is_a_usage_error_naming_it(mae_profile, tmp_path, capsys):
    err = _usage_error(mae_profile.main, [f"shipped={shipped_gcnet(0.2)}:{tmp_path / 'nothing'}"], capsys)
    assert "no expert dataset" in err
    _usage_error(mae_profile.main, ["no-colon=model"], capsys)


@pytest.fixture
def label_consistency(request):
    return _script(request, "label_consistency")


def test_cost_to_go_at_node_zero_is_the_solvers_own_cost(label_consistency):
    import pandas as pd

    from expert.quadrotor_ocp import solve_one

    r = solve_one([2.0, -1.0, 0.5, 0.0, 0.1, 0.0], 0.2, 21)
    assert r.success
    traj = pd.DataFrame({"node": np.arange(21), "t": r.t, "u1": r.u[:, 0], "u2": r.u[:, 1]})
    assert label_consistency.cost_to_go(traj, 0, 0.2) == pytest.approx(r.cost, rel=1e-6)
    # The tail of a constant-throttle flight: (1 - eps) * time left + eps * 2 u^2 * time left.
    flat = pd.DataFrame({"node": np.arange(5), "t": np.linspace(0, 1, 5), "u1": 0.5, "u2": 0.5})
    assert label_consistency.cost_to_go(flat, 2, 0.2) == pytest.approx(0.8 * 0.5 + 0.2 * 0.5 * 0.5)


def test_picked_nodes_are_interior_distinct_and_fixed_by_the_seed(label_consistency):
    import pandas as pd

    frame = pd.DataFrame({"traj_id": np.repeat([3, 7, 9], 6), "node": np.tile(np.arange(6), 3)})
    a = label_consistency.pick_nodes(frame, 8, seed=4)
    assert ((a["node"] > 0) & (a["node"] < 5)).all()
    assert not a.duplicated(["traj_id", "node"]).any()
    pd.testing.assert_frame_equal(a, label_consistency.pick_nodes(frame, 8, seed=4))
    with pytest.raises(ValueError, match="only 12 interior nodes"):
        label_consistency.pick_nodes(frame, 13, seed=0)


@pytest.mark.slow
def test_re_solving_from_a_stored_state_keeps_the_cost_to_go(label_consistency, tmp_path):
    """Bellman's principle on the real expert: the rest of an optimal trajectory is optimal."""
    from expert.dataset import DatasetSpec, generate

    generate(
        DatasetSpec(n=20, eps=0.2, K=41, shard_size=10, library_size=0),
        tmp_path,
        workers=1,
        progress=False,
        log=lambda m: None,
    )
    table = label_consistency.run(tmp_path, 6, 0, [("shipped", shipped_gcnet(0.2))], workers=1)
    assert table["solved"].all()
    # Equal up to the grid (the fresh solve spreads the same K nodes over less time, which
    # matters most in the last tenth of a flight): the median state agrees to 1 %.
    assert np.median(np.abs(table["fresh_cost"] / table["stored_cost_to_go"] - 1)) < 0.01
    assert np.median(np.abs(table["fresh_tf"] / (table["tf"] - table["t"]) - 1)) < 0.01
    summary = label_consistency.summarise(table, ["shipped"])
    assert summary.iloc[0]["states"] == 6 and summary.iloc[0]["re-solved %"] == 100
    assert summary.iloc[1:]["states"].sum() == 6  # each state in exactly one phase of the flight
    md = label_consistency.main(["--data", str(tmp_path), "--n", "4", "--workers", "1"])
    assert f"`{tmp_path}` (eps = 0.2, K = 41): 0 failed re-solves" in md


def test_label_consistency_without_a_dataset_is_a_usage_error_naming_it(label_consistency, tmp_path, capsys):
    assert "no expert dataset" in _usage_error(label_consistency.main, ["--data", str(tmp_path / "nothing")], capsys)
    assert "at least one" in _usage_error(label_consistency.main, [], capsys)


def test_candidate_flight_test_gap_is_its_slowest_paper_flight_against_the_experts_arrival(compare_gcnets, config):
    from evaluate.references import expert_tf
    from evaluate.suites import FLIGHT_TEST_START, FLIGHT_TEST_TARGETS, flight_test

    path = shipped_gcnet(0.2)
    table = compare_gcnets.compare([("shipped", path)], seeds=[], n=1, config=config)
    flights = flight_test({"shipped": lambda cfg: GCNetPolicy.load(path, "shipped")}, config)
    starts = np.tile(FLIGHT_TEST_START, (3, 1))
    starts[:, :2] -= FLIGHT_TEST_TARGETS
    optimal = expert_tf(starts, 0.2, config=config, progress=False)["arrival"].to_numpy()
    assert flights["success"].all() and np.isfinite(optimal).all()
    expected = 100 * np.max(flights["arrival_time"].to_numpy() / optimal - 1)
    assert table.iloc[0]["flight-test worst gap %"] == pytest.approx(expected)


@pytest.mark.slow
def test_training_speed_compares_each_mode_with_float32_on_the_same_network(request, tmp_path):
    bench = _script(request, "bench_training")
    table = bench.main(
        [
            "--rows",
            "2000",
            "--rounds",
            "1",
            "--batch-sizes",
            "256",
            "--threads",
            "1",
            "--out",
            str(tmp_path / "speed.csv"),
        ]
    )
    assert len(table) == 8 and set(table["precision"]) == {"fp32", "bf16"}  # two networks, four modes
    base = (table["precision"] == "fp32") & (table["denormals"] == "kept")
    assert (table.loc[base, "speed-up"] == 1).all() and (table["pairs / s"] > 0).all()
    assert (tmp_path / "speed.csv").is_file()
    with pytest.raises(SystemExit):
        bench.main(["--rows", "0"])


@pytest.mark.slow
def test_a_regenerated_dataset_reproduces_the_stored_mae_and_a_changed_one_is_flagged(request, tmp_path):
    import shutil

    from expert.dataset import DatasetSpec, generate
    from quad2d_env import PAPER_INITIAL_BOX
    from train.bc import main as train

    verify_datasets = _script(request, "verify_datasets")
    near = ((-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0), (-0.3, 0.3), (-1.0, 1.0))
    for name, box in (("box", PAPER_INITIAL_BOX), ("near", near)):
        generate(
            DatasetSpec(n=10, eps=0.2, seed=3, K=21, shard_size=5, library_size=0, box=box),
            tmp_path / name,
            workers=1,
            progress=False,
            log=lambda m: None,
        )
    train(
        [
            "--data",
            str(tmp_path / "box"),
            str(tmp_path / "near"),
            "--out",
            str(tmp_path / "net"),
            "--epochs",
            "1",
            "--hidden",
            "8",
        ]
    )
    table = verify_datasets.verify(tmp_path / "net")
    assert table.split.tolist() == ["train", "val", "test", "test:near"]
    assert (table.status == "same").all() and (table.pairs == table["stored pairs"]).all()
    # The same command again gives the same solves: the check passes on a dataset made anew.
    shutil.rmtree(tmp_path / "near")
    generate(
        DatasetSpec(n=10, eps=0.2, seed=3, K=21, shard_size=5, library_size=0, box=near),
        tmp_path / "near",
        workers=2,
        progress=False,
        log=lambda m: None,
    )
    assert (verify_datasets.verify(tmp_path / "net").status == "same").all()
    # Another seed is other solves: flagged, and a missing folder is named, not skipped.
    shutil.rmtree(tmp_path / "near")
    generate(
        DatasetSpec(n=10, eps=0.2, seed=4, K=21, shard_size=5, library_size=0, box=near),
        tmp_path / "near",
        workers=1,
        progress=False,
        log=lambda m: None,
    )
    assert verify_datasets.verify(tmp_path / "net").set_index("split").loc["test:near", "status"] == "differs"
    shutil.rmtree(tmp_path / "near")
    assert verify_datasets.verify(tmp_path / "net").set_index("split").loc["test:near", "status"] == (
        "dataset not on this machine"
    )


def test_verifying_a_missing_network_is_a_usage_error_naming_its_file(request, tmp_path, capsys):
    verify_datasets = _script(request, "verify_datasets")
    assert "ghost.safetensors" in _usage_error(verify_datasets.main, [str(tmp_path / "ghost")], capsys)


@pytest.mark.slow
def test_test_mae_error_is_the_stored_mae_with_a_standard_error_over_trajectories(request, tmp_path):
    from expert.dataset import DatasetSpec, generate
    from policies.gcnet import load_gcnet
    from train.bc import action_errors, load_splits
    from train.bc import main as train_main

    error_script = _script(request, "mae_error")
    generate(
        DatasetSpec(n=20, eps=0.2, seed=4, K=21, shard_size=10, library_size=0),
        tmp_path / "box",
        workers=1,
        progress=False,
        log=lambda m: None,
    )
    report = train_main(
        ["--data", str(tmp_path / "box"), "--out", str(tmp_path / "net"), "--epochs", "1", "--hidden", "8"]
    )
    table = error_script.main([str(tmp_path / "net"), str(tmp_path / "box")])
    stored = report.set_index("split").loc["test"]
    row = table.iloc[0]
    assert row["pairs"] == stored["pairs"] and row["MAE u1"] == pytest.approx(stored["mae_u1"])
    test = load_splits(tmp_path / "box")[0]["test"]
    per_traj = pd.DataFrame(action_errors(load_gcnet(tmp_path / "net"), test, "cpu"), columns=["u1", "u2"])
    per_traj = per_traj.groupby(test["traj_id"].to_numpy()).mean()
    assert row["trajectories"] == len(per_traj) == 2
    assert row["SE u2"] == pytest.approx(per_traj["u2"].std() / np.sqrt(len(per_traj)))


@pytest.mark.slow
def test_pooled_test_mae_counts_each_datasets_trajectories_apart(request, tmp_path):
    from expert.dataset import DatasetSpec, generate
    from policies.gcnet import load_gcnet
    from train.bc import action_errors, load_splits
    from train.bc import main as train_main

    error_script = _script(request, "mae_error")
    for name, seed in (("a", 5), ("b", 6)):
        generate(
            DatasetSpec(n=20, eps=0.2, seed=seed, K=21, shard_size=10, library_size=0),
            tmp_path / name,
            workers=1,
            progress=False,
            log=lambda m: None,
        )
    train_main(["--data", str(tmp_path / "a"), "--out", str(tmp_path / "net"), "--epochs", "1", "--hidden", "8"])
    table = error_script.main([str(tmp_path / "net"), str(tmp_path / "a"), str(tmp_path / "b")])
    a, b, pooled = (table.iloc[i] for i in range(3))
    assert pooled["dataset"] == "pooled (2 datasets)"
    assert pooled["trajectories"] == a["trajectories"] + b["trajectories"]  # ids restart per dataset, kept apart
    assert pooled["MAE u1"] == pytest.approx((a["pairs"] * a["MAE u1"] + b["pairs"] * b["MAE u1"]) / pooled["pairs"])
    means = []
    for name in ("a", "b"):
        test = load_splits(tmp_path / name)[0]["test"]
        err = pd.DataFrame(action_errors(load_gcnet(tmp_path / "net"), test, "cpu"), columns=["u1", "u2"])
        means.append(err.groupby(test["traj_id"].to_numpy()).mean())
    means = pd.concat(means, ignore_index=True)
    assert pooled["SE u2"] == pytest.approx(means["u2"].std() / np.sqrt(len(means)))
