"""Which G&CNet to ship: candidate networks side by side on validation and leaderboard starts.

    python benchmarks/compare_gcnets.py NAME=PATH [NAME=PATH ...] [--seeds 7 1] [--n 1000] [--robust-n 200] [--write]

Each candidate is a G&CNet path prefix (``PATH.safetensors`` + ``PATH.json``, as
written by ``python -m train.bc``); candidates of different eps may be mixed, each
gap is against the expert of its own eps. The closed loop chooses. For each candidate
this reports, over ``--n`` starts of the paper's box for each of ``--seeds``, held
success (arrive, then stay in the arrival region for the suites' hold window) at 0, 18
and 36 ms of actuation delay, the median and p95 optimality gap; the hover delay margin;
the worst case of the leaderboard's robustness suite (``--robust-n`` starts per case on
the first choice seed); the largest arrival gap of the paper's three flight-test flights;
and, as diagnostics, the validation and test MAE stored with it. The choice is made on
every seed but 0, the leaderboard's: choosing on it would fit the table that reports the
result.

The rule (:func:`choose`) measures each candidate against the targets of the arrive-and-hold
issue (:data:`TARGETS`: held 100 % at 0 and 18 ms, >= 98 % at 36 ms, delay margin >= 64 ms,
median gap <= 0.5 % and p95 gap <= 3 % for eps = 0.2, robustness worst >= 95 %) and ships, for
each eps, the one with the smallest total shortfall (each miss relative to its target). The
targets met, the shortfall and every miss with its value are in the table.

The table goes to ``outputs/compare_gcnets.csv``; ``--write`` replaces the
"Choosing a G&CNet" section of BENCHMARKS.md with it, the command and the date.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from sections import publish, utc_stamp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluate.leaderboard import robustness_table  # noqa: E402
from evaluate.metrics import optimality_gap  # noqa: E402
from evaluate.references import expert_tf, optimal_tf_for_box, relative_start  # noqa: E402
from evaluate.stability import policy_delay_margin  # noqa: E402
from evaluate.suites import FLIGHT_TEST_START, FLIGHT_TEST_TARGETS, flight_test, paper_box, robustness  # noqa: E402
from policies.gcnet import GCNetPolicy, model_files  # noqa: E402
from quad2d_env.config import Quad2DConfig  # noqa: E402

BEGIN, END = "<!-- compare_gcnets:begin -->", "<!-- compare_gcnets:end -->"


def parse_candidate(text: str) -> tuple[str, Path]:
    """``NAME=PATH`` -> (name, path prefix); the model's files must exist."""
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"a candidate is NAME=PATH, got {text!r}")
    path = Path(path)
    weights, config = model_files(path)
    missing = [str(f) for f in (weights, config) if not f.is_file()]
    if missing:
        raise argparse.ArgumentTypeError(f"candidate {name!r}: no G&CNet at {path} (missing {', '.join(missing)})")
    return name, path


TARGETS: tuple[tuple[str, str, float], ...] = (
    ("held % @0 ms", ">=", 100.0),
    ("held % @18 ms", ">=", 100.0),
    ("held % @36 ms", ">=", 98.0),
    ("delay margin [ms]", ">=", 64.0),
    ("median gap %", "<=", 0.5),
    ("p95 gap %", "<=", 3.0),
    ("robustness worst %", ">=", 95.0),
)
"""(measure, direction, target); seed-wise measures take the worst over the choice seeds."""


def _worst(row: pd.Series, measure: str, direction: str, seeds: list[int]) -> float:
    cols = [f"{measure} (seed {s})" for s in seeds if f"{measure} (seed {s})" in row.index]
    cols = cols or [c for c in row.index if c.startswith(measure)]
    values = row[cols].to_numpy(float) if cols else np.array([np.nan])
    return float(np.nanmin(values) if direction == ">=" else np.nanmax(values)) if np.isfinite(values).any() else np.nan


