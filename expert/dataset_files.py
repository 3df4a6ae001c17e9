"""A dataset folder's files: shard paths, atomic writes, the manifest, damaged shards.

Every file is written to a temporary name, flushed and renamed (``os.replace``), so
it exists completely or not at all; a shard's failures file is written before its
data file, which marks the shard done.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from .dataset_spec import DatasetSpec

__all__ = ["load_manifest"]


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _write_parquet(path: Path, df: pd.DataFrame) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    _atomic_write(path, lambda p: pq.write_table(table, p))


def _shard_paths(out: Path, shard: int) -> tuple[Path, Path]:
    d = out / "shards"
    return d / f"shard-{shard:05d}.parquet", d / f"failures-{shard:05d}.parquet"


def load_manifest(out: str | Path) -> dict:
    """The dataset's ``manifest.json`` at ``out``, as a dict."""
    return json.loads((Path(out) / "manifest.json").read_text())


def _write_manifest(out: Path, manifest: dict) -> None:
    text = json.dumps(manifest, indent=2, sort_keys=True)
    _atomic_write(out / "manifest.json", lambda p: p.write_text(text))


def _unreadable(path: Path) -> str | None:
    """Why the Parquet file at ``path`` cannot be read (truncated, not Parquet), or None."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        _ = pq.ParquetFile(path).metadata  # footer and schema: what a cut-off write loses
    except (pa.ArrowException, OSError) as err:
        return f"{type(err).__name__}: {err}"
    return None


def _discard_unreadable_shards(out: Path, spec: DatasetSpec, log: Callable[[str], None]) -> None:
    """Move every shard whose data or failure file is unreadable aside, so the run redoes it.

    Shards are written atomically, so an unreadable one was damaged after the fact (a cut
    copy, a full disk). Its pair is renamed ``*.unreadable`` rather than deleted, and the
    log names it.
    """
    for shard in range(spec.n_shards):
        data_path, fail_path = _shard_paths(out, shard)
        if not data_path.exists():
            continue
        bad = [(p, why) for p in (data_path, fail_path) if p.exists() and (why := _unreadable(p))]
        if not fail_path.exists():
            bad.append((fail_path, "missing"))
        if not bad:
            continue
        for p, why in bad:
            log(f"shard {shard}: {p} is unreadable ({why}); the shard is solved again")
        for p in (data_path, fail_path):
            if p.exists():
                os.replace(p, p.with_name(p.name + ".unreadable"))
