"""Replace one generated section of a Markdown file, between its begin/end markers."""

from __future__ import annotations

import re
from pathlib import Path


def replace_section(path: Path, begin: str, end: str, body: str, heading: str = "") -> None:
    """Put ``begin + body + end`` in place of the old section, or append it (after ``heading``)."""
    block = f"{begin}\n{body.strip()}\n{end}"
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    if begin in text:
        text = re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: block, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + (heading + "\n\n" if heading else "") + block + "\n"
    path.write_text(text)
