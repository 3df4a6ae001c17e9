"""The driver of a dataset run: the warm-start library, then every missing shard, then the manifest.

:func:`generate` writes (or resumes) a dataset folder; the tasks run on an
:class:`~expert.dataset_executor._Executor` and this process writes every file, so
workers need no shared disk. A rerun with the same spec solves only the shards
that are not on disk.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .dataset_executor import _Executor
from .dataset_files import _discard_unreadable_shards, _shard_paths, _write_manifest, _write_parquet, load_manifest
from .dataset_interrupt import Interrupted, _deferred_sigint
from .dataset_read import _count
from .dataset_spec import FINAL_VELOCITY_COLUMNS, FORMAT, DatasetSpec
from .dataset_worker import _run_library_block, _run_shard
from .quadrotor_ocp import COLD_OPTIONS, OCP_VERSION, WARM_OPTIONS
from .warmstart import SolutionLibrary, Trajectory

__all__ = ["generate", "check_out", "LIBRARY_STAGES"]

LIBRARY_STAGES = (64, 256, 1024, 4096)


def _package_version() -> str:
    try:
        from importlib.metadata import version

        return version("quad2d")
    except Exception:
        import quad2d_env

        return getattr(quad2d_env, "__version__", "unknown")


def _library_stages(size: int) -> list[tuple[int, int]]:
    bounds = [s for s in LIBRARY_STAGES if s < size] + [size] if size > 0 else []
    return [(a, b) for a, b in zip([0] + bounds[:-1], bounds)]


def _build_library(out: Path, spec: DatasetSpec, ex: _Executor, log: Callable[[str], None]) -> tuple[str | None, Any]:
    """Build (or load) ``library.npz``; returns the cache key and a source for workers.

    Workers get the library as a path (local backend: every process loads it once)
    or as arrays in the object store (Ray: the machines may not share a disk).
    """
    if spec.library_n == 0:
        return None, None
    path = out / "library.npz"
    key = f"{spec.content_key()}-{spec.library_n}"

    def source(library: SolutionLibrary, file: Path) -> Any:
        if ex.backend == "ray":
            return ex.put(library.to_arrays())
        if not file.exists():
            library.save(file)
        return str(file)

    if not path.exists():
        trajs: dict[int, Trajectory] = {}
        lib_key, lib_src = None, None
        for a, b in _library_stages(spec.library_n):
            t0 = time.perf_counter()
            ids = list(range(a, b))
            chunk = max(1, math.ceil(len(ids) / (4 * ex.workers)))
            blocks = [ids[i : i + chunk] for i in range(0, len(ids), chunk)]
            for _, _, solved, *_ in ex.map_unordered(
                _run_library_block, [(spec.to_json(), blk, lib_key, lib_src) for blk in blocks]
            ):
                trajs.update(solved)
            if not trajs:
                raise RuntimeError("no library problem converged; check the box and tf bounds")
            library = SolutionLibrary([trajs[j] for j in sorted(trajs)], spec.eps)  # by id: deterministic
            lib_key = f"{key}-stage{b}"
            stage_file = out / f".library-stage{b}.npz"
            lib_src = source(library, stage_file)
            log(f"library: {len(trajs)}/{b} solved in {time.perf_counter() - t0:.1f} s")
        library.save(path)
        for f in out.glob(".library-stage*.npz"):
            f.unlink()
    return key, source(SolutionLibrary.load(path), path)


def check_out(out: str | Path, spec: DatasetSpec) -> None:
    """``ValueError`` unless ``out`` is a new directory or holds (part of) the dataset ``spec``."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} is a file, not a dataset directory")
    if (out / "manifest.json").is_file():
        old = load_manifest(out)
        if old.get("content_key") != spec.content_key():
            raise ValueError(f"{out} holds a different dataset ({old.get('spec')}); choose another --out")


def _new_manifest(spec: DatasetSpec) -> dict:
    """The manifest a run starts with (``complete: false``): the spec, the config, the solver."""
    manifest = {
        "format": FORMAT,
        "package_version": _package_version(),
        "spec": spec.to_json(),
        "content_key": spec.content_key(),
        "eps": spec.eps,
        "seed": spec.seed,
        "K": spec.K,
        "config": {
            "params": dataclasses.asdict(spec.params),
            "initial_box": [list(b) for b in spec.box],
            "substeps": spec.config().substeps,
        },
        "verification": {
            "simulator": "quad2d_env.simulator.Simulator",
            "max_control_period_s": spec.config().dt,
            "tolerance": dataclasses.asdict(spec.tolerance.resolve(spec.config())),
        },
        "solver": {
            "name": "ipopt",
            "cold_options": COLD_OPTIONS,
            "warm_options": WARM_OPTIONS,
            "transcription": "Hermite-Simpson (compressed), piecewise-linear controls",
            "ocp_version": OCP_VERSION,
            "starts": list(spec.starts),
            "agree": spec.agree,
        },
        "complete": False,
    }
    if spec.has_final_velocity or spec.free_attitude:
        manifest["final_state"] = {
            "speed_range_m_s": None if spec.final_speed is None else list(spec.final_speed),
            "direction": "uniform in [0, 2 pi) from +x towards +z" if spec.final_speed is not None else None,
            "free_attitude": spec.free_attitude,
            "columns": FINAL_VELOCITY_COLUMNS if spec.has_final_velocity else [],
        }
    return manifest


