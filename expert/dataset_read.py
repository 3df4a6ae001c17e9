"""Reading a dataset folder: its rows and failures, the paper's split, and whether it is complete."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from .dataset_files import _shard_paths, _unreadable, load_manifest
from .dataset_spec import FAILURE_COLUMNS, DatasetSpec, _dtypes, _empty_data

__all__ = ["load_dataset", "load_failures", "split_ids", "dataset_status"]


def _read(out: Path, pattern: str, empty: Callable[[], pd.DataFrame], columns: list[str] | None = None) -> pd.DataFrame:
    files = sorted((Path(out) / "shards").glob(pattern))
    if not files:
        return empty() if columns is None else empty()[columns]
    frames = []
    for f in files:
        if why := _unreadable(f):
            raise ValueError(
                f"shard file {f} is unreadable ({why}); rerun the dataset command on this folder to solve it again"
            )
        frames.append(pd.read_parquet(f, columns=columns))
    return pd.concat(frames, ignore_index=True)


def load_dataset(
    out: str | Path, split: str | None = None, seed: int = 0, columns: Sequence[str] | None = None
) -> pd.DataFrame:
    """All state-control rows (sorted by trajectory and node), or one split of them.

    ``columns`` limits what is read (``traj_id`` and ``node`` are always included),
    e.g. ``columns=STATE_NAMES + CONTROL_NAMES`` for training.
    """
    cols = None if columns is None else list(dict.fromkeys(["traj_id", "node", *columns]))
    df = _read(Path(out), "shard-*.parquet", _empty_data, cols).sort_values(["traj_id", "node"], ignore_index=True)
    if split is None:
        return df
    ids = split_ids(df["traj_id"].unique(), seed=seed)
    if split not in ids:
        raise ValueError(f"split must be one of {sorted(ids)}, got {split!r}")
    return df[df["traj_id"].isin(ids[split])].reset_index(drop=True)


def load_failures(out: str | Path) -> pd.DataFrame:
    empty = lambda: pd.DataFrame({c: pd.Series(dtype=t) for c, t in _dtypes(FAILURE_COLUMNS).items()})  # noqa: E731
    return _read(Path(out), "failures-*.parquet", empty).sort_values("traj_id", ignore_index=True)


def split_ids(
    traj_ids: Iterable[int], seed: int = 0, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
) -> dict[str, np.ndarray]:
    """The paper's 80/10/10 split by trajectory: a seeded permutation of the sorted ids.

    Deterministic: the same ids and seed give the same split, whatever their order.
    """
    ids = np.unique(np.asarray(list(traj_ids), dtype=np.int64))
    if len(fractions) != 3 or min(fractions) < 0 or abs(sum(fractions) - 1) > 1e-9:
        raise ValueError(f"fractions must be three non-negative numbers summing to 1, got {fractions!r}")
    perm = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(2,))).permutation(len(ids))
    n_train = int(round(fractions[0] * len(ids)))
    n_val = int(round(fractions[1] * len(ids)))
    parts = np.split(ids[perm], [n_train, n_train + n_val])
    return {name: np.sort(p) for name, p in zip(("train", "val", "test"), parts)}


def _count(out: Path, spec: DatasetSpec) -> dict:
    import pyarrow.parquet as pq

    rows, shards = 0, 0
    for s in range(spec.n_shards):
        data_path, _ = _shard_paths(out, s)
        if data_path.exists():
            shards += 1
            try:
                rows += pq.ParquetFile(data_path).metadata.num_rows
            except Exception as err:
                raise ValueError(
                    f"shard file {data_path} is unreadable ({type(err).__name__}: {err}); "
                    "rerun the dataset command to solve it again"
                ) from None
    fails = load_failures(out)
    by_cause = fails["cause"].map(_cause_kind).value_counts().to_dict() if len(fails) else {}
    done = sum(len(spec.shard_ids(s)) for s in range(spec.n_shards) if _shard_paths(out, s)[0].exists())
    return {
        "shards_done": shards,
        "n_shards": spec.n_shards,
        "trajectories_done": done,
        "trajectories_solved": rows // spec.K,
        "trajectories_failed": len(fails),
        "rows": rows,
        "convergence": (rows // spec.K) / done if done else None,
        "failures_by_cause": {str(k): int(v) for k, v in by_cause.items()},
    }


def dataset_status(out: str | Path) -> tuple[dict, dict, list[str]]:
    """(manifest, counts of what is on disk, problems) of the dataset at ``out``.

    ``problems`` is empty for a finished dataset whose shards all exist and agree with the
    manifest's counts; otherwise it says what is wrong (a stopped run, missing shards,
    counts that differ), so that a consumer can refuse to train on it.
    """
    out = Path(out)
    manifest = load_manifest(out)
    counts = _count(out, DatasetSpec.from_json(manifest["spec"]))
    problems = []
    if not manifest.get("complete"):
        problems.append("its manifest says complete: false (the run that writes it was stopped or is running)")
    if counts["shards_done"] < counts["n_shards"]:
        problems.append(f"{counts['n_shards'] - counts['shards_done']} of its {counts['n_shards']} shards are missing")
    recorded = manifest.get("counts") or {}
    differ = [k for k in ("rows", "trajectories_done", "trajectories_failed") if recorded.get(k) != counts[k]]
    if manifest.get("complete") and differ:
        problems.append(
            "its shards disagree with the manifest's counts: "
            + ", ".join(f"{k} {counts[k]} on disk, {recorded.get(k)} recorded" for k in differ)
        )
    return manifest, counts, problems


def _cause_kind(cause: str) -> str:
    """``solver: Infeasible_Problem_Detected`` stays; verification details are dropped."""
    return cause if cause.startswith("solver:") else cause.split(":")[0]
