"""The data and training commands refuse what would go silently wrong or end in a traceback (issue 30).

Every case runs the command in-process (its ``main(argv)``) on tiny real datasets and
claims three things: argparse's exit status 2, a message naming the option and what is
wrong, and nothing written or changed in the folders the command was pointed at.
"""

from __future__ import annotations

import importlib
import os
import shutil
from importlib import resources
from pathlib import Path

import pandas as pd
import pytest
import torch

from expert.course_data import CourseDataSpec, make_course_data
from expert.dataset import DatasetSpec, generate

MODELS = Path(str(resources.files("policies").joinpath("models")))
COURSE = CourseDataSpec(courses=1, eps=0.2, K=21, chunk=1)
COURSE_ARGV = ["--courses", "1", "--eps", "0.2", "--K", "21", "--chunk", "1"]


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A rest dataset, a final-velocity dataset and a course dataset (K = 21, seconds to solve), a plain file
    and a file that is no Parquet table."""
    root = tmp_path_factory.mktemp("refusals")
    for name, seed, final_speed in (("rest", 3, None), ("fv", 5, (0.5, 2.0))):
        spec = DatasetSpec(n=4, eps=0.2, seed=seed, K=21, shard_size=5, library_size=0, final_speed=final_speed)
        generate(spec, root / name, workers=1, progress=False, log=lambda m: None)
    make_course_data(COURSE, root / "course", progress=False)
    (root / "afile").write_text("not a folder")
    (root / "bad.parquet").write_text("not a Parquet table")
    return root


def _snapshot(*folders: Path) -> dict[str, tuple[int, int]]:
    """Every file and folder under ``folders``: (size, mtime in ns), so that any write shows."""
    seen = {}
    for folder in folders:
        for where, dirs, files in os.walk(folder):
            for name in dirs + files:
                path = Path(where) / name
                stat = path.stat()
                seen[str(path)] = (stat.st_size if path.is_file() else 0, stat.st_mtime_ns)
    return seen


CASES = [
    # item 1: a network without the goal inputs on data that end at a velocity
    ("train.bc", ["--data", "{root}/fv", "--out", "{root}/out/net"], "--data {root}/fv is a final-velocity dataset"),
    (
        "train.bc",
        ["--data", "{root}/rest", "{root}/course", "--out", "{root}/out/net"],
        "--data {root}/course is a course dataset",
    ),
    (
        "train.bc",
        ["--data", "{root}/rest", "--init", str(MODELS / "gcnet_goal_eps0.2"), "--out", "{root}/out/net"],
        "reads the goal inputs ['vx_f', 'vz_f']; pass --goal",
    ),
    (
        "train.gcnet_dagger",
        ["--data", "{root}/fv", "--init", str(MODELS / "gcnet_eps0.2"), "--out", "{root}/out/net"],
        "--data {root}/fv is a final-velocity dataset",
    ),
    # item 2: train.bc's tracebacks, now errors naming the option
    ("train.bc", ["--data", "{root}/rest", "--activation", "nope", "--out", "{root}/out/net"], "--activation: invalid"),
    (
        "train.bc",
        ["--data", "{root}/rest", "--out", "{root}/afile/net"],
        "--out {root}/afile/net: {root}/afile is a file",
    ),
    (
        "train.bc",
        ["--data", "{root}/rest", "--init", str(MODELS / "gcnet_eps0.2"), "--hidden", "8", "--out", "{root}/out/net"],
        "--hidden [8]: with --init, the widths must keep the depth",
    ),
    # item 3: expert.course_data's tracebacks
    ("expert.course_data", [*COURSE_ARGV, "--starts", "{root}/missing.parquet", "--out", "{root}/out"], "--starts: no"),
    (
        "expert.course_data",
        [*COURSE_ARGV, "--starts", "{root}/bad.parquet", "--out", "{root}/out"],
        "--starts: starts file {root}/bad.parquet is not a readable Parquet table",
    ),
    ("expert.course_data", [*COURSE_ARGV, "--out", "{root}/afile"], "--out: {root}/afile is a file"),
    (
        "expert.course_data",
        ["--courses", "1", "--eps", "0.5", "--K", "21", "--chunk", "1", "--seed", "7", "--out", "{root}/course"],
        "another spec: --eps 0.2 there, 0.5 here; --seed 20000 there, 7 here",
    ),
    ("expert.course_data", [*COURSE_ARGV, "--out", "{root}/rest"], "--out: {root}/rest holds a dataset of format"),
    # item 4: no dataset in the shipped models folder
    ("expert.dataset", ["--n", "2", "--eps", "0.2", "--out", str(MODELS)], "--out: " + str(MODELS) + " lies in the"),
    ("expert.dataset", ["--n", "2", "--eps", "0.2", "--out", str(MODELS / "new")], "lies in the shipped models folder"),
    ("expert.course_data", [*COURSE_ARGV, "--out", str(MODELS / "new")], "lies in the shipped models folder"),
]
if not torch.cuda.is_available():  # the claim is about a machine without CUDA
    CASES += [
        ("train.bc", ["--data", "{root}/rest", "--device", "cuda", "--out", "{root}/out/net"], "--device cuda: torch"),
        (
            "train.gcnet_dagger",
            ["--data", "{root}/rest", "--init", str(MODELS / "gcnet_eps0.2"), "--device", "cuda", "--out", "{root}/n"],
            "--device cuda: torch sees no CUDA device",
        ),
    ]


@pytest.mark.parametrize("module, argv, phrase", CASES, ids=[f"{m}:{p[:40]}" for m, _, p in CASES])
def test_a_refused_command_exits_2_naming_the_option_and_writes_nothing(
    root: Path, capsys: pytest.CaptureFixture[str], module: str, argv: list[str], phrase: str
) -> None:
    argv = [a.format(root=root) for a in argv]
    before = _snapshot(root, MODELS)
    with pytest.raises(SystemExit) as exc:
        importlib.import_module(module).main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert phrase.format(root=root) in err and "Traceback" not in err
    assert _snapshot(root, MODELS) == before


def test_course_data_rerun_with_its_own_settings_resumes_without_solving_again(root: Path, tmp_path: Path) -> None:
    from expert.course_data import main

    copy = tmp_path / "course"
    shutil.copytree(root / "course", copy)
    chunks = _snapshot(copy / "chunks")
    manifest = main([*COURSE_ARGV, "--out", str(copy)])
    assert manifest["complete"] and manifest["counts"]["courses"] == 1
    assert _snapshot(copy / "chunks") == chunks


def test_course_data_starts_of_another_row_count_than_courses_are_refused_naming_both(
    root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from expert.course_data import main
    from quad2d_env.dynamics import STATE_NAMES

    starts = tmp_path / "starts.parquet"
    pd.DataFrame({"seed": [1, 2], "gate": [0, 0], **{n: [0.0, 0.0] for n in STATE_NAMES}}).to_parquet(starts)
    with pytest.raises(SystemExit) as exc:
        main([*COURSE_ARGV, "--starts", str(starts), "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert f"--starts {starts} has 2 rows but --courses is 1" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["starts.parquet"]
