"""DAgger for the G&CNet: the states it flies through are labelled by the real expert and trained on."""

import json

import numpy as np
import pandas as pd
import pytest

from evaluate.registry import shipped_gcnet
from evaluate.rollout import Flights
from expert.dataset import DatasetSpec, generate
from policies.gcnet import load_gcnet
from train.bc import BCConfig
from train.gcnet_dagger import GCNetDAggerConfig, round_seed, run_dagger, visited_states

TINY_BC = BCConfig(epochs=1, batch_size=64, lr=1e-4, loss="l1")


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("dagger_data")
    generate(
        DatasetSpec(n=20, eps=0.2, K=21, shard_size=10, library_size=0),
        out,
        workers=1,
        progress=False,
        log=lambda m: None,
    )
    return out


def test_the_labelled_states_are_the_last_seconds_of_each_flight_relative_to_its_target():
    states = np.arange(2 * 11 * 6, dtype=float).reshape(2, 11, 6)
    flights = Flights(
        t=np.arange(11) * 0.02,
        states=states,
        controls=np.zeros((2, 10, 2)),
        targets=np.array([[1.0, 2.0], [0.0, 0.0]]),
        arrived=np.array([True, True]),
        failed=np.array([False, False]),
        end=np.array([10, 4]),
        held=np.array([True, True]),
        arrival_time=np.array([0.2, 0.08]),
    )
    asked = visited_states(flights, dt=0.02, last=0.1, every=2)
    assert asked[asked.flight == 0]["step"].tolist() == [5, 7, 9]  # the final sample (10) is not acted on
    assert asked[asked.flight == 1]["step"].tolist() == [1, 3]  # a short flight: all of it
    row = asked.iloc[0]
    np.testing.assert_allclose(row[["x", "z", "vx"]].to_numpy(float), states[0, 5, :3] - [1.0, 2.0, 0.0])
    whole = visited_states(flights, dt=0.02, last=0.0, every=1)
    assert len(whole) == 10 + 4


def test_round_flights_never_reuse_the_evaluation_seeds():
    seeds = {round_seed(s, r) for s in range(5) for r in range(1, 20)}
    assert not seeds & {0, 1, 7} and len(seeds) == 5 * 19


@pytest.mark.slow
def test_dagger_labels_flown_states_with_the_expert_and_fine_tunes_on_them(tiny_dataset, tmp_path):
    out = tmp_path / "net"
    dagger = GCNetDAggerConfig(rounds=1, starts=3, last=0.3, label_every=5, dataset_rows=50, label_weight=2, workers=1)
    rounds = run_dagger([tiny_dataset], shipped_gcnet(0.2), out, TINY_BC, dagger, progress=False)
    labels = pd.read_parquet(tmp_path / "net.labels.parquet")
    assert len(rounds) == 1 and rounds.iloc[0]["states asked"] == len(labels) > 0
    solved = labels[labels.solved]
    assert len(solved) > 0 and solved[["fresh_u1", "fresh_u2"]].apply(lambda c: c.between(0, 1)).all().all()
    assert (labels.loc[~labels.solved, "cause"] != "").all()  # a failed solve says why, and is not trained on
    model = load_gcnet(out)
    assert model.config.metadata["dagger"]["labels"] == len(solved)
    shipped = load_gcnet(shipped_gcnet(0.2))
    assert any(
        not np.array_equal(a.detach().numpy(), b.detach().numpy())
        for a, b in zip(model.parameters(), shipped.parameters())
    )

    # The same command with more rounds goes on from round 1, asking nothing again about it.
    longer = run_dagger(
        [tiny_dataset],
        shipped_gcnet(0.2),
        out,
        TINY_BC,
        GCNetDAggerConfig(**{**dagger.__dict__, "rounds": 2}),
        progress=False,
    )
    again = pd.read_parquet(tmp_path / "net.labels.parquet")
    assert longer["round"].tolist() == [1, 2]
    pd.testing.assert_frame_equal(again[again["round"] == 1].reset_index(drop=True), labels)
    # Every round traces back to the network the run started from and to the data, as train.bc's models do.
    start = shipped.config.metadata
    for r in (1, 2):
        meta = load_gcnet(tmp_path / f"net.round{r}").config.metadata
        assert meta["init"]["command"] == start["command"] and meta["init"]["init"] == start.get("init")
        assert meta["trajectories"]["trajectories_solved"] == 20 and meta["dagger"]["round"] == r
    with pytest.raises(ValueError, match="already has 2 rounds"):
        run_dagger([tiny_dataset], shipped_gcnet(0.2), out, TINY_BC, dagger, progress=False)
    with pytest.raises(ValueError, match="another run's settings"):
        run_dagger(
            [tiny_dataset],
            shipped_gcnet(0.2),
            out,
            TINY_BC,
            GCNetDAggerConfig(**{**dagger.__dict__, "label_weight": 3}),
            progress=False,
        )


