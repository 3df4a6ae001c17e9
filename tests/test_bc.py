"""Behaviour cloning learns a controller from state-control pairs."""

import numpy as np
import pandas as pd
import pytest
import torch

from evaluate.registry import shipped_gcnet
from policies.cascaded_pd import CascadedPD
from policies.gcnet import GCNetPolicy, load_gcnet, save_gcnet
from quad2d_env import PAPER_INITIAL_BOX
from quad2d_env.dynamics import STATE_NAMES
from train.bc import BCConfig, mae_by_split, train_gcnet_bc


def _pairs(n, seed):
    """A generated dataset: states from the paper's box labelled by a smooth controller."""
    rng = np.random.default_rng(seed)
    box = np.asarray(PAPER_INITIAL_BOX)
    x = rng.uniform(box[:, 0], box[:, 1], (n, 6)) * 0.3
    u = CascadedPD(kp=0.3, kd=0.8, k_theta=5.0, k_q=2.0)(x)
    frame = pd.DataFrame(x, columns=list(STATE_NAMES))
    frame["u1"], frame["u2"] = u[:, 0], u[:, 1]
    return frame


@pytest.fixture(scope="module")
def splits():
    return {"train": _pairs(4000, 0), "val": _pairs(500, 1), "test": _pairs(500, 2)}


def test_training_reduces_the_loss(splits):
    model, history, report = train_gcnet_bc(
        splits, BCConfig(epochs=15, lr=3e-3, hidden=(32, 32), seed=0), progress=False
    )
    assert history.epoch.iloc[0] == 0  # the untrained network
    assert history.val_mse.iloc[-1] < 0.2 * history.val_mse.iloc[0]
    assert history.train_loss.iloc[-1] < 0.2 * history.train_loss.iloc[0]
    assert list(report.split) == ["train", "val", "test"]
    assert (report[["mae_u1", "mae_u2"]] < 0.1).all().all()


