"""Where the evaluation reads and writes outside the package: the source checkout, or the user's cache.

Run from a clone (an editable install), results and caches go to the repository, as
its documents expect. From an installed wheel the package lives in site-packages,
which is no place to write: the cache then goes to the user's cache folder and the
commands that rewrite the repository's documents refuse, naming why.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["repository", "cache_dir", "require_repository"]


def repository() -> Path | None:
    """The source checkout this package runs from, or None for an installed copy."""
    root = Path(__file__).resolve().parents[1]
    return root if (root / "pyproject.toml").is_file() and (root / "evaluate").is_dir() else None


def require_repository(what: str) -> Path:
    """The source checkout; ``RuntimeError`` naming ``what`` needs it when running from an installed copy."""
    root = repository()
    if root is None:
        raise RuntimeError(
            f"{what} rewrites the repository's documents, so it needs a source checkout "
            f"(this copy of quad2d is installed at {Path(__file__).resolve().parents[1]})"
        )
    return root


def cache_dir() -> Path:
    """``$QUAD2D_CACHE``; else ``outputs/cache`` in the checkout; else ``$XDG_CACHE_HOME/quad2d`` (``~/.cache``)."""
    if "QUAD2D_CACHE" in os.environ:
        return Path(os.environ["QUAD2D_CACHE"])
    root = repository()
    if root is not None:
        return root / "outputs" / "cache"
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "quad2d"
