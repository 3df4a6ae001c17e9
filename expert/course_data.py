"""Expert data on the course distribution: every phase of the multi-phase optimum of random courses (issue 24).

    python -m expert.course_data --courses 1500 --seed 20000 --eps 0.2 --plan-radius 0.3 \\
        --out data/course_eps0.2

The final-velocity dataset (``expert.dataset --final-speed``) samples starts from the
paper's box and final velocities from a speed range; a course flies neither
distribution: each leg starts where the last gate was passed, with that gate's pass
velocity and attitude, and ends with the velocity the next leg wants. This command
solves the course problem (:func:`expert.course_ocp.solve_course`) of
``random_course(seed + i)`` for ``i < courses`` and writes each phase as one
final-velocity trajectory in the format of the expert datasets
(:data:`~expert.dataset_spec.DATA_COLUMNS` plus ``vx_f, vz_f``): states relative to the
phase's pass point (where the optimum crosses the gate, within ``plan_radius`` of its
centre; the last phase's: the stop), the goal the pass velocity (the last: rest). So a
goal-conditioned G&CNet trained on it is asked, at every state of an optimal course, for
the control that reaches the next pass point with the planned velocity: what
:class:`policies.waypoint_policy.WaypointPolicy` asks it when the planner is
:class:`expert.course_policy.ExpertPassVelocities` with the same ``plan_radius``.

With ``--starts FILE`` (DAgger, :mod:`train.course_dagger`) problem ``i`` is instead row
``i`` of a Parquet table with columns ``seed``, ``gate`` and the absolute state
(:data:`~quad2d_env.dynamics.STATE_NAMES`): the rest of ``random_course(seed)`` from
waypoint ``gate`` on, flown from that state (a state a network visited). The file's
sha256 is part of the spec.

Row ``traj_id`` is ``16 * i + phase`` (courses have at most 16 waypoints); ``course``
and ``phase`` are columns too. :func:`load_course_splits` splits 80/10/10 by course, so
no course has phases in two splits. Courses are solved in chunks of ``chunk`` (one
Parquet file each, written whole or not at all): a killed run, started again with the
same command, solves only the chunks not yet written; a folder holding a dataset of other
settings is refused, naming the options that differ. A course that does not solve is
recorded in the chunk's failures file with its cause, and never written as data.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from quad2d_env.config import Quad2DConfig, QuadParams
from quad2d_env.courses import random_course
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES

from .course_ocp import solve_course
from .dataset_files import _write_parquet
from .dataset_read import split_ids
from .dataset_spec import DATA_COLUMNS, FINAL_VELOCITY_COLUMNS
from .executor import Executor, add_backend_arguments

__all__ = [
    "FORMAT",
    "CourseDataSpec",
    "course_rows",
    "make_course_data",
    "load_course_splits",
    "is_course_data",
    "check_out",
]

FORMAT = "quad2d-course-dataset/1"
PHASES_PER_COURSE = 16
"""``traj_id = 16 * course index + phase``: room for every course of :func:`random_course`'s default (<= 6)."""


@dataclass(frozen=True)
class CourseDataSpec:
    """Everything that determines a course dataset's content (its manifest records it)."""

    courses: int
    eps: float
    seed: int = 20_000
    plan_radius: float = 0.3
    K: int = 81
    chunk: int = 50
    starts: str | None = None
    """A Parquet table of starts (``seed``, ``gate``, the absolute state), one problem each; None: whole courses."""
    starts_sha256: str | None = None

    def __post_init__(self) -> None:
        for name in ("courses", "seed", "K", "chunk"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"{name} must be an integer, got {v!r}")
        if self.courses < 1 or self.seed < 0 or self.K < 3 or self.chunk < 1:
            raise ValueError(
                f"need courses >= 1, seed >= 0, K >= 3 and chunk >= 1, got courses={self.courses}, "
                f"seed={self.seed}, K={self.K}, chunk={self.chunk}"
            )
        if not 0.0 <= float(self.eps) <= 1.0:
            raise ValueError(f"eps must lie in [0, 1], got {self.eps!r}")
        if not (math.isfinite(self.plan_radius) and self.plan_radius > 0):
            raise ValueError(f"plan_radius must be a number > 0 m, got {self.plan_radius!r}")
        object.__setattr__(self, "eps", float(self.eps))
        object.__setattr__(self, "plan_radius", float(self.plan_radius))
        if self.starts is not None:
            from policies.model_files import sha256_file

            table = _read_starts(self.starts)
            if len(table) != self.courses:
                raise ValueError(f"starts file {self.starts} has {len(table)} rows, but courses={self.courses}")
            sha = sha256_file(Path(self.starts))
            if self.starts_sha256 is not None and self.starts_sha256 != sha:
                raise ValueError(f"starts file {self.starts} changed since this dataset was begun (sha256 {sha})")
            object.__setattr__(self, "starts_sha256", sha)

    def course_seed(self, index: int) -> int:
        """The ``random_course`` seed of problem ``index``."""
        return self.seed + index if self.starts is None else int(_read_starts(self.starts)["seed"].iloc[index])

    def problem(self, index: int, config: Quad2DConfig) -> tuple[np.ndarray, np.ndarray, float]:
        """Problem ``index``: its absolute start state, the waypoints to fly through, and the course's radius."""
        course = random_course(self.course_seed(index), config=config)
        if self.starts is None:
            return np.asarray(course.start), np.asarray(course.gates), course.radius
        row = _read_starts(self.starts).iloc[index]
        state = row[list(STATE_NAMES)].to_numpy(np.float64)
        return state, np.asarray(course.gates[int(row["gate"]) :]), course.radius

    @property
    def n_chunks(self) -> int:
        return math.ceil(self.courses / self.chunk)

    def chunk_ids(self, chunk: int) -> range:
        return range(chunk * self.chunk, min((chunk + 1) * self.chunk, self.courses))


