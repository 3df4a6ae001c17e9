"""The dataset command: deterministic, crash-safe, resumable, and the same on Ray.

Small problems (K = 21, a few dozen trajectories) so the claims run in seconds.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from expert.dataset import (
    DatasetSpec,
    generate,
    initial_state,
    load_dataset,
    load_failures,
    load_manifest,
    main,
    solve_trajectories,
    split_ids,
)
from quad2d_env import PAPER_INITIAL_BOX

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(eps=0.2, seed=7, K=21, shard_size=6, library_size=16)


def _spec(n=24, **kw):
    return DatasetSpec(n=n, **{**SMALL, **kw})


def _cli(out, n):
    return [
        sys.executable,
        "-m",
        "expert.dataset",
        "--n",
        str(n),
        "--eps",
        str(SMALL["eps"]),
        "--seed",
        str(SMALL["seed"]),
        "--K",
        str(SMALL["K"]),
        "--shard-size",
        str(SMALL["shard_size"]),
        "--library-size",
        str(SMALL["library_size"]),
        "--out",
        str(out),
        "--workers",
        "1",
        "--no-progress",
    ]


def _assert_each_id_once(out, n, K):
    rows, fails = load_dataset(out), load_failures(out)
    solved = rows["traj_id"].unique()
    assert not rows.duplicated(["traj_id", "node"]).any()
    assert (rows.groupby("traj_id").size() == K).all()
    assert set(solved).isdisjoint(fails["traj_id"])
    assert sorted(set(solved) | set(fails["traj_id"])) == list(range(n))
    return rows, fails


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted in-process run: what every other run must reproduce."""
    out = tmp_path_factory.mktemp("reference")
    generate(_spec(), out, workers=1, progress=False, log=lambda m: None)
    return out


@pytest.mark.slow
def test_every_row_is_a_finite_state_control_pair_with_its_trajectory_metadata(reference):
    rows, _ = _assert_each_id_once(reference, 24, 21)
    assert list(rows.columns[:13]) == [
        "traj_id",
        "node",
        "t",
        "x",
        "z",
        "vx",
        "vz",
        "theta",
        "q",
        "u1",
        "u2",
        "tf",
        "eps",
    ]
    assert np.isfinite(rows.select_dtypes("number").to_numpy()).all()
    assert rows[["u1", "u2"]].min().min() >= 0 and rows[["u1", "u2"]].max().max() <= 1
    assert (rows["status"] == "Solve_Succeeded").all() and (rows["eps"] == 0.2).all()
    last = rows[rows["node"] == 20]
    np.testing.assert_allclose(last["t"], last["tf"])
    np.testing.assert_allclose(last[["x", "z", "vx", "vz", "theta", "q"]], 0.0, atol=1e-9)
    first = rows[rows["node"] == 0].set_index("traj_id")
    for tid in (0, 13, 23):  # each id's initial state comes from (seed, id) alone
        np.testing.assert_allclose(
            first.loc[tid, ["x", "z", "vx", "vz", "theta", "q"]].to_numpy(float),
            initial_state(7, tid, PAPER_INITIAL_BOX),
        )


def test_manifest_records_config_eps_seed_version_and_counts(reference):
    m = load_manifest(reference)
    assert m["complete"] and m["eps"] == 0.2 and m["seed"] == 7 and m["K"] == 21
    assert m["package_version"] and m["config"]["params"]["mass"] > 0
    assert m["spec"]["box"] == [list(b) for b in PAPER_INITIAL_BOX]
    c = m["counts"]
    assert c["trajectories_solved"] + c["trajectories_failed"] == 24 and c["rows"] == 21 * c["trajectories_solved"]
    assert c["shards_done"] == c["n_shards"] == 4


@pytest.mark.slow
def test_same_seed_gives_the_same_dataset_with_any_number_of_workers(reference, tmp_path):
    generate(_spec(), tmp_path, workers=2, progress=False, log=lambda m: None)
    pd.testing.assert_frame_equal(load_dataset(tmp_path), load_dataset(reference))
    pd.testing.assert_frame_equal(load_failures(tmp_path), load_failures(reference))