def _finish_manifest(manifest: dict, out: Path, spec: DatasetSpec, run: dict) -> None:
    """Add what is on disk (counts, library, ``complete``) and ``run`` (as ``last_run``) to ``manifest``."""
    manifest["counts"] = _count(out, spec)
    if (out / "library.npz").exists():
        with np.load(out / "library.npz") as z:
            manifest["library"] = {
                "problems": spec.library_n,
                "solved": int(len(z["tf"])),
                "stages": [b for _, b in _library_stages(spec.library_n)],
            }
    manifest["complete"] = manifest["counts"]["shards_done"] == spec.n_shards
    manifest["starts"] = _start_summary(out, spec)
    manifest["last_run"] = run


def _start_summary(out: Path, spec: DatasetSpec) -> dict:
    """Over the solved trajectories on disk: which start won how often, the spread of J, how many starts ran
    (fewer than named: the early stop, or a start that does not apply, e.g. no library yet)."""
    import pandas as pd

    from .dataset_read import load_dataset

    cols = ["start", "cost_spread", "starts_run", "starts_failed"]
    first = load_dataset(out, columns=cols).query("node == 0")
    if first.empty:
        return {"trajectories": 0}
    spread = pd.to_numeric(first["cost_spread"])
    return {
        "trajectories": len(first),
        "won_by": {str(k): int(v) for k, v in first["start"].value_counts().items()},
        "cost_spread_median": float(spread.median()),
        "cost_spread_max": float(spread.max()),
        "spread_over_0.1%": int((spread > 1e-3).sum()),
        "starts_run_mean": float(first["starts_run"].mean()),
        "fewer_starts_than_named": int((first["starts_run"] < len(spec.starts)).sum()),
        "failed_starts": int(first["starts_failed"].sum()),
    }


def generate(
    spec: DatasetSpec,
    out: str | Path,
    workers: int | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Generate (or resume) the dataset ``spec`` into ``out``; returns the final manifest.

    Raises:
        ValueError: ``out`` holds a dataset with a different content (eps, seed, K, box, ...).
        Interrupted: SIGINT stopped the run; the manifest says ``complete: false`` and a rerun resumes.
    """
    out = Path(out)
    check_out(out, spec)
    (out / "shards").mkdir(parents=True, exist_ok=True)
    log = log or (lambda msg: print(msg, file=sys.stderr))
    workers = int(workers or os.cpu_count() or 1)
    for stale in (out / "shards").glob(".*.tmp"):
        stale.unlink()
    manifest = _new_manifest(spec)
    _write_manifest(out, manifest)
    # Single-threaded BLAS in every worker: one solve per core (inherited by spawned processes).
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    ex = _Executor(backend, workers, ray_address)
    started = time.perf_counter()
    try:
        with _deferred_sigint() if ex.in_process else contextlib.nullcontext():
            library_s, solve_s, solved_in_run = _solve_all(out, spec, ex, log, progress, started)
    except KeyboardInterrupt:
        ex.stop()
        manifest["counts"] = _count(out, spec)
        _write_manifest(out, manifest)  # complete: false, with what is on disk
        c = manifest["counts"]
        raise Interrupted(
            f"interrupted: {c['shards_done']} of {c['n_shards']} shards are written in {out}; "
            "run the same command again to resume"
        ) from None
    finally:
        ex.close()
    _finish_manifest(
        manifest,
        out,
        spec,
        {
            "backend": backend,
            "workers": workers,
            "wall_s": time.perf_counter() - started,
            "library_s": library_s,
            "solve_s": solve_s,
            "trajectories": solved_in_run,
            "solves_per_s": solved_in_run / solve_s if solve_s > 0 else None,
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        },
    )
    _write_manifest(out, manifest)
    return manifest


def _solve_all(
    out: Path, spec: DatasetSpec, ex: _Executor, log: Callable[[str], None], progress: bool, started: float
) -> tuple:
    """The library, then every missing shard; returns (library seconds, shard seconds, trajectories solved)."""
    from tqdm import tqdm

    lib_key, lib_src = _build_library(out, spec, ex, log)
    library_s = time.perf_counter() - started
    _discard_unreadable_shards(out, spec, log)
    todo = [s for s in range(spec.n_shards) if not _shard_paths(out, s)[0].exists()]
    done_before = spec.n - sum(len(spec.shard_ids(s)) for s in todo)
    bar = tqdm(
        total=spec.n,
        initial=done_before,
        unit="traj",
        disable=not progress,
        dynamic_ncols=True,
        desc=f"eps={spec.eps:g}",
    )
    t0, solved_now, ok_now = time.perf_counter(), 0, 0
    for _, shard, rows, fails, n_ids, _secs in ex.map_unordered(
        _run_shard, [(spec.to_json(), s, lib_key, lib_src) for s in todo]
    ):
        data_path, fail_path = _shard_paths(out, shard)
        _write_parquet(fail_path, fails)  # failures first: the data file marks the shard done
        _write_parquet(data_path, rows)
        solved_now += n_ids
        ok_now += n_ids - len(fails)
        rate = solved_now / max(time.perf_counter() - t0, 1e-9)
        bar.set_postfix({"solves/s": f"{rate:.1f}", "converged": f"{100 * ok_now / solved_now:.2f}%"})
        bar.update(n_ids)
    bar.close()
    return library_s, time.perf_counter() - t0, solved_now