def test_a_new_run_reuses_an_earlier_runs_labels_for_the_states_it_asked_too(tiny_dataset, tmp_path, monkeypatch):
    import train.gcnet_dagger as gd

    dagger = GCNetDAggerConfig(rounds=1, starts=2, last=0.2, label_every=5, dataset_rows=40, label_weight=2, workers=1)
    run_dagger([tiny_dataset], shipped_gcnet(0.2), tmp_path / "a", TINY_BC, dagger, progress=False)
    first = pd.read_parquet(tmp_path / "a.labels.parquet")

    def no_solves(*args, **kwargs):
        raise AssertionError("the expert was asked again about states it had answered")

    monkeypatch.setattr(gd, "solve_states", no_solves)
    other = GCNetDAggerConfig(**{**dagger.__dict__, "label_weight": 4})  # other fine-tune settings, same flights
    run_dagger([tiny_dataset], shipped_gcnet(0.2), tmp_path / "b", TINY_BC, other, progress=False, reuse=first)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "b.labels.parquet"), first)


def test_an_earlier_runs_labels_join_every_fine_tune_and_are_part_of_the_settings(tiny_dataset, tmp_path):
    dagger = GCNetDAggerConfig(rounds=1, starts=2, last=0.2, label_every=5, dataset_rows=40, label_weight=2, workers=1)
    run_dagger([tiny_dataset], shipped_gcnet(0.2), tmp_path / "a", TINY_BC, dagger, progress=False)
    first_path = tmp_path / "a.labels.parquet"
    first = pd.read_parquet(first_path)
    solved = int(first["solved"].sum())
    assert solved > 0
    # The same flights again (answers reused), now with run a's labels kept as well: each label counted twice.
    rounds = run_dagger(
        [tiny_dataset],
        shipped_gcnet(0.2),
        tmp_path / "b",
        TINY_BC,
        dagger,
        progress=False,
        reuse=first,
        prior=(first_path, None),
    )
    meta = load_gcnet(tmp_path / "b").config.metadata
    assert meta["dagger"]["labels"] == rounds.iloc[0]["labels so far"] == 2 * solved
    assert meta["dagger_labels"] == {"path": str(first_path), "rounds": None, "pairs": solved}
    with pytest.raises(ValueError, match="another run's settings"):  # resuming without them is another run
        run_dagger([tiny_dataset], shipped_gcnet(0.2), tmp_path / "b", TINY_BC, dagger, progress=False)


def test_the_labels_of_several_earlier_runs_all_join_every_fine_tune(tiny_dataset, tmp_path):
    import shutil

    dagger = GCNetDAggerConfig(rounds=1, starts=2, last=0.2, label_every=5, dataset_rows=40, label_weight=2, workers=1)
    run_dagger([tiny_dataset], shipped_gcnet(0.2), tmp_path / "a", TINY_BC, dagger, progress=False)
    first_path = tmp_path / "a.labels.parquet"
    second_path = tmp_path / "copy.labels.parquet"
    shutil.copy(first_path, second_path)
    first = pd.read_parquet(first_path)
    solved = int(first["solved"].sum())
    # Both earlier files and this run's own (reused) answers: each solved label counted three times.
    rounds = run_dagger(
        [tiny_dataset],
        shipped_gcnet(0.2),
        tmp_path / "b",
        TINY_BC,
        dagger,
        progress=False,
        reuse=first,
        prior=([first_path, second_path], 1),
    )
    meta = load_gcnet(tmp_path / "b").config.metadata
    assert meta["dagger"]["labels"] == rounds.iloc[0]["labels so far"] == 3 * solved
    assert meta["dagger_labels"] == {
        "paths": [str(first_path), str(second_path)],
        "rounds": 1,
        "pairs_per_file": [solved, solved],
        "pairs": 2 * solved,
    }


@pytest.mark.slow
def test_a_run_made_before_a_new_training_setting_can_still_be_extended(tiny_dataset, tmp_path):
    import json

    dagger = GCNetDAggerConfig(rounds=1, starts=2, last=0.2, label_every=5, dataset_rows=40, label_weight=2, workers=1)
    run_dagger([tiny_dataset], shipped_gcnet(0.2), tmp_path / "a", TINY_BC, dagger, progress=False)
    settings = tmp_path / "a.settings.json"
    old = json.loads(settings.read_text())
    del old["bc"]["precision"]  # as written before BCConfig.precision existed
    settings.write_text(json.dumps(old))
    longer = run_dagger(
        [tiny_dataset],
        shipped_gcnet(0.2),
        tmp_path / "a",
        TINY_BC,
        GCNetDAggerConfig(**{**dagger.__dict__, "rounds": 2}),
        progress=False,
    )
    assert longer["round"].tolist() == [1, 2]


