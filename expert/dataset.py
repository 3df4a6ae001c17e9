"""The paper's dataset: optimal trajectories from initial states sampled in a box.

    python -m expert.dataset --n 250000 --eps 0.2 --out data/eps0.2 --seed 0
    python -m expert.dataset ... --backend ray [--ray-address HOST:PORT]

Layout of ``--out``::

    manifest.json                 config, eps, seed, K, package version, counts
    library.npz                   warm-start library (solved from the same seed)
    shards/shard-00000.parquet    every state-control pair of trajectories [0, S)
    shards/failures-00000.parquet the failed trajectories of that range, with cause

Consecutive manoeuvres: ``--final-speed MAX`` (or ``MIN MAX``) ends trajectory ``i``
at a velocity of speed uniform in [MIN, MAX] (MIN defaults to 0) and direction
uniform in [0, 2 pi) (from +x towards +z), drawn from ``SeedSequence(seed,
spawn_key=(3, 0, i))``, a stream of its own, so the initial states are those of
the same seed without the option; ``--free-attitude`` leaves the final pitch and
rate free. Both are recorded in the manifest's spec (and so in its content key),
and the shards gain the columns ``vx_f`` and ``vz_f``. Not every velocity in the
box can be reached: with the paper's thrust and drag the drone cannot climb faster
than ``(2 F_max / m - g) / beta`` (4.55 m/s), so such problems are recorded failures.
Without the options the spec, the manifest and the shards are what they were before
the options existed.

Multi-start: every problem is solved from several starts and the cheapest
verified solution is kept (:mod:`expert.multistart`); ``--starts`` names them (a preset
such as ``default`` or ``single``, or ``nearest,mirror,cold``), ``--agree RTOL`` stops a
problem's starts once two agree (``none``: every start), after the first ``--min-starts N``
(3: nearest, mirror, cold). These, and the expert's
``OCP_VERSION``, are in the spec: a folder of other starts (or of an older expert) is
another dataset and is refused. Each row records the winning ``start``, the relative
``cost_spread`` of J over the starts, ``starts_run`` and ``starts_failed``; the manifest
counts the winners.

Trajectory ``i``'s initial state is drawn from ``SeedSequence(seed, spawn_key=(0, i))``,
so it does not depend on which worker solves it or when. Shard ``j`` holds the
ids ``[S j, S (j + 1))``; it is written to a temporary file, flushed and
renamed (``os.replace``), its failures file first and its data file last, so a
shard exists completely or not at all. A killed run started again with the
same arguments solves only the missing shards: nothing lost, nothing duplicated,
and the same seed gives the same files.

Speed: every worker solves with a :class:`~expert.warmstart.SolutionLibrary`
built first, in stages (64, 256, 1024, 4096 trajectories by default, never
more than ``--n``), each stage warm-started from the previous ones; its
initial states come from the same seed on a separate stream
(``spawn_key=(1, j)``), so it is deterministic too. Determinism is bitwise on
one machine and software stack (IPOPT, MUMPS and BLAS are run single-threaded);
another CPU may differ in the last digits, within the solver tolerance.

Parallelism: ``--workers`` processes (default: all cores), or ``--backend ray``
on an existing cluster (``--ray-address``) or a local one. Ray re-runs a task
whose worker dies; shards are written by the driver, so workers need no shared disk.

Interrupts: Ctrl-C (SIGINT) stops the run after the trajectory being solved,
with a message and exit status 130; the rerun resumes exactly. CasADi would
turn a SIGINT that lands inside IPOPT into a failed solve, which the retry
ladder then answers with another rung, so a process that solves (the command
itself with ``--workers 1``, every local worker) only records the signal and
stops between trajectories (see :mod:`expert.dataset_interrupt`).

The code is split by responsibility; this module is the command and re-exports
the public names: :mod:`expert.dataset_spec` (the spec, the seeded draws, the
columns), :mod:`expert.dataset_worker` (solving a shard or library block),
:mod:`expert.dataset_executor` (:class:`expert.executor.Executor`, in process, a process
pool or Ray, with the run's stop signal),
:mod:`expert.dataset_run` (:func:`generate`: library, shards, manifest),
:mod:`expert.dataset_files` (atomic writes, the manifest, damaged shards),
:mod:`expert.dataset_read` (loading, the split, :func:`dataset_status`) and
:mod:`expert.dataset_interrupt` (Ctrl-C).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from quad2d_env.config import PAPER_INITIAL_BOX

from .dataset_files import load_manifest
from .dataset_interrupt import Interrupted
from .dataset_read import dataset_status, load_dataset, load_failures, split_ids
from .dataset_run import check_out, generate
from .dataset_spec import FORMAT, DatasetSpec, data_columns, final_velocity, initial_state
from .dataset_worker import solve_trajectories
from .multistart import DEFAULT_AGREE, DEFAULT_MIN_STARTS, START_NAMES, STARTS_PRESETS
from .quadrotor_ocp import DEFAULT_TF_BOUNDS

__all__ = [
    "DatasetSpec",
    "initial_state",
    "solve_trajectories",
    "generate",
    "load_dataset",
    "load_failures",
    "load_manifest",
    "split_ids",
    "main",
    "FORMAT",
    "Interrupted",
    "check_out",
    "check_not_shipped",
    "dataset_status",
    "final_velocity",
    "data_columns",
]


def check_not_shipped(out: str | Path) -> None:
    """``ValueError`` if ``out`` lies in the package's shipped models folder (``policies/models``):
    a dataset (hundreds of megabytes) there lands among the networks the package ships and git tracks,
    and its manifest.json in the folder itself would ship as package data."""
    models = Path(str(resources.files("policies").joinpath("models"))).resolve()
    where = Path(out).resolve()
    if where == models or models in where.parents:
        raise ValueError(f"{out} lies in the shipped models folder {models}; write datasets elsewhere, e.g. data/")


def _parse_box(text: str | None) -> tuple:
    if text is None:
        return PAPER_INITIAL_BOX
    values = json.loads(text)
    return tuple(tuple(float(v) for v in pair) for pair in values)


def _add_start_options(p: argparse.ArgumentParser) -> None:
    presets = "; ".join(f"{k}: {','.join(v)}" for k, v in STARTS_PRESETS.items())
    p.add_argument(
        "--starts",
        default="default",
        help=f"starts each problem is solved from, the cheapest verified kept: a preset ({presets}) or "
        f"names joined by commas from {','.join(START_NAMES)} (default: default)",
    )
    p.add_argument(
        "--agree",
        default=str(DEFAULT_AGREE),
        metavar="RTOL",
        help="stop once two verified starts agree within this relative cost; 'none' tries every start "
        f"(default: {DEFAULT_AGREE:g})",
    )
    p.add_argument(
        "--min-starts",
        type=int,
        default=DEFAULT_MIN_STARTS,
        metavar="N",
        help=f"starts always run before the early stop (default: {DEFAULT_MIN_STARTS})",
    )


def _number(text: str, option: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{option} must be a number or 'none', got {text!r}") from None


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m expert.dataset", description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, required=True, help="number of trajectories")
    p.add_argument("--eps", type=float, required=True, help="power weight of the cost, in [0, 1]")
    p.add_argument("--out", required=True, help="output directory (resumed if it exists)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--K", type=int, default=81, help="Hermite-Simpson nodes (the paper: 81)")
    p.add_argument("--shard-size", type=int, default=256)
    p.add_argument(
        "--library-size", type=int, default=4096, help="warm-start library problems, capped at --n (0: none)"
    )
    p.add_argument("--box", default=None, help="initial-state box as JSON, 6 [low, high] pairs (default: the paper's)")
    p.add_argument("--tf-bounds", type=float, nargs=2, default=DEFAULT_TF_BOUNDS, metavar=("MIN", "MAX"))
    p.add_argument(
        "--final-speed",
        type=float,
        nargs="+",
        default=None,
        metavar="SPEED",
        help="end at a velocity of speed uniform in [0, MAX] (or [MIN, MAX]), direction uniform, "
        "m/s (default: at rest)",
    )
    p.add_argument("--free-attitude", action="store_true", help="leave the final pitch and pitch rate free")
    _add_start_options(p)
    p.add_argument("--workers", type=int, default=None, help="parallel workers (default: all cores)")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--ray-address", default=None, help="existing Ray cluster (default: start a local one)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    try:
        box = _parse_box(a.box)
    except (ValueError, TypeError, json.JSONDecodeError) as exc:
        p.error(f"--box must be JSON of 6 [low, high] pairs, e.g. '[[-1, 1], ...]': {exc}")
    try:
        spec = DatasetSpec(
            n=a.n,
            eps=a.eps,
            seed=a.seed,
            K=a.K,
            shard_size=a.shard_size,
            box=box,
            tf_bounds=tuple(a.tf_bounds),
            library_size=a.library_size,
            final_speed=None if a.final_speed is None else tuple(a.final_speed),
            free_attitude=a.free_attitude,
            starts=a.starts,
            agree=None if a.agree.strip().lower() == "none" else _number(a.agree, "--agree"),
            min_starts=a.min_starts,
        )
    except (ValueError, TypeError) as exc:
        p.error(str(exc))
    if a.workers is not None and a.workers < 1:
        p.error(f"--workers must be >= 1, got {a.workers}")
    try:  # before any work: the command's own errors name the option
        check_not_shipped(a.out)
        check_out(a.out, spec)
    except (ValueError, json.JSONDecodeError) as exc:
        p.error(f"--out: {exc}")
    try:
        manifest = generate(
            spec, a.out, workers=a.workers, backend=a.backend, ray_address=a.ray_address, progress=not a.no_progress
        )
    except Interrupted as exc:
        print(f"{p.prog}: {exc}", file=sys.stderr)
        return 130  # the shell's status for a SIGINT
    print(json.dumps(manifest["counts"], indent=2))
    return 0 if manifest["complete"] else 1


if __name__ == "__main__":
    sys.exit(main())
