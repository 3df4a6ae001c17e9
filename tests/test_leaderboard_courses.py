"""LEADERBOARD.md's generated Courses section: written between its markers, nothing else touched."""

import numpy as np
import pandas as pd
import pytest

import evaluate.leaderboard as lb

BEFORE = "# Leaderboard\n\nProduced by the default run.\n\n| rank | policy |\n|---|---|\n| 1 | x |\n"
AFTER = "\n## Plots\n\n![box](docs/leaderboard/box.png)\n"


def _results() -> pd.DataFrame:
    """A course-suite table of the shape :func:`evaluate.course_suite.course_suite` returns (two policies)."""
    rows = []
    for delay in (0.0, 0.018):
        for policy, scale in (("G&CNet(eps=0.2), gate to gate", 1.3), ("DiffG&C", 2.5)):
            for course, kind, opt in (
                ("slalom", "named", 9.47),
                ("random-0", "random", 8.0),
                ("random-1", "random", 7.0),
            ):
                rows.append(
                    {
                        "policy": policy,
                        "delay": delay,
                        "course": course,
                        "kind": kind,
                        "completed": True,
                        "course_time": scale * opt,
                        "optimal_time": opt,
                        "gap": scale - 1.0,
                        "diffgc_time": 2.5 * opt,
                        "faster_than_diffgc": policy != "DiffG&C",
                    }
                )
    return pd.DataFrame(rows)


@pytest.fixture
def board(tmp_path, monkeypatch):
    """A LEADERBOARD.md in ``tmp_path`` (the repository, for ``--write``), the course suite replaced by a table."""
    monkeypatch.setattr(lb, "require_repository", lambda what: tmp_path)
    monkeypatch.setattr(lb, "run_course_suite", lambda *args: (_results(), pd.DataFrame({"policy": []}), 1.0))
    return tmp_path / "LEADERBOARD.md"


def test_the_course_write_puts_the_section_between_its_markers_and_leaves_the_rest_byte_identical(board, tmp_path):
    old_section = f"{lb.COURSE_BEGIN}\nold figures\n{lb.COURSE_END}"
    board.write_text(BEFORE + old_section + AFTER)
    lb.main(["--suites", "course", "--write", "--out", str(tmp_path / "out")])
    text = board.read_text()
    begin, end = text.index(lb.COURSE_BEGIN), text.index(lb.COURSE_END) + len(lb.COURSE_END)
    assert text[:begin] == BEFORE and text[end:] == AFTER
    section = text[begin:end]
    assert "old figures" not in section and "## Courses" in section
    assert "`python -m evaluate.leaderboard --suites course --write --out" in section and "UTC" in section
    assert "| slalom" in section and "30.0" in section  # DiffG&C's gap on slalom, %


def test_the_course_write_appends_its_section_to_a_board_without_one(board, tmp_path):
    board.write_text(BEFORE)
    lb.main(["--suites", "course", "--write", "--out", str(tmp_path / "out")])
    text = board.read_text()
    assert text.startswith(BEFORE + "\n" + lb.COURSE_BEGIN) and text.endswith(lb.COURSE_END + "\n")


def test_the_course_write_is_refused_for_other_courses(tmp_path, capsys):
    for option in (["--course-n", "5"], ["--seed", "1"]):
        with pytest.raises(SystemExit):
            lb.main(["--suites", "course", "--write", *option, "--out", str(tmp_path)])
        assert option[0] in capsys.readouterr().err


def test_the_default_full_write_keeps_the_course_section(board, tmp_path, monkeypatch):
    section = f"{lb.COURSE_BEGIN}\nthe course figures\n{lb.COURSE_END}"
    board.write_text(BEFORE + section + AFTER)
    table = pd.DataFrame({"rank": [1], "policy": ["DiffG&C"], "box success %": [np.nan]})
    monkeypatch.setattr(lb, "run_leaderboard", lambda *args, **kwargs: (table, {}))
    monkeypatch.setattr(lb, "plot_results", lambda *args, **kwargs: [])
    lb.main(["--write", "--out", str(tmp_path / "out")])
    text = board.read_text()
    assert text.startswith("# Leaderboard\n\nProduced ") and "| DiffG&C" in text
    assert text.count(lb.COURSE_BEGIN) == 1 and text.endswith(section + "\n")


def test_replace_section_keeps_every_byte_outside_the_markers():
    text = "a\n\n<!-- b -->\nold\n<!-- e -->\n\ntail  \n"
    assert (
        lb.replace_section(text, "<!-- b -->", "<!-- e -->", "\nnew\n")
        == "a\n\n<!-- b -->\nnew\n<!-- e -->\n\ntail  \n"
    )
