"""What machine a result was measured on, for the headers of generated tables."""

from __future__ import annotations

import os
import platform
import shutil
from pathlib import Path

__all__ = ["cpu_model", "machine_line"]


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), for the machine line of a timing table."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine_line() -> str:
    """E.g. ``2 cores (Intel(R) Xeon(R) Processor), no GPU, Python 3.11.7``: read off this machine."""
    gpu = "an NVIDIA GPU" if shutil.which("nvidia-smi") else "no GPU"
    return f"{os.cpu_count()} cores ({cpu_model()}), {gpu}, Python {platform.python_version()}"