@pytest.mark.slow
def test_killed_run_resumes_with_no_trajectory_lost_or_duplicated(tmp_path):
    n = 240
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(_cli(tmp_path, n), cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    shards = tmp_path / "shards"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(shards.glob("shard-*.parquet"))) < 3:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(list(shards.glob("shard-*.parquet")))
    assert 3 <= done < n // SMALL["shard_size"], "the kill must land mid-run"
    assert not load_manifest(tmp_path)["complete"]
    subprocess.run(_cli(tmp_path, n), cwd=ROOT, env=env, check=True, capture_output=True)
    rows, fails = _assert_each_id_once(tmp_path, n, 21)
    assert load_manifest(tmp_path)["complete"]
    # and the resumed dataset is the uninterrupted one
    ref = tmp_path.parent / "uninterrupted"
    generate(_spec(n=n), ref, workers=1, progress=False, log=lambda m: None)
    pd.testing.assert_frame_equal(rows, load_dataset(ref))
    pd.testing.assert_frame_equal(fails, load_failures(ref))


@pytest.mark.slow
def test_ray_backend_on_a_local_instance_survives_a_killed_worker(reference, tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    from dataset_faults import MARKER_ENV, crash_once

    marker = tmp_path / "killed"
    monkeypatch.setenv(MARKER_ENV, str(marker))  # the first shard task kills its own worker process
    # The workers import the test-only hook from tests/ (inherited through the environment).
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")]))
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"worker_process_setup_hook": f"{crash_once.__module__}.{crash_once.__name__}"},
    )
    try:
        out = tmp_path / "ray"
        manifest = generate(_spec(), out, workers=2, backend="ray", progress=False, log=lambda m: None)
    finally:
        ray.shutdown()
    assert marker.exists(), "a worker must have died mid-shard"
    assert manifest["complete"]
    _assert_each_id_once(out, 24, 21)
    pd.testing.assert_frame_equal(load_dataset(out), load_dataset(reference))


def test_split_is_80_10_10_by_trajectory_and_deterministic():
    ids = np.arange(1000)
    s = split_ids(ids, seed=0)
    assert [len(s[k]) for k in ("train", "val", "test")] == [800, 100, 100]
    assert np.array_equal(np.sort(np.concatenate(list(s.values()))), ids)
    again = split_ids(np.random.default_rng(1).permutation(ids), seed=0)
    assert all(np.array_equal(s[k], again[k]) for k in s)
    assert not np.array_equal(split_ids(ids, seed=1)["test"], s["test"])


def test_split_of_a_dataset_keeps_whole_trajectories(reference):
    parts = {k: load_dataset(reference, split=k) for k in ("train", "val", "test")}
    ids = [set(p["traj_id"]) for p in parts.values()]
    assert ids[0].isdisjoint(ids[1]) and ids[0].isdisjoint(ids[2]) and ids[1].isdisjoint(ids[2])
    assert sum(len(p) for p in parts.values()) == len(load_dataset(reference))


# --- bad input ------------------------------------------------------------------
def test_bad_initial_states_become_failure_rows_not_crashes_or_data():
    spec = _spec(n=4)
    good = initial_state(7, 0, PAPER_INITIAL_BOX)
    states = np.array([good, [np.nan] * 6, [50.0, 0, 0, 0, 0, 0], good])
    rows, fails = solve_trajectories([0, 1, 2, 3], states, spec)
    assert sorted(rows["traj_id"].unique()) == [0, 3]
    assert list(fails["traj_id"]) == [1, 2]
    assert fails["cause"].str.startswith("invalid_input").all()
    assert "finite" in fails["cause"][0] and "outside the box" in fails["cause"][1]