_STARTS_CACHE: dict[str, pd.DataFrame] = {}


def _read_starts(path: str) -> pd.DataFrame:
    if path not in _STARTS_CACHE:
        if not Path(path).is_file():
            raise ValueError(f"no starts file at {path} (a Parquet table of seed, gate and the state)")
        try:
            table = pd.read_parquet(path)
        except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
            raise ValueError(f"starts file {path} is not a readable Parquet table: {exc}") from None
        missing = {"seed", "gate", *STATE_NAMES} - set(table.columns)
        if missing:
            raise ValueError(f"starts file {path} lacks the columns {sorted(missing)}")
        _STARTS_CACHE[path] = table
    return _STARTS_CACHE[path]


def _install_starts(path: str, table: pd.DataFrame) -> None:
    """In a worker process: the driver's starts table, so that no worker reads (or needs) its file."""
    _STARTS_CACHE[path] = table


def course_rows(index: int, spec: CourseDataSpec, config: Quad2DConfig) -> tuple[pd.DataFrame, str | None]:
    """Problem ``index``'s phases as dataset rows, or an empty frame and the cause of its failure."""
    start, gates, course_radius = spec.problem(index, config)
    radius = min(spec.plan_radius, course_radius)
    sol = solve_course(start, gates, spec.eps, spec.K, gate_radius=radius, config=config)
    if not sol.success or sol.trajectory is None:
        return pd.DataFrame(columns=_COLUMNS), f"{sol.status}: {sol.cause}"
    frames = []
    for p, phase in enumerate(sol.trajectory.phases):
        x = phase.x.copy()
        x[:, :2] -= sol.pass_states[p, :2]
        k = len(phase.t)
        cols = {
            "traj_id": np.full(k, PHASES_PER_COURSE * index + p, dtype=np.int64),
            "node": np.arange(k, dtype=np.int32),
            "t": phase.t,
            **{name: x[:, j] for j, name in enumerate(STATE_NAMES)},
            **{name: phase.u[:, j] for j, name in enumerate(CONTROL_NAMES)},
            "tf": np.full(k, phase.tf),
            "eps": np.full(k, spec.eps),
            "cost": np.full(k, sol.cost),
            "status": np.full(k, sol.status, dtype=object),
            "rung": np.full(k, sol.guess, dtype=object),
            "iterations": np.full(k, sol.iterations, dtype=np.int32),
            "vx_f": np.full(k, sol.pass_velocities[p, 0]),
            "vz_f": np.full(k, sol.pass_velocities[p, 1]),
            "course": np.full(k, index, dtype=np.int64),
            "phase": np.full(k, p, dtype=np.int32),
        }
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True), None


_COLUMNS = [*DATA_COLUMNS, *FINAL_VELOCITY_COLUMNS, "course", "phase"]


def _paths(out: Path, chunk: int) -> tuple[Path, Path]:
    return out / "chunks" / f"courses-{chunk:05d}.parquet", out / "chunks" / f"failures-{chunk:05d}.parquet"