def test_training_is_deterministic_for_a_seed(splits):
    a = train_gcnet_bc(splits, BCConfig(epochs=1, hidden=(16,), seed=3), progress=False)[0]
    b = train_gcnet_bc(splits, BCConfig(epochs=1, hidden=(16,), seed=3), progress=False)[0]
    for (ka, va), (_, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(va, vb), ka


def test_trained_model_reloads_to_identical_outputs(splits, tmp_path):
    model, _, report = train_gcnet_bc(
        splits, BCConfig(epochs=1, hidden=(16, 16)), metadata={"eps": 0.2}, progress=False
    )
    save_gcnet(model, tmp_path / "bc")
    loaded = load_gcnet(tmp_path / "bc")
    obs = splits["test"][list(STATE_NAMES)].to_numpy()
    np.testing.assert_array_equal(GCNetPolicy(loaded).act(obs), GCNetPolicy(model).act(obs))
    pd.testing.assert_frame_equal(mae_by_split(loaded, splits), report)


def test_early_stopping_keeps_the_best_epoch(splits):
    model, history, report = train_gcnet_bc(
        splits, BCConfig(epochs=40, patience=1, lr=0.05, hidden=(16,)), progress=False
    )
    assert len(history) < 41
    val_mae = report.set_index("split").loc["val", ["mae_u1", "mae_u2"]].to_numpy()
    best = history.loc[history.val_mse.idxmin(), ["val_mae_u1", "val_mae_u2"]].to_numpy(float)
    np.testing.assert_allclose(val_mae, best, rtol=1e-5)


def test_bf16_training_learns_as_fp32_does_and_keeps_float32_weights(splits):
    runs = {
        p: train_gcnet_bc(splits, BCConfig(epochs=15, lr=3e-3, hidden=(32, 32), seed=0, precision=p), progress=False)
        for p in ("fp32", "bf16")
    }
    model, history, report = runs["bf16"]
    assert all(p.dtype == torch.float32 for p in model.mlp.parameters())
    assert history.val_mse.iloc[-1] < 0.2 * history.val_mse.iloc[0]
    fp32_mae = runs["fp32"][2].set_index("split").loc["test"]
    bf16_mae = report.set_index("split").loc["test"]
    assert (bf16_mae[["mae_u1", "mae_u2"]] < 2 * fp32_mae[["mae_u1", "mae_u2"]]).all()
    a = train_gcnet_bc(splits, BCConfig(epochs=1, hidden=(16,), seed=3, precision="bf16"), progress=False)[0]
    b = train_gcnet_bc(splits, BCConfig(epochs=1, hidden=(16,), seed=3, precision="bf16"), progress=False)[0]
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k  # the same seed, the same network


def test_flushing_denormals_trains_the_same_network_for_a_seed(splits):
    a = train_gcnet_bc(splits, BCConfig(epochs=1, hidden=(16,), seed=3, flush_denormal=True), progress=False)[0]
    b = train_gcnet_bc(splits, BCConfig(epochs=1, hidden=(16,), seed=3, flush_denormal=True), progress=False)[0]
    assert (torch.tensor([1e-40]) * 1.0).item() == 0.0  # denormals now compute as zero
    torch.set_flush_denormal(False)  # the process-wide mode the option sets, back as the other tests expect
    assert (torch.tensor([1e-40]) * 1.0).item() > 0.0
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k


def test_a_checkpoint_from_before_a_new_setting_resumes_with_its_default(splits, tmp_path):
    ckpt = tmp_path / "run.checkpoint.pt"
    config = BCConfig(epochs=2, hidden=(16,), seed=1)

    def crash(row):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_gcnet_bc(splits, config, progress=False, checkpoint=ckpt, on_epoch=crash)
    old = torch.load(ckpt, weights_only=False)
    del old["config"]["precision"]  # as written before BCConfig.precision existed
    torch.save(old, ckpt)
    history = train_gcnet_bc(splits, config, progress=False, checkpoint=ckpt)[1]
    assert history.epoch.tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="other settings"):
        torch.save(old, ckpt)
        train_gcnet_bc(
            splits, BCConfig(epochs=2, hidden=(16,), seed=1, precision="bf16"), progress=False, checkpoint=ckpt
        )


def test_bad_training_input_is_refused(splits):
    with pytest.raises(ValueError, match="precision"):
        BCConfig(precision="fp8")
    with pytest.raises(ValueError, match="schedule"):
        BCConfig(schedule="warp")
    with pytest.raises(ValueError, match="missing columns"):
        train_gcnet_bc({"train": splits["train"].drop(columns="u2"), "val": splits["val"]}, progress=False)
    bad = splits["train"].copy()
    bad.loc[3, "theta"] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        train_gcnet_bc({"train": bad, "val": splits["val"]}, progress=False)


def test_a_killed_training_run_resumes_to_the_same_network(splits, tmp_path):
    config = BCConfig(epochs=4, hidden=(16,), seed=5, schedule="cosine")
    whole = train_gcnet_bc(splits, config, progress=False)[0]

    def crash(row):
        if row["epoch"] == 2:
            raise KeyboardInterrupt

    ckpt = tmp_path / "not-yet" / "run.checkpoint.pt"  # its folder is made when needed
    with pytest.raises(KeyboardInterrupt):
        train_gcnet_bc(splits, config, progress=False, checkpoint=ckpt, on_epoch=crash)
    resumed, history, _ = train_gcnet_bc(splits, config, progress=False, checkpoint=ckpt)
    assert history.epoch.tolist() == [0, 1, 2, 3, 4]
    for (k, a), (_, b) in zip(whole.state_dict().items(), resumed.state_dict().items()):
        assert torch.equal(a, b), k


def test_a_checkpoint_of_other_settings_is_refused(splits, tmp_path):
    ckpt = tmp_path / "run.checkpoint.pt"
    train_gcnet_bc(splits, BCConfig(epochs=1, hidden=(16,)), progress=False, checkpoint=ckpt)
    with pytest.raises(ValueError, match="other settings"):
        train_gcnet_bc(splits, BCConfig(epochs=2, hidden=(16,)), progress=False, checkpoint=ckpt)


