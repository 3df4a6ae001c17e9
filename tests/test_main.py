"""The main command reruns the whole pipeline from scratch at a size the user chooses, and a rerun resumes."""

from pathlib import Path

import pandas as pd
import pytest

from evaluate.main import main

SCRATCH = [
    "--from-scratch",
    "--trajectories",
    "12",
    "--epochs",
    "1",
    "--box-n",
    "3",
    "--delay-n",
    "2",
    "--robust-n",
    "1",
    "--grid",
    "2",
    "1",
    "--policies",
    "G&CNet(eps=0.2)",
    "G&CNet(eps=0.5)",
    "DiffG&C",
]


def _files(root: Path) -> dict[str, tuple[int, int]]:
    """Every path under ``root`` with its size and modification time."""
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))}


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """The folder of one tiny from-scratch run."""
    out = tmp_path_factory.mktemp("main")
    main([*SCRATCH, "--out", str(out)])
    return out


@pytest.mark.slow
def test_from_scratch_pipeline_generates_data_trains_and_evaluates(scratch):
    for eps in ("0.2", "0.5"):
        assert (scratch / "data" / f"eps{eps}" / "manifest.json").is_file()
        assert (scratch / "models" / f"gcnet_eps{eps}.safetensors").is_file()
    board = pd.read_csv(scratch / "leaderboard" / "leaderboard.csv")
    assert set(board.policy) == {"G&CNet(eps=0.2)", "G&CNet(eps=0.5)", "DiffG&C"}
    box = pd.read_csv(scratch / "leaderboard" / "box.csv")
    expert = box[box.policy == "G&CNet(eps=0.2)"]
    assert expert.optimal_tf.notna().all() and (expert.optimal_arrival <= expert.optimal_tf + 1e-9).all()


@pytest.mark.slow
def test_a_rerun_of_the_same_command_reuses_the_datasets_and_networks_and_evaluates_again(scratch, capsys):
    made = {p: s for p, s in _files(scratch).items() if "/leaderboard" not in p}
    board = (scratch / "leaderboard" / "leaderboard.csv").stat().st_mtime_ns
    capsys.readouterr()
    main([*SCRATCH, "--out", str(scratch)])
    assert {p: s for p, s in _files(scratch).items() if "/leaderboard" not in p} == made
    assert (scratch / "leaderboard" / "leaderboard.csv").stat().st_mtime_ns > board
    out = capsys.readouterr().out
    assert out.count("skipped (complete)") == 2 and out.count("skipped (trained with the same settings)") == 2


@pytest.mark.slow
def test_a_rerun_with_other_epochs_is_refused_naming_the_option_and_the_network(scratch, capsys):
    before = _files(scratch)
    with pytest.raises(SystemExit) as refused:
        main([*SCRATCH, "--epochs", "2", "--out", str(scratch)])
    err = capsys.readouterr().err
    assert refused.value.code == 2 and "--epochs 2: it trained 1" in err and "gcnet_eps0.2.safetensors" in err
    assert _files(scratch) == before


@pytest.mark.slow
def test_a_rerun_with_other_trajectories_is_refused_naming_the_option_and_the_dataset(scratch, capsys):
    before = _files(scratch)
    with pytest.raises(SystemExit) as refused:
        main([*SCRATCH, "--trajectories", "13", "--out", str(scratch)])
    err = capsys.readouterr().err
    assert refused.value.code == 2 and "--trajectories 13 --seed 0" in err and "holds another dataset (n 12" in err
    assert _files(scratch) == before


def test_a_failing_step_stops_the_command_naming_the_step_without_a_traceback(tmp_path, capfd):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "eps0.2").write_text("a file where the first dataset goes\n")  # expert.dataset refuses it
    with pytest.raises(SystemExit) as failed:
        main([*SCRATCH, "--out", str(tmp_path)])
    out, err = capfd.readouterr()
    assert failed.value.code == 2  # the step's own status
    assert "step 1 of 5, expert dataset (eps 0.2) failed with exit status 2" in err
    assert "rerun the same command to resume" in err and "Traceback" not in out + err
    assert not (tmp_path / "models").exists()