def _solve_chunk(spec: CourseDataSpec, chunk: int) -> tuple[int, pd.DataFrame, pd.DataFrame]:
    """Chunk ``chunk``'s rows and failures; the driver writes them (a worker needs no shared disk)."""
    config = Quad2DConfig()
    frames, failures = [], []
    for i in spec.chunk_ids(chunk):
        try:
            rows, cause = course_rows(i, spec, config)
        except ValueError as exc:  # a start the problem refuses (outside the flight box): recorded, not used
            rows, cause = pd.DataFrame(columns=_COLUMNS), f"refused: {exc}"
        if cause is None:
            frames.append(rows)
        else:
            failures.append({"course": i, "seed": spec.course_seed(i), "cause": cause})
    data = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=_COLUMNS)
    return chunk, data, pd.DataFrame(failures, columns=["course", "seed", "cause"])


def _manifest(spec: CourseDataSpec, params: QuadParams) -> dict:
    body = {"format": FORMAT, "spec": asdict(spec), "params": asdict(params)}
    key = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:16]
    return {**body, "eps": spec.eps, "seed": spec.seed, "content_key": key}


_OPTIONS = {
    "courses": "--courses",
    "eps": "--eps",
    "seed": "--seed",
    "plan_radius": "--plan-radius",
    "K": "--K",
    "chunk": "--chunk",
    "starts": "--starts",
    "starts_sha256": "the --starts file's sha256",
}
"""The command's option of each :class:`CourseDataSpec` field, to name what differs from a dataset on disk."""


def _differences(old: dict, new: dict) -> list[str]:
    """What differs between the manifest ``old`` on disk and ``new`` asked for, as the options that set it."""
    there, here = old.get("spec") or {}, new["spec"]
    named = [f"{_OPTIONS.get(k, k)} {there.get(k)} there, {here.get(k)} here" for k in here if there.get(k) != here[k]]
    p_there, p_here = old.get("params") or {}, new["params"]
    return named + [
        f"the drone's {k} {p_there.get(k)} there, {p_here[k]} here (quad2d_env.config.QuadParams)"
        for k in p_here
        if p_there.get(k) != p_here[k]
    ]


def check_out(out: str | Path, spec: CourseDataSpec) -> None:
    """``ValueError`` unless ``out`` can become a folder or holds (part of) the course dataset ``spec``:
    checked before any work, so that a refused run writes nothing."""
    out = Path(out)
    on_disk = next(p for p in (out, *out.parents) if p.exists())
    if not on_disk.is_dir():
        raise ValueError(f"{on_disk} is a file, not a dataset folder")
    path = out / "manifest.json"
    if not path.exists():
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError) as exc:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"{path} is unreadable ({exc}); choose another --out or remove it") from None
    if old.get("format") != FORMAT:
        raise ValueError(
            f"{out} holds a dataset of format {old.get('format')!r}, not a course dataset; choose another --out"
        )
    differ = _differences(old, _manifest(spec, Quad2DConfig().params))
    if differ:
        raise ValueError(
            f"{out} holds a course dataset of another spec: {'; '.join(differ)}. Rerun with its settings"
            " to resume it, or choose another --out"
        )


def make_course_data(
    spec: CourseDataSpec,
    out: str | Path,
    workers: int = 1,
    progress: bool = True,
    backend: str = "local",
    ray_address: str | None = None,
) -> dict:
    """Solve every chunk of ``spec`` not yet in ``out`` (resumable); returns the manifest with its counts.

    The chunks are tasks of an :class:`~expert.executor.Executor` (``workers`` processes, or Ray at
    ``ray_address``); this process writes each chunk's files as it completes, failures first (the
    data file marks the chunk done)."""
    out = Path(out)
    check_out(out, spec)
    manifest = _manifest(spec, Quad2DConfig().params)
    path = out / "manifest.json"
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**manifest, "complete": False}, indent=2))
    todo = [c for c in range(spec.n_chunks) if not _paths(out, c)[0].exists()]
    bar = tqdm(total=spec.n_chunks, initial=spec.n_chunks - len(todo), desc="course chunks", disable=not progress)
    # The starts table goes to each worker with the tasks, so that none reads (or needs) its file.
    starts = () if spec.starts is None else (spec.starts, _read_starts(spec.starts))
    install = None if spec.starts is None else _install_starts
    with Executor(backend, workers, ray_address, install, starts) as ex:
        for chunk, data, fails in ex.map_unordered(_solve_chunk, [(spec, c) for c in todo]):
            data_path, fail_path = _paths(out, chunk)
            _write_parquet(fail_path, fails)
            _write_parquet(data_path, data)
            bar.update()
    bar.close()
    failures = pd.concat([pd.read_parquet(_paths(out, c)[1]) for c in range(spec.n_chunks)], ignore_index=True)
    counts = {
        "courses": spec.courses,
        "solved": spec.courses - len(failures),
        "failed": len(failures),
        "failures_by_cause": failures["cause"].value_counts().to_dict() if len(failures) else {},
    }
    manifest = {**manifest, "complete": True, "counts": counts}
    path.write_text(json.dumps(manifest, indent=2))
    return manifest