def choose(table: pd.DataFrame, seeds: list[int]) -> pd.DataFrame:
    """``table`` with, per candidate, ``targets met``, ``shortfall`` and ``misses`` (each missed target with
    its value), and ``ship`` marking, for each eps, the candidate closest to meeting every target.

    A miss counts by how far it falls short relative to its target, ``|value - target| / target``
    (held 87 % against 98 % is 0.11; a p95 gap of 3.1 % against 3 % is 0.03); ``shortfall`` is their
    sum, so a candidate that misses one target by a hair beats one that meets it but misses another by
    a mile. The lowest shortfall ships; ties go to more targets met, then the lower p95 gap. The gap
    targets apply to eps = 0.2 only, as in the issue; a measure that is missing is a whole miss (1).
    """
    choice = [s for s in seeds if s != 0] or seeds
    met, short, misses, p95 = [], [], [], []
    for _, row in table.iterrows():
        count, total, missed = 0, 0.0, []
        for measure, direction, target in TARGETS:
            if "gap" in measure and abs(float(row.get("eps", 0.2)) - 0.2) > 1e-9:
                continue
            value = _worst(row, measure, direction, choice)
            ok = np.isfinite(value) and (value >= target if direction == ">=" else value <= target)
            count += ok
            if not ok:
                total += abs(value - target) / target if np.isfinite(value) else 1.0
                missed.append(f"{measure} {value:.3g} (target {direction} {target:g})")
        met.append(count)
        short.append(total)
        misses.append("; ".join(missed) or "none")
        p95.append(_worst(row, "p95 gap %", "<=", choice))
    out = table.copy()
    out["targets met"], out["shortfall"], out["misses"] = met, np.round(short, 4), misses
    out["ship"] = False
    eps = out["eps"] if "eps" in out else pd.Series(0.2, index=out.index)
    for _, group in out.groupby(eps, sort=False):
        best = min(
            group.index,
            key=lambda i: (
                short[out.index.get_loc(i)],
                -met[out.index.get_loc(i)],
                np.nan_to_num(p95[out.index.get_loc(i)], nan=np.inf),
            ),
        )
        out.loc[best, "ship"] = True
    return out


