"""Are the dataset's labels the best optimum? Single-start against multi-start labels (issue 31).

    python benchmarks/bench_label_optimality.py --n 1000 --eps 0.2 0.5 --seed 31031 --write
    python benchmarks/bench_label_optimality.py --n 200 --eps 0.2 --out /tmp/lab.csv     # a quick look

For each eps it builds two warm-start libraries as the dataset command does (``--library-size``
problems of the library stream of ``--library-seed``, in stages): one solved from the nearest
neighbour alone (``--starts single``, the expert before issue 31) and one from the default
starts. Then it runs the dataset command (:func:`expert.dataset.generate`, in this process:
the CPU time is then the trajectories' own) on ``--n`` box starts of ``--seed`` (the data stream: states no library was built
from) three times, with the library copied in so that only the trajectories are solved:

* **single**: ``--starts single`` with the single-start library: the labels of today;
* **dataset**: the default starts and early stop with the multi-start library: the labels the
  dataset command now writes;
* **min_starts=2**: the same with ``--min-starts 2`` (stop once the nearest and the mirror agree).

The reference solves every problem once more from every default start with no early stop
(``solve_one(agree=None)``, the multi-start library). The best J of a problem is the lowest of
every verified solution met; a label is *optimal* when within 0.1 % of it. The table gives the
share of optimal labels, the worst case, which start won how often, solves per second, and the
projected cost of 250,000 trajectories on 2 cores: (CPU seconds of the library build + 250,000 x
CPU seconds per trajectory of the dataset run) / 2 cores. CPU time (of the run's worker
processes) so that other jobs on a shared machine do not inflate it. Writes one CSV row per
(eps, problem) (``--out``) and the summary beside it (``OUT.summary.json``), and prints a
markdown table; ``--write`` puts it in BENCHMARKS.md (the "expert" section's label optimality).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core per solve, before numpy loads BLAS
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.sections import publish, utc_stamp  # noqa: E402
from evaluate.machine import machine_line  # noqa: E402
from expert.dataset import generate, load_dataset  # noqa: E402
from expert.dataset_executor import _Executor  # noqa: E402
from expert.dataset_run import _build_library  # noqa: E402
from expert.dataset_spec import DatasetSpec, initial_state  # noqa: E402
from expert.executor import Executor  # noqa: E402
from expert.multistart import DEFAULT_AGREE, DEFAULT_STARTS  # noqa: E402
from expert.quadrotor_ocp import get_ocp, solve_one  # noqa: E402
from expert.warmstart import SolutionLibrary  # noqa: E402
from quad2d_env.dynamics import STATE_NAMES  # noqa: E402

BEGIN, END = "<!-- bench_labels:begin -->", "<!-- bench_labels:end -->"
OPTIMAL_RTOL = 1e-3
"""A label within 0.1 % of the best J found is optimal (the issue's target: >= 99.5 % of labels)."""
PAPER_N, CORES = 250_000, 2
RUNS: dict[str, dict[str, Any]] = {
    "single": dict(starts=("nearest",), agree=None),
    "dataset": {},
    "min2": dict(min_starts=2),
}
"""The dataset runs compared, as DatasetSpec fields (the library: single-start for 'single', else multi-start)."""
_W: dict = {}


def _cpu() -> float:
    """CPU seconds of this process and of its exited children (the dataset's workers)."""
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + c.ru_utime + c.ru_stime


def build_library(spec: DatasetSpec, folder: Path, workers: int) -> tuple[Path, float]:
    """The dataset command's library for ``spec`` in ``folder``: (its path, CPU seconds to build it).

    A library already in ``folder`` is reused with the CPU time recorded beside it.
    """
    record = folder / "build_cpu_s.json"
    if (folder / "library.npz").is_file() and record.is_file():
        return folder / "library.npz", float(json.loads(record.read_text()))
    folder.mkdir(parents=True, exist_ok=True)
    before = _cpu()
    ex = _Executor("local", workers, None)
    try:
        _build_library(folder, spec, ex, lambda m: print(f"  {m}", flush=True))
    finally:
        ex.close()  # waits for the workers: their CPU time is counted from here
    seconds = _cpu() - before
    record.write_text(json.dumps(seconds))
    return folder / "library.npz", seconds


def dataset_run(spec: DatasetSpec, library: Path, out: Path) -> tuple[pd.DataFrame, dict]:
    """The dataset command on ``spec`` with ``library`` copied in, in this process: (node-0 rows, timing).

    One process, so that the CPU time is the trajectories' own (spawning workers and building
    their NLPs costs seconds, a large share of a small run); 2 cores solve twice as fast.
    """
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    shutil.copy(library, out / "library.npz")  # the library stage is then read, not solved
    get_ocp(spec.params, spec.K)  # the NLP is built once per process: not part of a trajectory's time
    before, t0 = _cpu(), time.perf_counter()
    m = generate(spec, out, workers=1, progress=False, log=lambda msg: None)
    cpu, wall = _cpu() - before, time.perf_counter() - t0
    rows = load_dataset(out).query("node == 0").set_index("traj_id")
    return rows, {"cpu_s": cpu, "wall_s": wall, "solved": m["counts"]["trajectories_solved"]}


def _init(eps: float, K: int, multi: str) -> None:
    _W.update(eps=eps, K=K, multi=SolutionLibrary.load(multi))
    get_ocp(K=K)  # build the NLP outside the timings


def _reference(args: tuple[int, int]) -> dict:
    """Problem ``i`` of ``seed`` from every default start, no early stop: J of each start."""
    seed, i = args
    x0 = initial_state(seed, i)
    every = solve_one(x0, _W["eps"], _W["K"], library=_W["multi"], agree=None)
    row: dict = {"problem": i, **{f"{n}0": float(v) for n, v in zip(STATE_NAMES, x0)}, "start_all": every.start}
    for s in every.starts_tried:
        row[f"J_{s.name}"] = s.cost if s.verified is not False else math.nan
    return row


def reference(eps: float, args, multi: Path) -> pd.DataFrame:
    jobs = [((args.seed, i),) for i in range(args.n)]
    with Executor("local", args.workers, initializer=_init, initargs=(eps, args.K, str(multi))) as ex:
        return pd.DataFrame(ex.map(_reference, jobs))


def summarise(df: pd.DataFrame, timing: dict[str, dict], library_cpu: dict[str, float]) -> dict:
    """The figures of one eps: optimality of each run's labels, winners, early stop, speed."""
    best = df["J_best"]
    out: dict[str, Any] = {"problems": len(df)}
    for run in RUNS:
        gap = df[f"J_{run}"] / best - 1
        out[f"optimal {run} %"] = 100 * float((gap <= OPTIMAL_RTOL).mean())
        out[f"worst {run} %"] = 100 * float(gap.max())
    out["worst dataset problem"] = int(df.loc[(df["J_dataset"] / best).idxmax(), "problem"])
    out["winners (dataset)"] = df["start_dataset"].value_counts().to_dict()
    out["winners (all starts)"] = df["start_all"].value_counts().to_dict()
    out["starts run (dataset) mean"] = float(df["starts_run_dataset"].mean())
    out["starts run (min_starts=2) mean"] = float(df["starts_run_min2"].mean())
    for run, t in timing.items():
        per = t["cpu_s"] / max(t["solved"], 1)
        lib = library_cpu["single" if run == "single" else "multi"]
        out[f"solves/s {run} (1 core)"] = 1 / per
        out[f"250k {run} (h, 2 cores)"] = (lib + PAPER_N * per) / CORES / 3600
    out["library build CPU s (single / multi)"] = f"{library_cpu['single']:.0f} / {library_cpu['multi']:.0f}"
    return out


def markdown(summaries: dict[float, dict]) -> str:
    keys = list(next(iter(summaries.values())))
    lines = ["| | " + " | ".join(f"eps {e:g}" for e in summaries) + " |", "|---|" + "---|" * len(summaries)]
    for k in keys:
        cells = []
        for s in summaries.values():
            v = s[k]
            if isinstance(v, dict):
                cells.append(", ".join(f"{a}: {b}" for a, b in v.items()))
            else:
                cells.append(v if isinstance(v, str) else f"{v:.4g}")
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def one_eps(eps: float, args, work: Path) -> tuple[pd.DataFrame, dict]:
    """Libraries, the three dataset runs and the reference for one eps: (per-problem table, summary)."""
    libs, cpu = {}, {}
    for kind, starts in (("single", ("nearest",)), ("multi", DEFAULT_STARTS)):
        spec = DatasetSpec(
            n=args.library_size, eps=eps, seed=args.library_seed, K=args.K, library_size=args.library_size,
            starts=starts, agree=None if kind == "single" else DEFAULT_AGREE,
        )  # fmt: skip
        print(f"[eps {eps:g}] {kind}-start library of {args.library_size}", flush=True)
        libs[kind], cpu[kind] = build_library(spec, work / f"eps{eps:g}-{kind}-{spec.content_key()}", args.workers)
    df = pd.DataFrame({"eps": eps, "problem": np.arange(args.n)})
    timing = {}
    for run, fields in RUNS.items():
        spec = DatasetSpec(n=args.n, eps=eps, seed=args.seed, K=args.K, library_size=args.library_size, **fields)
        print(f"[eps {eps:g}] dataset run '{run}': {args.n} trajectories, one process", flush=True)
        lib = libs["single" if run == "single" else "multi"]
        rows, timing[run] = dataset_run(spec, lib, work / f"eps{eps:g}-run-{run}")
        for col, src in (("J", "cost"), ("start", "start"), ("starts_run", "starts_run"), ("spread", "cost_spread")):
            df[f"{col}_{run}"] = df["problem"].map(rows[src])
    print(f"[eps {eps:g}] reference: every start, {args.n} problems", flush=True)
    df = df.merge(reference(eps, args, libs["multi"]), on="problem")
    costs = df[[f"J_{r}" for r in RUNS] + [f"J_{s}" for s in DEFAULT_STARTS if f"J_{s}" in df]]
    df["J_best"] = costs.min(axis=1)
    return df, summarise(df, timing, cpu)


def main(argv: list[str] | None = None) -> pd.DataFrame:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=1000, help="box starts per eps")
    p.add_argument("--eps", type=float, nargs="+", default=[0.2, 0.5])
    p.add_argument("--seed", type=int, default=31031, help="seed of the box starts (data stream)")
    p.add_argument("--library-seed", type=int, default=0, help="seed of the libraries (library stream)")
    p.add_argument("--library-size", type=int, default=4096)
    p.add_argument("--K", type=int, default=81)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--work-dir", default=None, help="where the libraries and runs go (libraries reused if there)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "label_optimality.csv"))
    p.add_argument("--write", action="store_true", help="put the table in BENCHMARKS.md")
    args = p.parse_args(argv)
    if args.n < 1 or args.workers < 1 or args.library_size < 1:
        p.error("--n, --workers and --library-size must be >= 1")
    work = Path(args.work_dir or tempfile.mkdtemp(prefix="label_optimality_"))
    frames, summaries = [], {}
    started, load0 = time.perf_counter(), os.getloadavg()[0]
    for eps in args.eps:
        df, summaries[eps] = one_eps(eps, args, work)
        frames.append(df)
    table = pd.concat(frames, ignore_index=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out, index=False)
    Path(args.out).with_suffix(".summary.json").write_text(json.dumps({f"{e:g}": s for e, s in summaries.items()}))
    loads = f"{load0:.1f} / {os.getloadavg()[0]:.1f}"
    publish(section(summaries, argv, loads, time.perf_counter() - started), BEGIN, END, args.write)
    print(f"\n{len(table)} problems in {time.perf_counter() - started:.0f} s; rows in {args.out}")
    return table


def section(summaries: dict[float, dict], argv: list[str] | None, loads: str, seconds: float) -> str:
    """The BENCHMARKS section: the command, when and where, the table, how to read it."""
    command = " ".join(["python benchmarks/bench_label_optimality.py", *(sys.argv[1:] if argv is None else argv)])
    return "\n".join([
        "### Are the labels the best optimum?", "",
        f"Command: `{command}`  ",
        f"Date: {utc_stamp()}, {seconds / 60:.0f} min; machine: {machine_line()}; load average at start / end: {loads}",
        "(CPU times, so a shared machine inflates them less than wall time).", "",
        markdown(summaries), "",
        f"A label is optimal when its J is within {100 * OPTIMAL_RTOL:g} % of the best J of every start tried on",
        "its problem (the dataset runs' and every default start without early stop). *single*: the nearest",
        "neighbour of a single-start library (the expert before multi-start); *dataset*: the dataset",
        "command's default starts and early stop; *min2*: the same, stopping once the nearest and the",
        "mirror agree. Projection: (library build + 250,000 trajectories) CPU seconds over 2 cores.",
    ])  # fmt: skip


if __name__ == "__main__":
    main()