def test_l1_training_lowers_the_mean_absolute_error_it_optimises(splits):
    model, history, report = train_gcnet_bc(
        splits, BCConfig(epochs=10, lr=3e-3, loss="l1", hidden=(32, 32)), progress=False
    )
    assert history.val_loss.iloc[-1] < 0.3 * history.val_loss.iloc[0]
    mae = report.set_index("split").loc["val", ["mae_u1", "mae_u2"]].mean()
    assert mae == pytest.approx(history.val_loss.min(), rel=1e-4)  # the best epoch is kept


def test_fine_tuning_starts_from_the_given_network_and_keeps_its_normalisation(splits):
    first = train_gcnet_bc(splits, BCConfig(epochs=3, lr=3e-3, hidden=(32,)), progress=False)[0]
    mean = first.input_mean.clone()
    tuned, history, _ = train_gcnet_bc(
        {"train": splits["val"], "val": splits["test"]},
        BCConfig(epochs=1, lr=1e-4, hidden=(32,)),
        init=first,
        progress=False,
    )
    assert torch.equal(tuned.input_mean, mean)
    first_asinh = train_gcnet_bc(splits, BCConfig(epochs=1, hidden=(16,), asinh_scales=(1.0,) * 6), progress=False)[0]
    tuned = train_gcnet_bc(
        splits,
        BCConfig(epochs=1),
        {"bc": {"hidden": [100, 100, 100], "asinh_scales": []}},
        init=first_asinh,
        progress=False,
    )[0]
    assert tuned.config.metadata["bc"]["hidden"] == [16]  # the record names what was trained
    assert tuned.config.metadata["bc"]["asinh_scales"] == [1.0] * 6
    fresh = train_gcnet_bc(splits, BCConfig(epochs=1, hidden=(32,)), progress=False)[1]
    assert history.val_mse.iloc[0] < fresh.val_mse.iloc[0]  # epoch 0 is the given network, not a random one


