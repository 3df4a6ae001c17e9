"""Generated sections of a Markdown file (BENCHMARKS.md): the date stamp, and the section between its markers."""

from __future__ import annotations

import datetime as dt
import re
from pathlib import Path

from evaluate.machine import cpu_model  # noqa: F401  (re-exported for the timing benches)


def replace_section(path: Path, begin: str, end: str, body: str, heading: str = "") -> None:
    """Put ``begin + body + end`` in place of the old section, or append it (after ``heading``)."""
    block = f"{begin}\n{body.strip()}\n{end}"
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    if begin in text:
        text = re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: block, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + (heading + "\n\n" if heading else "") + block + "\n"
    path.write_text(text)


def utc_stamp() -> str:
    """The date line every generated figure carries: ``YYYY-MM-DD HH:MM UTC``."""
    return dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


def publish(md: str, begin: str, end: str, write: bool, path: Path | None = None) -> str:
    """Print the section ``md``; with ``write``, put it in ``path`` (default: BENCHMARKS.md) between the markers."""
    print(md)
    if write:
        replace_section(path or Path(__file__).resolve().parents[1] / "BENCHMARKS.md", begin, end, md)
    return md