def test_dagger_cli_refuses_missing_earlier_labels_by_name(tiny_dataset, tmp_path, capsys):
    from train.gcnet_dagger import main

    base = ["--data", str(tiny_dataset), "--init", str(shipped_gcnet(0.2)), "--out", str(tmp_path / "x")]
    with pytest.raises(SystemExit):
        main([*base, "--dagger-labels", str(tmp_path / "nothing.parquet")])
    assert "--dagger-labels: no labels file" in capsys.readouterr().err
    (tmp_path / "there.parquet").write_bytes(b"")
    with pytest.raises(SystemExit):  # the second of two files is missing: that one is named
        main([*base, "--dagger-labels", str(tmp_path / "there.parquet"), str(tmp_path / "second.parquet")])
    assert f"no labels file at {tmp_path / 'second.parquet'}" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*base, "--dagger-rounds", "2"])
    assert "--dagger-rounds needs --dagger-labels" in capsys.readouterr().err


def test_bad_dagger_settings_are_refused_by_name(tmp_path, tiny_dataset):
    with pytest.raises(ValueError, match="starts"):
        GCNetDAggerConfig(starts=0)
    with pytest.raises(ValueError, match="last"):
        GCNetDAggerConfig(last=-1.0)
    with pytest.raises(FileNotFoundError, match="no G&CNet to start from"):
        run_dagger([tiny_dataset], tmp_path / "missing", tmp_path / "out", TINY_BC, GCNetDAggerConfig(), progress=False)


def test_dagger_refuses_a_network_of_another_eps_unless_allow_mixed_eps_before_writing_anything(
    tiny_dataset, tmp_path, capsys
):
    from train.gcnet_dagger import main

    base = ["--data", str(tiny_dataset), "--init", str(shipped_gcnet(0.5)), "--out", str(tmp_path / "x")]
    with pytest.raises(SystemExit) as exc:
        main(base)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "eps = 0.5" in err and "eps = 0.2" in err and "--allow-mixed-eps" in err
    assert not list(tmp_path.iterdir())  # no settings file to refuse the corrected retry
    with pytest.raises(ValueError, match="--allow-mixed-eps"):
        run_dagger([tiny_dataset], shipped_gcnet(0.5), tmp_path / "x", TINY_BC, GCNetDAggerConfig(), progress=False)


@pytest.mark.parametrize(
    "args, phrase",
    [
        (["--epochs", "0"], "--epochs must be >= 1"),
        (["--lr", "nan"], "--lr must be a positive number"),
        (["--data", "{tmp}/nowhere"], "--data: no expert dataset at"),
        (["--init", "{tmp}/nowhere"], "--init: G&CNet file missing"),
        (["--out", "{tmp}"], "is a directory"),
    ],
)
def test_dagger_user_errors_are_argparse_errors_naming_the_option(tiny_dataset, tmp_path, capsys, args, phrase):
    from train.gcnet_dagger import main

    args = [a.format(tmp=tmp_path) for a in args]
    base = {"--data": str(tiny_dataset), "--init": str(shipped_gcnet(0.2)), "--out": str(tmp_path / "x")}
    base = [x for k, v in base.items() if k not in args for x in (k, v)]
    with pytest.raises(SystemExit) as exc:
        main([*base, *args])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and phrase in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())


def test_a_start_stopped_before_its_first_labels_leaves_nothing_that_refuses_the_corrected_retry(
    tiny_dataset, tmp_path, monkeypatch
):
    import train.gcnet_dagger as gd

    def ctrl_c(*args, **kwargs):  # the user's Ctrl-C while the first round's states are being solved
        raise KeyboardInterrupt

    dagger = GCNetDAggerConfig(rounds=1, starts=2, last=0.2, label_every=10, dataset_rows=20, workers=1)
    with monkeypatch.context() as m:
        m.setattr(gd, "solve_states", ctrl_c)
        with pytest.raises(KeyboardInterrupt):
            run_dagger([tiny_dataset], shipped_gcnet(0.2), tmp_path / "net", TINY_BC, dagger, progress=False)
    assert not (tmp_path / "net.settings.json").exists()
    corrected = GCNetDAggerConfig(**{**dagger.__dict__, "label_weight": 3})
    rounds = run_dagger([tiny_dataset], shipped_gcnet(0.2), tmp_path / "net", TINY_BC, corrected, progress=False)
    assert len(rounds) == 1
    assert json.loads((tmp_path / "net.settings.json").read_text())["dagger"]["label_weight"] == 3
