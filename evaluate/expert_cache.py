"""The expert's answers on disk: one cache and one kind of shipped table, keyed on everything that made them.

Every expert table of the evaluation goes through :func:`lookup`: the box suite's optimal
times (:mod:`evaluate.references`) and the course suite's multi-phase optimum
(:mod:`evaluate.course_suite`). A table is a list of *items* (one start, one course), each
answered by one *row* (a dict of numbers).

**Keys.** Each item has its own key (:func:`item_key`): the sha256 of a canonical JSON of
the table's kind, the expert's problem version (:data:`expert.quadrotor_ocp.OCP_VERSION`),
what the expert reads of the configuration (:func:`expert.quadrotor_ocp.solver_inputs`:
physics, verification step, arrival criterion, flight box), the solve's settings (eps, K,
final-time bounds, ...) and the item's numbers, in order and exactly (floats as their hex).
Any change of physics, order, course or code version gives another key, so a fresh solve,
never another problem's answer.

**Cache.** One JSON file per item, ``<cache>/<kind>/<key>.json``, written atomically (a
temporary file, then :func:`os.replace`: a kill or a concurrent writer never leaves half a
file). It holds the row, the key's fields, where the row came from (``solved``, or the
shipped file and its sha256) and the sha256 of the row. A file that cannot be read, holds
another key or does not match its own hash is named in a warning and solved again.

**Shipped tables.** CSV package data in ``evaluate/reference_times``: a ``key`` column and
the row's columns, under a first line ``# sha256 <hex>`` of the rest of the file (written by
:func:`write_shipped`). A file whose content does not match its hash is named in a warning
and never read. On its first use in a process (per content hash), :data:`SPOT_CHECKS` of the
rows asked for are solved again; if any differs, a warning, and the file is not used.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quad2d_env.config import Quad2DConfig

__all__ = [
    "ExpertTable",
    "SHIPPED_FOLDER",
    "SPOT_CHECKS",
    "item_key",
    "lookup",
    "read_shipped",
    "shipped_dir",
    "shipped_names",
    "write_shipped",
]

SHIPPED_FOLDER = "reference_times"
"""The package folder (in ``evaluate``) of the shipped tables."""
SPOT_CHECKS = 3
"""Rows of a shipped table solved again on its first use in a process."""
SPOT_RTOL = 1e-5
"""How close a spot check must come (relative and absolute): IPOPT stops at tol 1e-7 on the optimality
conditions, and a warm start from a library rebuilt on another machine (the kernel is built for its CPU)
lands within ~1e-5 of the same optimum; a changed expert moves an answer by far more."""
_HEADER = "# sha256 "
_checked: dict[tuple[str, str], bool] = {}
"""(shipped file, its sha256) spot-checked in this process: True where it matched the expert."""


def _canonical(value: Any) -> Any:
    """``value`` as JSON-able data that is equal exactly when the numbers are (floats as hex, order kept)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _canonical(dataclasses.asdict(value))
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, np.ndarray):
        return {"shape": list(value.shape), "values": [_canonical(v) for v in value.ravel().tolist()]}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, (bool, np.bool_)) or value is None or isinstance(value, str):
        return value if not isinstance(value, np.bool_) else bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value).hex()
    raise TypeError(f"cannot key on a {type(value).__name__}: {value!r}")