def is_course_data(path: str | Path) -> bool:
    """Whether ``path`` holds a dataset of this module (its manifest says so)."""
    manifest = Path(path) / "manifest.json"
    return manifest.is_file() and json.loads(manifest.read_text()).get("format") == FORMAT


def load_course_splits(path: str | Path, seed: int = 0) -> tuple[dict[str, pd.DataFrame], dict]:
    """The course dataset at ``path`` split 80/10/10 by course (``seed``), without each phase's last node.

    The last node of a phase is the pass itself, where the control belongs to the next
    phase: as in ``train.bc.load_splits``, it is not a training pair. An unfinished
    dataset is a ``ValueError`` naming the command that finishes it.
    """
    path = Path(path)
    manifest = json.loads((path / "manifest.json").read_text())
    if manifest.get("format") != FORMAT:
        raise ValueError(f"{path} is not a course dataset (format {manifest.get('format')!r}, expected {FORMAT!r})")
    spec = CourseDataSpec(**manifest["spec"])
    missing = [c for c in range(spec.n_chunks) if not _paths(path, c)[0].exists()]
    if missing:
        raise ValueError(
            f"the course dataset at {path} is incomplete: {len(missing)} of {spec.n_chunks} chunks missing "
            f"(first {missing[0]}); rerun python -m expert.course_data with its spec to finish it"
        )
    frame = pd.concat([pd.read_parquet(_paths(path, c)[0]) for c in range(spec.n_chunks)], ignore_index=True)
    if frame.empty:
        raise ValueError(f"the course dataset at {path} holds no solved course")
    frame = frame[frame["node"] < frame.groupby("traj_id")["node"].transform("max")]
    ids = split_ids(frame["course"].unique(), seed=seed)
    splits = {name: frame[frame["course"].isin(part)].reset_index(drop=True) for name, part in ids.items()}
    return splits, manifest


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The options that name files and counts, checked before the spec reads the starts (``parser.error``)."""
    from .dataset import check_not_shipped

    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    try:
        check_not_shipped(args.out)
    except ValueError as exc:
        parser.error(f"--out: {exc}")
    if args.starts is None:
        return
    try:
        rows = len(_read_starts(str(args.starts)))
    except ValueError as exc:
        parser.error(f"--starts: {exc}")
    if rows != args.courses:
        parser.error(f"--starts {args.starts} has {rows} rows but --courses is {args.courses}: one problem per row")


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], prog="python -m expert.course_data")
    parser.add_argument("--courses", type=int, required=True, help="random courses to solve")
    parser.add_argument("--eps", type=float, required=True, help="the cost's power weight in [0, 1]")
    parser.add_argument("--seed", type=int, default=CourseDataSpec.seed, help="course i is random_course(seed + i)")
    parser.add_argument(
        "--plan-radius", type=float, default=CourseDataSpec.plan_radius, help="pass each gate within this radius, m"
    )
    parser.add_argument("--K", type=int, default=CourseDataSpec.K, help="Hermite-Simpson nodes per phase")
    parser.add_argument("--chunk", type=int, default=CourseDataSpec.chunk, help="courses per file")
    parser.add_argument(
        "--starts", type=Path, default=None, help="a Parquet table of starts (seed, gate, state); --courses: its rows"
    )
    parser.add_argument("--workers", type=int, default=1)
    add_backend_arguments(parser)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    _check_args(parser, args)
    try:
        spec = CourseDataSpec(
            args.courses,
            args.eps,
            args.seed,
            args.plan_radius,
            args.K,
            args.chunk,
            None if args.starts is None else str(args.starts),
        )
    except ValueError as exc:
        parser.error(str(exc))
    try:
        check_out(args.out, spec)
    except ValueError as exc:
        parser.error(f"--out: {exc}")
    manifest = make_course_data(spec, args.out, args.workers, backend=args.backend, ray_address=args.ray_address)
    print(json.dumps(manifest["counts"]))
    return manifest


if __name__ == "__main__":
    main(sys.argv[1:])
