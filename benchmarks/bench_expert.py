"""Speed and quality of the optimal-control expert on the paper's box (K = 81).

Targets (the issue): convergence >= 99.5 % for eps = 0.2 and 0.5 (the paper: 85.7 %),
median solve time <= 15 ms on one core, 250,000 trajectories within one hour on 2 cores.

For each eps it

1. runs the dataset command (``expert.dataset.generate``) on ``--dataset-n`` trajectories
   with ``--workers`` processes: this builds the warm-start library and measures the
   end-to-end throughput (solves/s) that projects the 250k run;
2. solves ``--n`` further problems from the box (another seed) one at a time on one
   core, with that library, exactly as a dataset worker does: convergence, time and
   iteration distributions, failures by cause;
3. solves the first ``--cold-n`` of them without a library (the straight-line ladder),
   for reference.

    python benchmarks/bench_expert.py                 # the full run (~10 min on 2 cores)
    python benchmarks/bench_expert.py --n 100 --dataset-n 512 --library-size 256 --cold-n 20 --out /tmp/x.md

Writes the markdown section ``--out`` (default benchmarks/EXPERT_RESULTS.md) and splices it into BENCHMARKS.md.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core per solve, before numpy loads BLAS
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from expert.dataset import DatasetSpec, generate, initial_state  # noqa: E402
from expert.dataset_read import _cause_kind  # noqa: E402
from expert.quadrotor_ocp import WARM_OPTIONS, Tolerance, get_ocp, solve_one  # noqa: E402
from expert.warmstart import SolutionLibrary  # noqa: E402

PAPER_CONVERGENCE = 214_210 / 250_000
TARGET_CONVERGENCE, TARGET_MEDIAN_MS, TARGET_HOURS, PAPER_N = 0.995, 15.0, 1.0, 250_000


def _pct(a, q):
    return float(np.percentile(a, q)) if len(a) else float("nan")


def sample(eps: float, n: int, spec: DatasetSpec, library, seed: int) -> dict:
    """Solve n problems one by one on this core, as a dataset worker does."""
    config = spec.config()
    get_ocp(spec.params, spec.K)  # build outside the timings
    recs = []
    for i in range(n):
        x0 = initial_state(seed, i, spec.box)
        r = solve_one(
            x0, eps, spec.K, config=config, library=library, tf_bounds=spec.tf_bounds, tolerance=spec.tolerance
        )
        recs.append(
            (
                r.success,
                r.wall_time,
                r.solve_time,
                r.total_iterations,
                r.rung or "-",
                _cause_kind(r.cause) if r.cause else None,
                r.tf,
                r.verification.miss_position if r.success else np.nan,
            )
        )
    ok = np.array([r[0] for r in recs])
    wall = np.array([r[1] for r in recs]) * 1e3
    ipopt = np.array([r[2] for r in recs]) * 1e3
    iters = np.array([r[3] for r in recs])
    tf = np.array([r[6] for r in recs])[ok]
    miss = np.array([r[7] for r in recs])[ok] * 1e3
    return {
        "n": n,
        "converged": int(ok.sum()),
        "convergence": float(ok.mean()),
        "wall_ms": {
            "median": _pct(wall, 50),
            "p95": _pct(wall, 95),
            "max": float(wall.max()),
            "mean": float(wall.mean()),
        },
        "ipopt_ms": {"median": _pct(ipopt, 50), "p95": _pct(ipopt, 95), "max": float(ipopt.max())},
        "iterations": {"median": _pct(iters, 50), "p95": _pct(iters, 95), "max": int(iters.max())},
        "tf_s": {
            "min": float(tf.min()) if len(tf) else None,
            "median": _pct(tf, 50),
            "max": float(tf.max()) if len(tf) else None,
        },
        "miss_mm": {"median": _pct(miss, 50), "p99": _pct(miss, 99), "max": float(miss.max()) if len(miss) else None},
        "rungs": dict(Counter(r[4] for r in recs).most_common()),
        "failures": dict(Counter(r[5] for r in recs if r[5]).most_common()),
    }


def run(args) -> dict:
    results = {"eps": {}}
    work = Path(args.work_dir or tempfile.mkdtemp(prefix="bench_expert_"))
    for eps in args.eps:
        # without a dataset run the spec only sizes the library (capped at n)
        spec = DatasetSpec(
            n=args.dataset_n if args.dataset_n > 0 else max(args.library_size, 1),
            eps=eps,
            seed=args.seed,
            K=args.K,
            library_size=args.library_size,
        )
        out = work / f"eps{eps:g}"
        entry: dict = {}
        if args.dataset_n > 0:
            print(f"[eps={eps}] dataset: {args.dataset_n} trajectories, {args.workers} workers", flush=True)
            m = generate(spec, out, workers=args.workers, progress=False)
            entry["dataset"] = {"n": args.dataset_n, "workers": args.workers, **m["counts"], **m["last_run"]}
            library = SolutionLibrary.load(out / "library.npz") if args.library_size else None
        else:  # library only, on this core
            from expert.dataset_executor import _Executor
            from expert.dataset_run import _build_library

            t0 = time.perf_counter()
            out.mkdir(parents=True, exist_ok=True)
            ex = _Executor("local", 1, None)
            _build_library(out, spec, ex, print)
            entry["library_build_s_one_core"] = time.perf_counter() - t0
            library = SolutionLibrary.load(out / "library.npz") if args.library_size else None
        entry["library_size"] = len(library) if library is not None else 0
        print(f"[eps={eps}] one core, {args.n} problems with the library", flush=True)
        entry["warm"] = sample(eps, args.n, spec, library, seed=args.seed + 1)
        if args.cold_n:
            print(f"[eps={eps}] one core, {args.cold_n} problems without a library", flush=True)
            entry["cold"] = sample(eps, args.cold_n, spec, None, seed=args.seed + 1)
        # 250k projection: library build + 250k at the measured rate
        if "dataset" in entry:
            d = entry["dataset"]
            entry["projected_250k_h"] = (d["library_s"] + PAPER_N / d["solves_per_s"]) / 3600
            entry["projection_basis"] = (
                f"dataset command, {args.workers} workers: library build + 250k / measured solves/s"
            )
        else:
            w = entry["warm"]["wall_ms"]["mean"] / 1e3
            entry["projected_250k_h"] = (entry["library_build_s_one_core"] / 2 + PAPER_N * w / 2) / 3600
            entry["projection_basis"] = "one-core mean time per problem, 2 workers assumed"
        results["eps"][f"{eps:g}"] = entry
        print(json.dumps(entry, indent=1), flush=True)
    return results


def _fmt_failures(f: dict) -> str:
    return ", ".join(f"{k}: {v}" for k, v in f.items()) or "none"


def write_markdown(results: dict, args, path: Path, started: str, load: tuple) -> None:
    cpu = "unknown"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except Exception:
        pass
    tol = Tolerance().resolve(DatasetSpec(n=1, eps=0.2).config())
    cmd = "python " + " ".join(shlex.quote(a) for a in [os.path.relpath(__file__, ROOT), *sys.argv[1:]])
    L = [
        "## Optimal-control expert: speed and quality",
        "",
        f"Command (from the repository root): `{cmd}`  ",
        f"Date: `{started}` (`date -u`)  ",
        f"Machine: {os.cpu_count()} cores, {cpu}, Python {platform.python_version()}; "
        f"load average at start/end: {load[0]:.2f} / {load[1]:.2f} (the CPU was shared, timings are noisy)  ",
        f"Problem: K = {args.K} Hermite-Simpson nodes, the paper's box, IPOPT (MUMPS), tol "
        f"{WARM_OPTIONS['ipopt.tol']:g}; a solution counts only if IPOPT succeeds and its controls, flown open "
        "loop through the environment's simulator (control period <= the env's dt), land within "
        f"{tol.position:g} m / {tol.speed:g} m/s / {tol.angle:g} rad / {tol.rate:g} rad/s of the target.",
        "",
        "### One core, one problem at a time (as a dataset worker)",
        "",
        "| eps | warm start | problems | converged | time median / p95 / max (ms) | IPOPT median (ms) "
        "| iterations median / p95 / max | re-integration miss median / p99 / max (mm) | rungs used "
        "| failures by cause |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for eps, e in results["eps"].items():
        for kind, label in (
            ("warm", f"library ({e['library_size']} traj.)"),
            ("cold", "none (ladder: PD flight, straight lines, ...)"),
        ):
            if kind not in e:
                continue
            s = e[kind]
            L.append(
                f"| {eps} | {label} | {s['n']} | {100 * s['convergence']:.2f} % | "
                f"{s['wall_ms']['median']:.1f} / {s['wall_ms']['p95']:.1f} / {s['wall_ms']['max']:.0f} | "
                f"{s['ipopt_ms']['median']:.1f} | {s['iterations']['median']:.0f} / {s['iterations']['p95']:.0f} / "
                f"{s['iterations']['max']} | {s['miss_mm']['median']:.1f} / {s['miss_mm']['p99']:.1f} / "
                f"{s['miss_mm']['max']:.1f} | {_fmt_failures(s['rungs'])} | {_fmt_failures(s['failures'])} |"
            )
    L += [
        "",
        "Time is the whole `solve_one` call (warm start, IPOPT, retries, verification); "
        "IPOPT is the time inside the solver.",
        "",
    ]
    if any("dataset" in e for e in results["eps"].values()):
        L += [
            "### The dataset command",
            "",
            "| eps | trajectories | workers | converged | library build (s) | solves/s | projected 250k (h) |",
            "|---|---|---|---|---|---|---|",
        ]
        for eps, e in results["eps"].items():
            if "dataset" in e:
                d = e["dataset"]
                L.append(
                    f"| {eps} | {d['n']} | {d['workers']} | {100 * d['convergence']:.2f} % | "
                    f"{d['library_s']:.0f} | {d['solves_per_s']:.1f} | {e['projected_250k_h']:.2f} |"
                )
        L += ["", "Projection: library build time + 250,000 / measured solves/s.", ""]
    L += ["### Against the targets", "", "| eps | target | measured | |", "|---|---|---|---|"]
    for eps, e in results["eps"].items():
        w = e["warm"]
        checks = [
            (
                f"convergence >= {100 * TARGET_CONVERGENCE:.1f} % (paper: {100 * PAPER_CONVERGENCE:.1f} %)",
                f"{100 * w['convergence']:.2f} %",
                w["convergence"] >= TARGET_CONVERGENCE,
            ),
            (
                f"median time <= {TARGET_MEDIAN_MS:.0f} ms, one core",
                f"{w['wall_ms']['median']:.1f} ms",
                w["wall_ms"]["median"] <= TARGET_MEDIAN_MS,
            ),
            (
                f"250,000 trajectories <= {TARGET_HOURS:.0f} h on 2 cores",
                f"{e['projected_250k_h']:.2f} h",
                e["projected_250k_h"] <= TARGET_HOURS,
            ),
        ]
        L += [f"| {eps} | {t} | {m} | {'met' if ok else '**missed**'} |" for t, m, ok in checks]
    L += [
        "",
        "<details><summary>raw results (JSON)</summary>",
        "",
        "```json",
        json.dumps(results, indent=1),
        "```",
        "</details>",
        "",
    ]
    path.write_text("\n".join(L))
    splice_into_benchmarks(path.read_text())


BEGIN, END = "<!-- bench_expert:begin -->", "<!-- bench_expert:end -->"


def splice_into_benchmarks(section: str, benchmarks: Path = ROOT / "BENCHMARKS.md") -> None:
    """Replace the expert section of BENCHMARKS.md with ``section`` (appended the first time)."""
    from sections import replace_section

    replace_section(benchmarks, BEGIN, END, section)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--eps", type=float, nargs="+", default=[0.2, 0.5])
    p.add_argument("--n", type=int, default=1000, help="one-core problems per eps")
    p.add_argument("--cold-n", type=int, default=100, help="of which also solved without a library")
    p.add_argument("--dataset-n", type=int, default=10000, help="dataset-command run per eps (0: skip)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--library-size", type=int, default=4096)
    p.add_argument("--K", type=int, default=81)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--work-dir", default=None)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "EXPERT_RESULTS.md"))
    args = p.parse_args()
    started = subprocess.run(["date", "-u"], capture_output=True, text=True).stdout.strip()
    load0 = os.getloadavg()[0]
    results = run(args)
    write_markdown(results, args, Path(args.out), started, (load0, os.getloadavg()[0]))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