def item_key(kind: str, config: Quad2DConfig, settings: Mapping[str, Any], item: Mapping[str, Any]) -> str:
    """The cache key of one item of a table of ``kind`` (see the module docstring)."""
    from expert.quadrotor_ocp import OCP_VERSION, solver_inputs

    payload = {
        "kind": kind,
        "version": OCP_VERSION,
        "config": solver_inputs(config),
        "settings": dict(settings),
        "item": dict(item),
    }
    text = json.dumps(_canonical(payload), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


@dataclasses.dataclass(frozen=True)
class ExpertTable:
    """One kind of expert table: how its rows are solved and compared.

    ``solve(items) -> rows`` must be picklable (a module-level function or a
    :func:`functools.partial` of one): it runs in worker processes.
    """

    kind: str
    """The cache's sub-folder and the key's first field."""
    columns: tuple[str, ...]
    """The row's columns, as cached and shipped."""
    solve: Callable[[Sequence[Any]], list[dict]]
    """Rows for items, solved afresh."""
    numbers: tuple[str, ...]
    """The columns compared (within :data:`SPOT_RTOL`, nan equal to nan) by the spot checks."""
    desc: str = "expert"
    """The progress bar's label."""
    prepare: Callable[[], Any] | None = None
    """Run once in this process before any solve: builds what every solve shares (and returns it)."""
    install: Callable[[Any], None] | None = None
    """Puts what ``prepare`` returned into a worker process (a spawned one, or on Ray), before its first solve:
    such a worker starts empty, and building it there again (a library of cold solves) would cost far more."""


def _row_hash(row: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(_canonical(row), sort_keys=True).encode()).hexdigest()


def _atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (a reader never sees part of it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _read_cached(path: Path, key: str, columns: Sequence[str]) -> tuple[dict, str] | None:
    """The cached row of ``key`` at ``path`` and its source, or None (absent; unreadable or altered: with a
    warning naming the file)."""
    if not path.is_file():
        return None
    try:
        entry = json.loads(path.read_text())
        row = entry["row"]
        source = str(entry["source"])
        ok = entry["key"] == key and entry["sha256"] == _row_hash(row) and set(row) == set(columns)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        warnings.warn(f"the expert cache file {path} cannot be read ({exc}): solving it again", stacklevel=4)
        return None
    if not ok:
        warnings.warn(f"the expert cache file {path} does not match its key or hash: solving it again", stacklevel=4)
        return None
    return {c: (math.nan if row[c] is None else row[c]) for c in columns}, source


def _write_cached(path: Path, key: str, row: Mapping[str, Any], columns: Sequence[str], source: str) -> None:
    clean = {c: _plain(row[c]) for c in columns}
    _atomic_write(path, json.dumps({"key": key, "source": source, "sha256": _row_hash(clean), "row": clean}))


def _plain(value: Any) -> Any:
    """A JSON value for a row's cell (nan as null)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return None if math.isnan(value) else float(value)
    return value


def write_shipped(path: Path, frame: pd.DataFrame) -> Path:
    """Write ``frame`` (a ``key`` column and the rows) as a shipped table, its content hash on the first line."""
    if "key" not in frame.columns:
        raise ValueError(f"a shipped expert table needs a 'key' column, got {list(frame.columns)}")
    body = frame.to_csv(index=False)
    _atomic_write(Path(path), f"{_HEADER}{hashlib.sha256(body.encode()).hexdigest()}\n{body}")
    return Path(path)


def shipped_dir() -> Traversable:
    """The folder of the shipped tables: ``evaluate/reference_times`` in the package."""
    from importlib import resources

    return resources.files("evaluate").joinpath(SHIPPED_FOLDER)


def shipped_names(prefix: str) -> list[str]:
    """The shipped tables whose file name starts with ``prefix``, sorted."""
    return sorted(e.name for e in shipped_dir().iterdir() if e.name.startswith(prefix) and e.name.endswith(".csv"))


def read_shipped(name: str) -> tuple[pd.DataFrame, str] | None:
    """The shipped table ``name`` (indexed by key) and its sha256, or None: absent, or altered (with a warning)."""
    entry = shipped_dir().joinpath(name)
    if not entry.is_file():
        return None
    text = entry.read_text()
    head, _, body = text.partition("\n")
    digest = hashlib.sha256(body.encode()).hexdigest()
    if head != f"{_HEADER}{digest}":
        warnings.warn(
            f"the shipped expert table {name} does not match its content hash (edited by hand?): not used",
            stacklevel=3,
        )
        return None
    return pd.read_csv(io.StringIO(body), dtype={"key": str}).set_index("key"), digest


def _source(name: str, digest: str) -> str:
    """The source recorded for a row taken from the shipped table ``name`` of content hash ``digest``."""
    return f"shipped {name} sha256 {digest}"


def _rows_match(table: ExpertTable, a: Mapping, b: Mapping) -> bool:
    x = np.array([a[c] for c in table.numbers], float)
    y = np.array([b[c] for c in table.numbers], float)
    return bool(np.allclose(x, y, rtol=SPOT_RTOL, atol=SPOT_RTOL, equal_nan=True))


def _from_shipped(
    table: ExpertTable, loaded: Mapping[str, tuple[pd.DataFrame, str]], items: Sequence[Any], keys: Sequence[str]
) -> dict[int, tuple[dict, str]]:
    """Rows (and their source) that the shipped tables hold, by index; spot-checked (see the module docstring)."""
    found: dict[int, tuple[dict, str]] = {}
    for name, (frame, digest) in loaded.items():
        hits = [i for i, k in enumerate(keys) if k in frame.index and i not in found]
        if not hits:
            continue
        rows = {i: {c: frame.at[keys[i], c] for c in table.columns} for i in hits}
        if (name, digest) not in _checked:
            # Which rows are checked follows from the content: an edit that re-hashes the file moves the checks.
            rng = np.random.default_rng(int(digest[:16], 16))
            picks = sorted(rng.choice(hits, min(SPOT_CHECKS, len(hits)), replace=False).tolist())
            if table.prepare is not None:
                table.prepare()
            fresh = table.solve([items[i] for i in picks])
            _checked[name, digest] = all(_rows_match(table, f, rows[i]) for f, i in zip(fresh, picks))
            if not _checked[name, digest]:
                warnings.warn(
                    f"the shipped expert table {name} does not match the expert at its rows {picks}: "
                    "solving them instead",
                    stacklevel=3,
                )
        if _checked[name, digest]:
            found.update({i: (row, _source(name, digest)) for i, row in rows.items()})
    return found


def _solve_all(
    table: ExpertTable,
    items: Sequence[Any],
    workers: int,
    progress: bool,
    prepared: Any = None,
    backend: str = "local",
    ray_address: str | None = None,
) -> list[dict]:
    """Solve every item, in chunks on an :class:`expert.executor.Executor` (each solve is independent);
    ``prepared`` (what ``table.prepare`` returned) goes to each worker through ``table.install``."""
    from tqdm.auto import tqdm

    from expert.executor import Executor

    items = list(items)
    bar = tqdm(total=len(items), desc=table.desc, disable=not progress, unit="solve")
    size = max(1, min(10, -(-len(items) // (4 * max(workers, 1)))))  # several chunks per worker
    chunks = [items[i : i + size] for i in range(0, len(items), size)]
    local = backend == "local" and (workers <= 1 or len(chunks) <= 1)
    install = None if local else table.install  # here, ``prepare`` already made it
    processes = 1 if local else min(workers, len(chunks))
    with Executor(backend, processes, ray_address, install, () if install is None else (prepared,)) as ex:
        parts = ex.map(table.solve, [(chunk,) for chunk in chunks], lambda part: bar.update(len(part)))
    bar.close()
    return [row for part in parts for row in part]


def lookup(
    table: ExpertTable,
    items: Sequence[Any],
    keys: Sequence[str],
    cache: Path | None,
    shipped: Sequence[str] = (),
    workers: int = 1,
    progress: bool = False,
    *,
    backend: str = "local",
    ray_address: str | None = None,
) -> pd.DataFrame:
    """The rows of ``items`` (keys ``keys``), in order, with a ``source`` column: from the cache folder
    ``cache`` (None: no cache), else the shipped tables ``shipped``, else solved (``workers``, ``backend``,
    ``ray_address``: :class:`expert.executor.Executor`); all but the cached are written to the cache.
    See the module docstring."""
    if len(items) != len(keys):
        raise ValueError(f"lookup: {len(items)} items but {len(keys)} keys")
    folder = None if cache is None else Path(cache) / table.kind
    loaded = {name: got for name in shipped if (got := read_shipped(name)) is not None}
    current = {name: _source(name, digest) for name, (_, digest) in loaded.items()}
    rows: dict[int, tuple[dict, str]] = {}
    for i, key in enumerate(keys):
        hit = None if folder is None else _read_cached(folder / f"{key}.json", key, table.columns)
        # A row copied from a shipped table that has changed since is not kept: the table is the authority.
        if hit is not None and not any(hit[1].startswith(f"shipped {n} ") and hit[1] != s for n, s in current.items()):
            rows[i] = hit
    missing = [i for i in range(len(items)) if i not in rows]
    new: dict[int, tuple[dict, str]] = {}
    if loaded and missing:
        hits = _from_shipped(table, loaded, [items[i] for i in missing], [keys[i] for i in missing])
        new.update({missing[j]: hit for j, hit in hits.items()})
    unsolved = [i for i in missing if i not in new]
    if unsolved:
        prepared = None if table.prepare is None else table.prepare()  # here once; the workers get it
        solved = _solve_all(table, [items[i] for i in unsolved], workers, progress, prepared, backend, ray_address)
        new.update({i: (row, "solved") for i, row in zip(unsolved, solved)})
    if folder is not None:
        for i, (row, source) in new.items():
            _write_cached(folder / f"{keys[i]}.json", keys[i], row, table.columns, source)
    rows.update(new)
    frame = pd.DataFrame([rows[i][0] for i in range(len(items))], columns=list(table.columns))
    frame["source"] = [rows[i][1] for i in range(len(items))]
    return frame
