"""The main command reruns the whole pipeline from scratch at a size the user chooses."""

import pandas as pd
import pytest

from evaluate.main import main


@pytest.mark.slow
def test_from_scratch_pipeline_generates_data_trains_and_evaluates(tmp_path):
    main(
        [
            "--from-scratch",
            "--trajectories",
            "12",
            "--epochs",
            "1",
            "--box-n",
            "3",
            "--delay-n",
            "2",
            "--grid",
            "2",
            "1",
            "--policies",
            "G&CNet(eps=0.2)",
            "G&CNet(eps=0.5)",
            "DiffG&C",
            "--out",
            str(tmp_path),
        ]
    )
    for eps in ("0.2", "0.5"):
        assert (tmp_path / "data" / f"eps{eps}" / "manifest.json").is_file()
        assert (tmp_path / "models" / f"gcnet_eps{eps}.safetensors").is_file()
    board = pd.read_csv(tmp_path / "leaderboard" / "leaderboard.csv")
    assert set(board.policy) == {"G&CNet(eps=0.2)", "G&CNet(eps=0.5)", "DiffG&C"}
    box = pd.read_csv(tmp_path / "leaderboard" / "box.csv")
    expert = box[box.policy == "G&CNet(eps=0.2)"]
    assert expert.optimal_tf.notna().all() and (expert.optimal_arrival <= expert.optimal_tf + 1e-9).all()