def compare(
    candidates: list[tuple[str, Path]],
    seeds: list[int],
    n: int,
    config: Quad2DConfig = Quad2DConfig(),
    robust_n: int = 0,
) -> pd.DataFrame:
    """One row per candidate: stored validation and test MAE, box success / median / p95 gap per seed, delay margin,
    the worst arrival gap of the paper's three flight-test flights (nan if one fails), and with
    ``robust_n`` > 0 the worst robustness case over ``robust_n`` starts of the first non-zero seed."""
    policies = {name: (lambda cfg, path=path, name=name: GCNetPolicy.load(path, name)) for name, path in candidates}
    rows = {name: {"candidate": name, "path": str(path)} for name, path in candidates}
    for name, make in policies.items():
        policy = make(config)
        rows[name]["eps"] = policy.eps
        meta = policy.config.metadata
        mae = {rec["split"]: rec for rec in meta.get("mae", [])}
        # Networks trained before train.bc left out each trajectory's last node were scored on it too.
        rows[name]["MAE over"] = "nodes 0-79" if meta.get("final_node") is False else "all nodes"
        for split in ("val", "test", *sorted(s for s in mae if s.startswith("test:"))):
            if split in mae:
                rows[name][f"{split} MAE"] = max(mae[split]["mae_u1"], mae[split]["mae_u2"])
        rows[name]["delay margin [ms]"] = 1e3 * policy_delay_margin(policy, config.params)
    for seed in seeds:
        box = paper_box(policies, config, n=n, seed=seed, optimal_tf=optimal_tf_for_box(policies, n, seed, config))
        for name, m in box.groupby("policy", sort=False):
            gap = 100 * m["gap"].to_numpy(float)
            rows[name][f"held % @0 ms (seed {seed})"] = 100 * m["success"].mean()
            rows[name][f"median gap % (seed {seed})"] = float(np.nanmedian(gap))
            rows[name][f"p95 gap % (seed {seed})"] = float(np.nanpercentile(gap, 95))
        for tau in (0.018, 0.036):
            delayed = paper_box(policies, dataclasses.replace(config, delay=tau), n=n, seed=seed)
            for name, m in delayed.groupby("policy", sort=False):
                rows[name][f"held % @{round(1000 * tau)} ms (seed {seed})"] = 100 * m["success"].mean()
    # The paper's flight-test scenario: three fixed flights, the slowest against the expert's optimal arrival.
    starts = np.array([relative_start(FLIGHT_TEST_START, target) for target in FLIGHT_TEST_TARGETS])
    for name, m in flight_test(policies, config).groupby("policy", sort=False):
        optimal = expert_tf(starts, float(rows[name]["eps"]), config=config, progress=False)["arrival"].to_numpy()
        gap = 100 * optimality_gap(m["arrival_time"].to_numpy(float), optimal)
        rows[name]["flight-test worst gap %"] = float(np.max(gap)) if m["success"].all() else float("nan")
    if robust_n > 0:
        robust_seed = next((s for s in seeds if s != 0), 0)
        # The leaderboard's own policy x case success table, so the worst case is read the same way.
        per_case = robustness_table(robustness(policies, config, n=robust_n, seed=robust_seed)).set_index("policy")
        for name, success in per_case.iterrows():
            rows[name][f"robustness worst % (seed {robust_seed})"] = float(success.min())
            rows[name]["robustness worst case"] = str(success.idxmin())
    table = pd.DataFrame(list(rows.values()))
    first = [c for c in table.columns if c in ("candidate", "path", "eps")]
    last = [c for c in table.columns if c == "MAE over" or c.endswith("MAE")]
    return choose(table[first + [c for c in table.columns if c not in first + last] + last], seeds)


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("candidates", nargs="+", type=parse_candidate, metavar="NAME=PATH")
    parser.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=[7, 1],
        help="box seeds, chosen on all but the leaderboard's 0 (default: 7 1)",
    )
    parser.add_argument("--n", type=int, default=1000, help="box starts per seed")
    parser.add_argument(
        "--robust-n",
        type=int,
        default=200,
        help="starts per robustness case, on the first choice seed (0: leave the suite out)",
    )
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "compare_gcnets.csv")
    parser.add_argument("--write", action="store_true", help="replace the section of BENCHMARKS.md")
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error(f"--n must be >= 1, got {args.n}")
    if args.robust_n < 0:
        parser.error(f"--robust-n must be >= 0, got {args.robust_n}")
    table = compare(args.candidates, args.seeds, args.n, robust_n=args.robust_n)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out, index=False)
    stamp = utc_stamp()
    command = "python benchmarks/compare_gcnets.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    md = "\n".join(
        [
            "## Choosing a G&CNet",
            "",
            f"Produced {stamp} on this machine by `{command}`. The choice is made on "
            + (" and ".join(f"seed {s}" for s in args.seeds if s != 0) or "no seed (only the leaderboard's is given)")
            + f", {args.n} box starts each; seed 0 is the leaderboard's. Held: arrived, then stayed in the arrival"
            " region for the suites' hold window. Gap: arrival time over the expert's arrival time"
            " minus one (the leaderboard's); flight-test worst gap: the largest over the paper's three flight-test"
            " flights. Robustness worst: the lowest held success over the leaderboard's robustness cases"
            f" ({args.robust_n} starts each). The rule ships, per eps, the candidate with the smallest total"
            " shortfall against the arrive-and-hold targets (`TARGETS` in the script; each miss relative to its"
            " target); MAE (the larger of u1 and u2, stored at training) is a diagnostic, not part of the rule.",
            "",
            table.drop(columns="path").to_markdown(index=False, floatfmt=".4g"),
            "",
            "Candidates: " + "; ".join(f"{name} = `{path}`" for name, path in args.candidates) + ".",
        ]
    )
    publish(md, BEGIN, END, args.write)
    return table


if __name__ == "__main__":
    main()
