"""The settings a run records when it starts, so that a rerun with other settings is refused, not resumed.

A command that resumes (``train.rl``, ``train.course_dagger``) or skips finished work
(``train.recipe``) records, before it writes anything else, every setting that its output
depends on, keyed by the option or field that sets it (``--seed``, ``args --eps``). A rerun
compares its own settings with the record: equal, it resumes; different, it is refused
(:class:`RerunRefused`) with each differing name and what it was and is, before anything
is written. ``train.bc`` keeps its own record in its checkpoint (a ``BCConfig``), and
``train.gcnet_dagger`` one of a DAgger run's whole settings; these are the settings of the
commands that had none.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["RerunRefused", "as_recorded", "read_settings", "differences", "check_settings", "record_settings"]

SETTINGS_FILE = "settings.json"
"""The record's name inside a run folder (``train.rl``, ``train.course_dagger``)."""

_ABSENT = object()


class RerunRefused(ValueError):
    """A rerun that would resume, skip or replace another run's output; raised before anything is written."""


def as_recorded(settings: Mapping[str, Any]) -> dict[str, Any]:
    """``settings`` as a JSON file holds them (tuples as lists, paths as strings): compared with a record exactly."""
    return json.loads(json.dumps(dict(settings), default=str))


def read_settings(path: Path) -> dict[str, Any] | None:
    """The record at ``path``; None when there is none. An unreadable one is refused (naming it), never ignored."""
    if not path.is_file():
        return None
    try:
        recorded = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RerunRefused(f"{path} is not a readable settings record ({exc}); delete it to start afresh") from None
    if not isinstance(recorded, dict):
        raise RerunRefused(f"{path} is not a settings record (a JSON object); delete it to start afresh")
    return recorded


def _show(value: Any) -> str:
    return "not given" if value is _ABSENT else repr(value)


def differences(recorded: Mapping[str, Any], current: Mapping[str, Any], ignore: Iterable[str] = ()) -> list[str]:
    """``"NAME was X, is Y"`` for each name whose value differs (a name on one side only included), in record order."""
    skip = set(ignore)
    now = as_recorded(current)
    names = [*recorded, *(name for name in now if name not in recorded)]
    return [
        f"{name} was {_show(recorded.get(name, _ABSENT))}, is {_show(now.get(name, _ABSENT))}"
        for name in names
        if name not in skip and recorded.get(name, _ABSENT) != now.get(name, _ABSENT)
    ]


def check_settings(recorded: Mapping[str, Any] | None, current: Mapping[str, Any], what: str, remedy: str) -> bool:
    """Refuse (:class:`RerunRefused`) if ``recorded`` (a record, or None: none) differs from ``current``.

    ``what`` says what was made with the recorded settings (``"--out runs/x: its checkpoints"``),
    ``remedy`` how to go on instead. Returns whether there was a record to compare with.
    """
    if recorded is None:
        return False
    diff = differences(recorded, current)
    if diff:
        raise RerunRefused(f"{what} were made with other settings: {'; '.join(diff)}. {remedy}")
    return True


def record_settings(path: Path, settings: Mapping[str, Any]) -> None:
    """Write the record at ``path``, whole or not at all (a run killed while writing leaves the old one)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(as_recorded(settings), indent=1) + "\n")
    os.replace(tmp, path)
