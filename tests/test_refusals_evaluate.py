"""The evaluation commands refuse a bad option before any work: exit status 2, a message naming the
option and what is wrong with it, and nothing written on disk."""

import importlib
from pathlib import Path

import pytest

from evaluate.workspace import repository

FILE = "{file}"
"""In a case: an existing file in the test's folder."""

CASES = [
    # evaluate.main: its own options, and the leaderboard's, refused before the first step.
    ("evaluate.main", ["--box-n", "0"], "--box-n must be >= 1, got 0"),
    ("evaluate.main", ["--delay-n", "0"], "--delay-n must be >= 1, got 0"),
    ("evaluate.main", ["--robust-n", "0"], "--robust-n must be >= 1, got 0"),
    ("evaluate.main", ["--grid", "0", "3"], "--grid must be two sizes >= 1, got 0 3"),
    ("evaluate.main", ["--workers", "0"], "--workers must be >= 1, got 0"),
    ("evaluate.main", ["--policies", "nope"], "--policies: unknown ['nope']"),
    ("evaluate.main", ["--seed", "-1"], "--seed must be >= 0, got -1"),
    ("evaluate.main", ["--write", "--box-n", "5"], "drop ['--box-n']"),
    ("evaluate.main", ["--out", FILE], f"--out {FILE}: {FILE} is a file"),
    ("evaluate.main", ["--from-scratch", "--policies", "nope"], "--policies: unknown ['nope']; with --from-scratch"),
    ("evaluate.main", ["--from-scratch", "--seed", "-1"], "--seed must be >= 0, got -1"),
    ("evaluate.main", ["--from-scratch", "--box-n", "0"], "--box-n must be >= 1, got 0"),
    ("evaluate.main", ["--from-scratch", "--trajectories", "5"], "--trajectories must be >= 10, got 5"),
    ("evaluate.main", ["--from-scratch", "--epochs", "0"], "--epochs must be >= 1, got 0"),
    ("evaluate.main", ["--from-scratch", "--write"], "--write with --from-scratch"),
    # evaluate.leaderboard
    ("evaluate.leaderboard", ["--seed", "-1"], "--seed must be >= 0, got -1"),
    ("evaluate.leaderboard", ["--box-n", "0"], "--box-n must be >= 1, got 0"),
    ("evaluate.leaderboard", ["--out", FILE], f"--out {FILE}: {FILE} is a file"),
    ("evaluate.leaderboard", ["--out", f"{FILE}/board"], f"--out {FILE}/board: {FILE} (above"),
    ("evaluate.leaderboard", ["--suites", "course", "--policies", "nope"], "--policies: unknown ['nope']"),
    (
        "evaluate.leaderboard",
        ["--suites", "course", "--policies", "cascaded-PD"],
        "--policies: unknown ['cascaded-PD']; available for the course suite",
    ),
    ("evaluate.leaderboard", ["--suites", "box", "course", "--policies", "cascaded-PD"], "none of them flies courses"),
    ("evaluate.leaderboard", ["--suites", "box", "--policies", "G&CNet(eps=0.2), gate to gate"], "--policies: unknown"),
    ("evaluate.leaderboard", ["--suites", "course", "--hold", "-1"], "--hold must be a finite number"),
    ("evaluate.leaderboard", ["--suites", "course", "--write", "--hold", "1"], "drop ['--hold']"),
    ("evaluate.leaderboard", ["--suites", "course", "--write", "--policies", "DiffG&C"], "drop ['--policies']"),
    # evaluate.demo
    ("evaluate.demo", ["--seed", "-1"], "--seed must be >= 0, got -1"),
    ("evaluate.demo", ["--episodes", "-1"], "--episodes must be >= 0, got -1"),
    ("evaluate.demo", ["--out", FILE], f"--out {FILE}: {FILE} is a file"),
]


def _files(root: Path) -> dict[str, tuple[int, int]]:
    """Every path under ``root`` with its size and modification time."""
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))}


def _board() -> bytes | None:
    root = repository()
    path = None if root is None else root / "LEADERBOARD.md"
    return path.read_bytes() if path is not None and path.is_file() else None


@pytest.mark.parametrize(("module", "argv", "phrase"), CASES, ids=[f"{m} {' '.join(a)}" for m, a, _ in CASES])
def test_a_bad_option_is_refused_naming_it_with_status_2_and_nothing_written(
    module, argv, phrase, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)  # a relative path written by mistake lands in the snapshot
    file = tmp_path / "a-file.txt"
    file.write_text("not a folder\n")
    argv = [a.format(file=file) for a in argv]
    before, board = _files(tmp_path), _board()
    with pytest.raises(SystemExit) as refused:
        importlib.import_module(module).main(["--out", str(tmp_path / "out"), *argv])  # a case's --out comes last
    assert refused.value.code == 2
    assert phrase.format(file=file) in capsys.readouterr().err
    assert _files(tmp_path) == before and _board() == board