def test_training_command_combines_datasets_and_reports_each(tmp_path):
    import json as _json

    from expert.dataset import DatasetSpec, generate
    from train.bc import main

    near = ((-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0), (-0.3, 0.3), (-1.0, 1.0))
    for name, box in (("box", PAPER_INITIAL_BOX), ("near", near)):
        generate(
            DatasetSpec(n=10, eps=0.2, seed=3, K=21, shard_size=5, library_size=0, box=box),
            tmp_path / name,
            workers=1,
            progress=False,
            log=lambda m: None,
        )
    report = main(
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
    assert report.split.tolist() == ["train", "val", "test", "test:near"]
    assert (report.pairs == [8 * 20, 1 * 20, 1 * 20, 1 * 20]).all()  # 20 pairs: 21 nodes less the final one
    meta = _json.loads((tmp_path / "net.json").read_text())["metadata"]
    assert meta["extra_datasets"][0]["dataset"] == str(tmp_path / "near")
    assert not (tmp_path / "net.checkpoint.pt").exists()  # removed once the model is saved


def test_training_with_asinh_features_learns_and_saves_them(splits, tmp_path):
    scales = (0.1, 0.1, 0.1, 0.1, 0.05, 0.5)
    model, history, _ = train_gcnet_bc(
        splits, BCConfig(epochs=15, lr=3e-3, hidden=(32, 32), asinh_scales=scales), progress=False
    )
    assert model.config.asinh_scales == scales and model.mlp[0].in_features == 12
    assert history.val_mse.iloc[-1] < 0.2 * history.val_mse.iloc[0]
    save_gcnet(model, tmp_path / "net")
    obs = splits["test"][list(STATE_NAMES)].to_numpy()
    np.testing.assert_array_equal(GCNetPolicy(load_gcnet(tmp_path / "net")).act(obs), GCNetPolicy(model).act(obs))


def test_fine_tuning_with_new_asinh_features_starts_from_the_same_function(splits):
    from policies.gcnet import add_asinh_features

    first = train_gcnet_bc(splits, BCConfig(epochs=3, lr=3e-3, hidden=(32,)), progress=False)[0]
    states = splits["train"][list(STATE_NAMES)].to_numpy()
    wide = add_asinh_features(first, (0.1, 0.1, 0.1, 0.1, 0.05, 0.5), states)
    obs = splits["test"][list(STATE_NAMES)].to_numpy()
    np.testing.assert_allclose(GCNetPolicy(wide).act(obs), GCNetPolicy(first).act(obs), atol=1e-12)
    tuned, history, _ = train_gcnet_bc(
        {"train": splits["val"], "val": splits["test"]},
        BCConfig(epochs=2, lr=1e-3, hidden=(32,)),
        init=wide,
        progress=False,
    )
    assert tuned.mlp[0].weight[:, 6:].abs().max() > 0  # the new features are learnt
    assert history.val_mse.iloc[-1] < history.val_mse.iloc[0]
    with pytest.raises(ValueError, match="already has asinh"):
        add_asinh_features(wide, (1.0,) * 6, states)


def test_widening_a_network_keeps_its_function_and_fine_tuning_uses_the_new_units(splits):
    from policies.gcnet import widen_gcnet

    first = train_gcnet_bc(splits, BCConfig(epochs=3, lr=3e-3, hidden=(16, 16)), progress=False)[0]
    torch.manual_seed(5)
    wide = widen_gcnet(first, (32, 24), seed=1)
    drawn = torch.rand(1)
    torch.manual_seed(5)
    assert torch.equal(drawn, torch.rand(1))  # seeded on its own: the caller's generator is untouched
    assert [m.out_features for m in wide.mlp if isinstance(m, torch.nn.Linear)] == [32, 24, 2]
    obs = splits["test"][list(STATE_NAMES)].to_numpy()
    np.testing.assert_array_equal(GCNetPolicy(wide).act(obs), GCNetPolicy(first).act(obs))
    tuned, history, _ = train_gcnet_bc(
        {"train": splits["val"], "val": splits["test"]},
        BCConfig(epochs=2, lr=1e-3, hidden=(32, 24)),
        init=wide,
        progress=False,
    )
    assert tuned.mlp[-1].weight[:, 16:].abs().max() > 0  # the new units now reach the outputs
    assert history.val_mse.iloc[-1] < history.val_mse.iloc[0]
    for bad in ((8, 16), (32,), (32, 24, 8)):
        with pytest.raises(ValueError, match="no narrower"):
            widen_gcnet(first, bad)


def _labels_table(tmp_path):
    """A train.gcnet_dagger labels table: two rounds, one failed solve."""
    states = _pairs(6, 4)
    table = states[list(STATE_NAMES)].assign(
        round=[1, 1, 1, 2, 2, 2],
        solved=[True, False, True, True, True, True],
        cause="",
        fresh_u1=states["u1"].where([True, False, True, True, True, True]),
        fresh_u2=states["u2"],
    )
    path = tmp_path / "run.labels.parquet"
    table.to_parquet(path)
    return table, path


def test_dagger_pairs_keep_only_solved_states_of_the_rounds_asked_for(tmp_path):
    from train.bc import dagger_pairs

    table, _ = _labels_table(tmp_path)
    assert len(dagger_pairs(table)) == 5 and len(dagger_pairs(table, rounds=1)) == 2
    assert np.isfinite(dagger_pairs(table)[["u1", "u2"]].to_numpy()).all()  # the failed solve is not a label
    with pytest.raises(ValueError, match="fresh_u1"):
        dagger_pairs(table.drop(columns="fresh_u1"))


def test_training_command_widens_its_init_and_adds_dagger_labels(tmp_path):
    import json as _json

    from expert.dataset import DatasetSpec, generate
    from train.bc import main

    generate(
        DatasetSpec(n=10, eps=0.2, seed=3, K=21, shard_size=5, library_size=0),
        tmp_path / "box",
        workers=1,
        progress=False,
        log=lambda m: None,
    )
    _, labels = _labels_table(tmp_path)
    main(["--data", str(tmp_path / "box"), "--out", str(tmp_path / "small"), "--epochs", "1", "--hidden", "8"])
    main(
        [
            "--data",
            str(tmp_path / "box"),
            "--out",
            str(tmp_path / "wide"),
            "--epochs",
            "1",
            "--hidden",
            "12",
            "--init",
            str(tmp_path / "small"),
            "--dagger-labels",
            str(labels),
            "--dagger-rounds",
            "1",
            "--label-weight",
            "3",
        ]
    )
    meta = _json.loads((tmp_path / "wide.json").read_text())
    assert meta["config"]["hidden"] == [12] and meta["metadata"]["bc"]["hidden"] == [12]
    assert meta["metadata"]["dagger_labels"] == {"path": str(labels), "rounds": 1, "weight": 3, "labels": 2}
    assert meta["metadata"]["init"]["path"] == str(tmp_path / "small")
    with pytest.raises(SystemExit):
        main(["--data", str(tmp_path / "box"), "--out", str(tmp_path / "x"), "--label-weight", "2"])
    with pytest.raises(SystemExit):
        main(["--data", str(tmp_path / "box"), "--out", str(tmp_path / "x"), "--dagger-labels", str(tmp_path / "no")])


def test_training_command_takes_the_labels_of_several_dagger_runs(tmp_path, capsys):
    import json as _json
    import shutil

    from expert.dataset import DatasetSpec, generate
    from train.bc import main

    generate(
        DatasetSpec(n=10, eps=0.2, seed=3, K=21, shard_size=5, library_size=0),
        tmp_path / "box",
        workers=1,
        progress=False,
        log=lambda m: None,
    )
    _, first = _labels_table(tmp_path)
    second = tmp_path / "other.labels.parquet"
    shutil.copy(first, second)
    main(
        [
            "--data",
            str(tmp_path / "box"),
            "--out",
            str(tmp_path / "both"),
            "--epochs",
            "1",
            "--hidden",
            "8",
            "--dagger-labels",
            str(first),
            str(second),
            "--dagger-rounds",
            "1",
        ]
    )
    meta = _json.loads((tmp_path / "both.json").read_text())["metadata"]
    assert meta["dagger_labels"] == {
        "paths": [str(first), str(second)],
        "labels_per_file": [2, 2],
        "rounds": 1,
        "weight": 1,
        "labels": 4,
    }
    with pytest.raises(SystemExit):
        main(
            [
                "--data",
                str(tmp_path / "box"),
                "--out",
                str(tmp_path / "x"),
                "--dagger-labels",
                str(first),
                str(tmp_path / "missing.parquet"),
            ]
        )
    assert "no labels file at " + str(tmp_path / "missing.parquet") in capsys.readouterr().err


# The command's refusals: each on a tiny real dataset (K = 21), nothing written when refused.
@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    from expert.dataset import DatasetSpec, generate

    root = tmp_path_factory.mktemp("datasets")
    for name, seed in (("a", 3), ("b", 4)):
        generate(
            DatasetSpec(n=10, eps=0.2, seed=seed, K=21, shard_size=5, library_size=0),
            root / name,
            workers=1,
            progress=False,
            log=lambda m: None,
        )
    return root


def _bc(*args):
    from train.bc import main

    return main([str(a) for a in args])


def _refused(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        _bc(*args)
    assert exc.value.code == 2
    return capsys.readouterr().err


def _meta(path):
    import json as _json

    return _json.loads(path.with_name(path.name + ".json").read_text())["metadata"]


def test_resume_on_other_data_is_refused_and_restart_starts_afresh(datasets, tmp_path, capsys):
    from train.bc import data_key, load_splits

    out = tmp_path / "net"
    splits_a, manifest_a = load_splits(datasets / "a")
    first_epoch = []

    def killed(row):  # the run dies after its first epoch, leaving the checkpoint
        first_epoch.append(row)
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        train_gcnet_bc(
            splits_a,
            BCConfig(epochs=3, hidden=(8,)),
            progress=False,
            on_epoch=killed,
            checkpoint=tmp_path / "net.checkpoint.pt",
            data=data_key([manifest_a], [], {"dagger_rounds": None, "label_weight": 1}),
        )
    err = _refused(capsys, "--data", datasets / "b", "--out", out, "--epochs", 3, "--hidden", 8)
    assert "trained on other data" in err and "--restart" in err and not (tmp_path / "net.json").exists()
    _bc("--data", datasets / "a", "--out", out, "--epochs", 3, "--hidden", 8)  # the same data resumes
    history = pd.read_csv(tmp_path / "net.history.csv")
    assert history.epoch.tolist() == [0, 1, 2, 3]
    assert history.train_loss.iloc[1] == pytest.approx(first_epoch[0]["train_loss"], rel=1e-12)
    assert _meta(out)["dataset"] == str(datasets / "a") and len(_meta(out)["data_sha256"]) == 64
    with pytest.raises(RuntimeError, match="killed"):  # again, then rerun on b with --restart
        train_gcnet_bc(
            splits_a,
            BCConfig(epochs=3, hidden=(8,)),
            progress=False,
            on_epoch=killed,
            checkpoint=tmp_path / "other.checkpoint.pt",
            data="a-key",
        )
    _bc("--data", datasets / "b", "--out", tmp_path / "other", "--epochs", 1, "--hidden", 8, "--restart")
    assert pd.read_csv(tmp_path / "other.history.csv").epoch.tolist() == [0, 1]
    assert _meta(tmp_path / "other")["dataset"] == str(datasets / "b")


def test_incomplete_dataset_is_refused_unless_allow_incomplete_which_records_the_true_counts(
    datasets, tmp_path, capsys
):
    import json as _json
    import shutil

    lost = tmp_path / "lost"
    shutil.copytree(datasets / "a", lost)
    (lost / "shards" / "shard-00001.parquet").unlink()
    err = _refused(capsys, "--data", lost, "--out", tmp_path / "net", "--epochs", 1, "--hidden", 8)
    assert "--data" in err and "1 of its 2 shards are missing" in err and "--allow-incomplete" in err
    assert not list(tmp_path.glob("net*"))
    stopped = tmp_path / "stopped"
    shutil.copytree(datasets / "a", stopped)
    manifest = _json.loads((stopped / "manifest.json").read_text())
    (stopped / "manifest.json").write_text(_json.dumps({**manifest, "complete": False}))
    assert "complete: false" in _refused(capsys, "--data", stopped, "--out", tmp_path / "net", "--epochs", 1)
    _bc("--data", lost, "--out", tmp_path / "net", "--epochs", 1, "--hidden", 8, "--allow-incomplete")
    meta = _meta(tmp_path / "net")
    assert meta["trajectories"]["trajectories_done"] == 5 and meta["trajectories"]["shards_done"] == 1
    assert meta["trajectories"]["rows"] == 5 * 21 and "shards are missing" in meta["incomplete_datasets"][str(lost)][0]


def test_existing_model_at_out_is_refused_unless_overwrite_and_files_keep_the_usual_mode(datasets, tmp_path, capsys):
    import os
    import stat

    out = tmp_path / "net"
    old = os.umask(0o022)
    try:
        _bc("--data", datasets / "a", "--out", out, "--epochs", 1, "--hidden", 8)
        before = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
        err = _refused(capsys, "--data", datasets / "a", "--out", out, "--epochs", 1, "--hidden", 8)
        assert "--out" in err and "--overwrite" in err
        assert {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()} == before
        _bc("--data", datasets / "a", "--out", out, "--epochs", 1, "--hidden", 8, "--overwrite")
    finally:
        os.umask(old)
    for name in ("net.safetensors", "net.json", "net.history.csv", "net.mae.csv"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name


def test_fine_tuning_a_network_of_another_eps_is_refused_unless_allow_mixed_eps(datasets, tmp_path, capsys):
    from policies.gcnet import GCNet, GCNetConfig

    other = GCNet(GCNetConfig(hidden=(8,), metadata={"eps": 0.5}))
    save_gcnet(other, tmp_path / "eps0.5")
    err = _refused(
        capsys, "--data", datasets / "a", "--init", tmp_path / "eps0.5", "--out", tmp_path / "net", "--epochs", 1
    )
    assert "eps = 0.5" in err and "eps = 0.2" in err and "--allow-mixed-eps" in err
    assert not list(tmp_path.glob("net*"))
    _bc(
        "--data",
        datasets / "a",
        "--init",
        tmp_path / "eps0.5",
        "--out",
        tmp_path / "net",
        "--epochs",
        1,
        "--allow-mixed-eps",
    )
    assert _meta(tmp_path / "net")["mixed_eps"] == {"init": 0.5, "data": 0.2}


def test_datasets_of_different_eps_are_refused_even_when_one_manifest_lacks_eps(datasets, tmp_path, capsys):
    # sorted() of {0.2, None} raised a TypeError where the refusal was to be printed
    import json as _json
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(datasets / "a", bare)
    manifest = _json.loads((bare / "manifest.json").read_text())
    manifest.pop("eps", None)
    (bare / "manifest.json").write_text(_json.dumps(manifest))
    err = _refused(capsys, "--data", datasets / "a", bare, "--out", tmp_path / "net", "--epochs", 1)
    assert "different eps [0.2, None]" in err and "Traceback" not in err
    assert not list(tmp_path.glob("net*"))


@pytest.mark.parametrize(
    "args, phrase",
    [
        (["--epochs", "0"], "--epochs must be >= 1, got 0"),
        (["--lr", "nan"], "--lr must be a positive number, got nan"),
        (["--lr=-1e-3"], "--lr must be a positive number"),
        (["--batch-size", "0"], "--batch-size must be >= 1"),
        (["--threads", "0"], "--threads must be >= 1"),
        (["--patience", "-1"], "--patience must be >= 0"),
        (["--hidden", "0"], "--hidden widths must be >= 1"),
        (["--init", "{tmp}/nowhere"], "--init: G&CNet file missing"),
        (["--data", "{tmp}/nowhere"], "--data: no expert dataset at"),
        (["--out", "{tmp}"], "is a directory"),
    ],
)
def test_user_errors_are_argparse_errors_naming_the_option(datasets, tmp_path, capsys, args, phrase):
    args = [a.format(tmp=tmp_path) for a in args]
    base = {"--data": str(datasets / "a"), "--out": str(tmp_path / "net")}
    for opt in list(base):
        if opt in args:
            base.pop(opt)
    err = _refused(capsys, *[x for kv in base.items() for x in kv], "--hidden", "8", *args)
    assert phrase in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())


def test_empty_split_of_a_tiny_dataset_writes_its_mae_as_json_null(tmp_path):
    import json as _json

    from expert.dataset import DatasetSpec, generate

    generate(
        DatasetSpec(n=2, eps=0.2, seed=3, K=21, shard_size=5, library_size=0),
        tmp_path / "tiny",
        workers=1,
        progress=False,
        log=lambda m: None,
    )
    _bc("--data", tmp_path / "tiny", "--out", tmp_path / "net", "--epochs", 1, "--hidden", 8)
    text = (tmp_path / "net.json").read_text()
    assert "NaN" not in text
    mae = {row["split"]: row for row in _json.loads(text)["metadata"]["mae"]}
    assert mae["val"]["pairs"] == 0 and mae["val"]["mae_u1"] is None and mae["train"]["mae_u1"] is not None


# The goal-conditioned G&CNet (consecutive manoeuvres): the velocity to arrive with is an input.
@pytest.fixture(scope="module")
def goal_dataset(tmp_path_factory):
    from expert.dataset import DatasetSpec, generate

    out = tmp_path_factory.mktemp("goal") / "fv"
    generate(
        DatasetSpec(
            n=10, eps=0.2, seed=5, K=21, shard_size=5, library_size=0, final_speed=(0.5, 2.0), free_attitude=True
        ),
        out,
        workers=1,
        progress=False,
        log=lambda m: None,
    )
    return out


def test_goal_inputs_added_to_a_state_network_leave_its_controls_unchanged():
    from policies.gcnet import add_goal_inputs, input_names

    model = load_gcnet(shipped_gcnet(0.2))
    goal = add_goal_inputs(model, np.random.default_rng(0).uniform(-3, 3, (200, 2)))
    x = np.random.default_rng(1).normal(size=(50, 6))
    v = np.random.default_rng(2).uniform(-3, 3, (50, 2))
    np.testing.assert_array_equal(GCNetPolicy(goal).act(np.hstack([x, v])), GCNetPolicy(model).act(x))
    assert input_names(goal.config)[-2:] == ("vx_f", "vz_f") and sum(p.numel() for p in goal.parameters()) <= 25_000


def test_goal_training_reads_the_final_velocity_and_a_rest_dataset_gives_goal_zero(goal_dataset, datasets, tmp_path):
    out = tmp_path / "goal"
    _bc(
        "--data",
        goal_dataset,
        datasets / "a",
        "--goal",
        "--init",
        shipped_gcnet(0.2),
        "--out",
        out,
        "--epochs",
        1,
        "--hold-labels",
        "--hold-synthetic",
        20,
    )
    policy = GCNetPolicy.load(out)
    assert policy.config.inputs == 8 and policy.config.metadata["bc"]["goal"] is True
    assert policy.act(np.zeros(8)).shape == (2,)
    with pytest.raises(ValueError, match=r"shape \(8,\)"):
        policy.act(np.zeros(6))


def test_goal_training_refuses_dagger_labels(datasets, tmp_path, capsys):
    labels = tmp_path / "labels.parquet"
    pd.DataFrame({"x": [0.0]}).to_parquet(labels)
    err = _refused(capsys, "--data", datasets / "a", "--goal", "--out", tmp_path / "x", "--dagger-labels", labels)
    assert "--goal with --dagger-labels" in err and list(tmp_path.iterdir()) == [labels]


def test_data_weight_repeats_each_datasets_training_split(goal_dataset, datasets, tmp_path, monkeypatch):
    import train.bc as bc

    seen = {}
    real = bc.train_gcnet_bc

    def spy(splits, *a, **k):
        seen["train"] = len(splits["train"])
        return real(splits, *a, **k)

    monkeypatch.setattr(bc, "train_gcnet_bc", spy)
    sizes = {}
    for weight in ([1, 1], [3, 1]):
        out = tmp_path / f"w{weight[0]}"
        _bc(
            "--data",
            goal_dataset,
            datasets / "a",
            "--goal",
            "--out",
            out,
            "--epochs",
            1,
            "--hidden",
            8,
            "--data-weight",
            *weight,
        )
        sizes[weight[0]] = seen["train"]
    goal_train = len(bc.load_splits(goal_dataset)[0]["train"])
    assert sizes[3] - sizes[1] == 2 * goal_train
    assert GCNetPolicy.load(tmp_path / "w3").config.metadata["data_weight"] == [3, 1]


def test_data_weight_needs_one_weight_per_dataset(datasets, tmp_path, capsys):
    err = _refused(capsys, "--data", datasets / "a", "--out", tmp_path / "x", "--data-weight", 2, 2)
    assert "one integer >= 1 per --data folder" in err