@pytest.mark.slow
def test_impossible_time_bounds_are_recorded_failures_and_the_run_completes(tmp_path):
    spec = _spec(n=6, tf_bounds=(0.1, 0.3), library_size=0)
    m = generate(spec, tmp_path, workers=1, progress=False, log=lambda m: None)
    fails = load_failures(tmp_path)
    assert m["complete"] and len(fails) == 6 and len(load_dataset(tmp_path)) == 0
    assert fails["cause"].str.startswith("solver:").all()
    assert sum(m["counts"]["failures_by_cause"].values()) == 6


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(eps=1.5), "eps"),
        (dict(eps=-0.2), "eps"),
        (dict(tf_bounds=(3.0, 1.0)), "tf_bounds"),
        (dict(box=((1.0, 0.0),) * 6), "initial_box"),
        (dict(K=2), "K"),
    ],
)
def test_bad_dataset_arguments_are_clear_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        _spec(**kw)


def test_cli_rejects_eps_outside_unit_interval(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--n", "4", "--eps", "2", "--out", str(tmp_path)])
    assert exc.value.code == 2 and "eps" in capsys.readouterr().err


def test_resuming_into_a_directory_of_another_dataset_is_refused(reference):
    with pytest.raises(ValueError, match="different dataset"):
        generate(_spec(eps=0.5), reference, workers=1, progress=False)
    assert json.loads((reference / "manifest.json").read_text())["eps"] == 0.2


# Ctrl-C: a SIGINT to the whole process group (what a terminal sends), landing while
# IPOPT solves; CasADi must not turn it into a failed attempt answered by another rung.
# The library is large enough (96 solves) to outlast the wait below on a quiet machine too.
INTERRUPT_N, INTERRUPT = 96, dict(eps=0.5, seed=3, K=21, shard_size=6, library_size=96)


def _interrupt_cli(out, workers):
    s = INTERRUPT
    return [
        sys.executable,
        "-m",
        "expert.dataset",
        "--n",
        str(INTERRUPT_N),
        "--eps",
        str(s["eps"]),
        "--seed",
        str(s["seed"]),
        "--K",
        str(s["K"]),
        "--shard-size",
        str(s["shard_size"]),
        "--library-size",
        str(s["library_size"]),
        "--out",
        str(out),
        "--workers",
        str(workers),
        "--no-progress",
    ]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("uninterrupted")
    generate(DatasetSpec(n=INTERRUPT_N, **INTERRUPT), out, workers=1, progress=False, log=lambda m: None)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2], ids=["in-process", "workers"])
@pytest.mark.parametrize("stage", ["library", "shards"])
def test_sigint_stops_the_run_with_a_message_and_the_rerun_resumes_to_the_uninterrupted_dataset(
    uninterrupted, tmp_path, workers, stage
):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        _interrupt_cli(tmp_path, workers),
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    shards = tmp_path / "shards"
    deadline = time.time() + 60
    if stage == "library":  # the manifest is written just before the library's solves start
        while time.time() < deadline and not (tmp_path / "manifest.json").exists():
            time.sleep(0.02)
        time.sleep(0.5 + 0.5 * workers)  # inside the library's solves; spawned workers first import
    else:
        while time.time() < deadline and len(list(shards.glob("shard-*.parquet"))) < 2:
            time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "interrupted" in err and "run the same command again to resume" in err, err
    done = len(list(shards.glob("shard-*.parquet")))
    n_shards = INTERRUPT_N // INTERRUPT["shard_size"]
    if stage == "library":
        assert not (tmp_path / "library.npz").exists() and done == 0, "the interrupt must land in the library"
    else:
        assert 2 <= done < n_shards, "the interrupt must land mid-run"
    manifest = load_manifest(tmp_path)
    assert not manifest["complete"] and manifest["counts"]["shards_done"] == done
    rerun = subprocess.run(_interrupt_cli(tmp_path, workers), cwd=ROOT, env=env, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    assert load_manifest(tmp_path)["complete"]
    pd.testing.assert_frame_equal(load_dataset(tmp_path), load_dataset(uninterrupted))
    pd.testing.assert_frame_equal(load_failures(tmp_path), load_failures(uninterrupted))
    with np.load(tmp_path / "library.npz") as a, np.load(uninterrupted / "library.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k])


def test_cli_refuses_an_out_that_is_a_file_or_another_dataset_before_any_work(reference, tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("x")
    base = ["--n", "24", "--eps", "0.5", "--K", "21", "--workers", "1", "--no-progress"]
    for out, phrase in ((f, "is a file"), (reference, "holds a different dataset")):
        before = sorted(p.stat().st_mtime_ns for p in Path(out).rglob("*")) if Path(out).is_dir() else None
        with pytest.raises(SystemExit) as exc:
            main([*base, "--out", str(out)])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "--out" in err and phrase in err
        if before is not None:  # nothing written
            assert sorted(p.stat().st_mtime_ns for p in Path(out).rglob("*")) == before
    with pytest.raises(SystemExit):
        main([*base, "--out", str(tmp_path / "new"), "--workers", "0"])
    assert "--workers must be >= 1" in capsys.readouterr().err and not (tmp_path / "new").exists()


def test_a_bad_box_is_an_argparse_error_naming_box(tmp_path, capsys):
    from expert.dataset import main

    with pytest.raises(SystemExit) as exc:
        main(["--n", "2", "--eps", "0.2", "--out", str(tmp_path / "d"), "--box", "[[0, 1], oops"])
    assert exc.value.code == 2 and "--box" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_a_truncated_shard_is_named_on_load_and_solved_again_on_resume(reference, tmp_path):
    import shutil

    shutil.copytree(reference, tmp_path / "d", dirs_exist_ok=True)
    out = tmp_path / "d"
    shard = out / "shards" / "shard-00002.parquet"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    with pytest.raises(ValueError, match="shard-00002.parquet is unreadable"):
        load_dataset(out)
    messages = []
    generate(_spec(), out, workers=1, progress=False, log=messages.append)
    assert any("shard 2" in m and "shard-00002.parquet" in m and "solved again" in m for m in messages)
    assert (out / "shards" / "shard-00002.parquet.unreadable").exists()
    pd.testing.assert_frame_equal(load_dataset(out), load_dataset(reference))
    pd.testing.assert_frame_equal(load_failures(out), load_failures(reference))
    assert load_manifest(out)["complete"]


# --- multi-start (issue 31) -----------------------------------------------------------
def test_rows_and_manifest_record_the_winning_start_and_the_spread(reference):
    first = load_dataset(reference).query("node == 0")
    from expert.multistart import START_NAMES

    assert set(first["start"]) <= {*START_NAMES, "fallback"}
    assert (first["cost_spread"] >= 0).all() and (first["starts_run"] >= 1).all()
    m = load_manifest(reference)
    assert m["spec"]["starts"] == list(DatasetSpec(n=1, eps=0.2).starts) and m["spec"]["ocp_version"] >= 2
    s = m["starts"]
    assert s["trajectories"] == len(first) and sum(s["won_by"].values()) == len(first)
    assert s["won_by"] == first["start"].value_counts().to_dict()


def test_resuming_with_other_starts_or_another_early_stop_is_refused(reference):
    for kw in (dict(starts="single"), dict(starts="nearest,cold"), dict(agree=None), dict(min_starts=2)):
        with pytest.raises(ValueError, match="different dataset"):
            generate(_spec(**kw), reference, workers=1, progress=False)


def test_the_cli_takes_the_starts_and_the_early_stop_into_the_spec(tmp_path, capsys):
    base = ["--n", "24", "--eps", "0.2", "--seed", "7", "--K", "21", "--out", str(tmp_path / "d")]
    with pytest.raises(SystemExit) as exc:
        main([*base, "--starts", "nearest,magic"])
    assert exc.value.code == 2 and "starts" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([*base, "--agree", "often"])
    assert exc.value.code == 2 and "--agree" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
    spec = _spec(starts="nearest,cold", agree=None, min_starts=2)
    assert spec.starts == ("nearest", "cold") and spec.agree is None and spec.min_starts == 2
    assert DatasetSpec.from_json(spec.to_json()) == spec


def test_a_manifest_from_before_multi_start_reads_as_the_single_start():
    old = _spec().to_json()
    for key in ("starts", "agree", "min_starts", "ocp_version"):
        del old[key]
    spec = DatasetSpec.from_json(old)
    assert spec.starts == ("nearest",) and spec.agree is None and spec.min_starts == 1
