"""Which G&CNet to ship: candidate networks side by side on validation and leaderboard starts.

    python benchmarks/compare_gcnets.py NAME=PATH [NAME=PATH ...] [--seeds 7 1] [--n 1000] [--robust-n 200] [--write]

Each candidate is a G&CNet path prefix (``PATH.safetensors`` + ``PATH.json``, as
written by ``python -m train.bc``); candidates of different eps may be mixed, each
gap is against the expert of its own eps. The closed loop chooses. For each candidate
this reports, over ``--n`` starts of the paper's box for each of ``--seeds``: held
success (arrive, then stay in the arrival region for the suites' hold window) at 0, 18
and 36 ms of actuation delay and its minimum over the delay sweep up to 48 ms; the
median, p95 and max optimality gap; the hover delay margin; the worst case of the
leaderboard's robustness suite (``--robust-n`` starts per case on the first choice
seed); the paper's three flight-test flights (the largest arrival gap to the expert, and
on how many DiffG&C is slower); the sigma grid's minimum against DiffG&C and where; and,
as diagnostics, the validation and test MAE stored with it. The choice is made on every
seed but 0, the leaderboard's: choosing on it would fit the table that reports the result.

The rule (:func:`choose`) measures each candidate against the flagship issue's targets
(:data:`TARGETS`: held 100 / 100 / >= 99 % at 0 / 18 / 36 ms and >= 98 % up to 48 ms,
delay margin >= 64 ms, robustness worst >= 95 %; for eps = 0.2 median / p95 / max gap
<= 0.3 / 2 / 10 %, sigma > 0 everywhere and faster than DiffG&C on the three flight-test
targets; for eps = 0.5 median / p95 gap <= 0.2 / 2 %) and ships, per eps, the candidate
whose worst miss is smallest (within 10 %: a tie), then the smallest total shortfall. The targets met, the
worst miss, the shortfall and every miss with its value are in the table.

The table goes to ``outputs/compare_gcnets.csv``; ``--write`` replaces the
"Choosing a G&CNet" section of BENCHMARKS.md with it, the command and the date.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
from sections import publish, utc_stamp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluate.leaderboard import robustness_table  # noqa: E402
from evaluate.metrics import optimality_gap  # noqa: E402
from evaluate.references import expert_tf, optimal_tf_for_box, relative_start  # noqa: E402
from evaluate.stability import policy_delay_margin  # noqa: E402
from evaluate.suites import (  # noqa: E402
    FLIGHT_TEST_START,
    FLIGHT_TEST_TARGETS,
    delay_sweep,
    flight_test,
    paper_box,
    robustness,
    sigma_grid,
)
from policies.diffgc import DiffGC  # noqa: E402
from policies.gcnet import GCNetPolicy, model_files  # noqa: E402
from quad2d_env.config import Quad2DConfig  # noqa: E402

BEGIN, END = "<!-- compare_gcnets:begin -->", "<!-- compare_gcnets:end -->"
DIFFGC = "DiffG&C"
WORST_MISS_TIE = 0.1
"""Worst misses within this fraction of the smallest are tied (:func:`choose`): within the seeds' noise."""
SWEEP_UP_TO_48_MS = tuple(round(0.006 * k, 3) for k in range(9))
"""The leaderboard's delay sweep (6 ms steps) up to the 48 ms the flagship must hold at."""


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


class Target(NamedTuple):
    """One target of the flagship issue: ``measure`` ``direction`` ``value``, for networks of ``eps`` (None: all)."""

    measure: str
    direction: str
    value: float
    eps: float | None = None
    scale: float | None = None
    """What a miss is measured in (default: the target itself): a miss of one scale is a whole miss."""

    def applies(self, eps: float) -> bool:
        return self.eps is None or abs(eps - self.eps) < 1e-9

    def miss(self, value: float) -> float:
        """0 where met, else how far ``value`` falls short, in units of :attr:`scale` (1 where it is missing)."""
        if not np.isfinite(value):
            return 1.0
        if self.direction == ">=":
            short = self.value - value
        elif self.direction == "<=":
            short = value - self.value
        else:  # ">": strictly above; the target itself is a (tiny) miss
            short = self.value - value if value > self.value else max(self.value - value, 1e-9)
        return max(0.0, short) / (self.scale or abs(self.value))


TARGETS: tuple[Target, ...] = (
    Target("held % @0 ms", ">=", 100.0),
    Target("held % @18 ms", ">=", 100.0),
    Target("held % @36 ms", ">=", 99.0),
    Target("sweep held % (<= 48 ms)", ">=", 98.0),
    Target("delay margin [ms]", ">=", 64.0),
    Target("robustness worst %", ">=", 95.0),
    Target("median gap %", "<=", 0.3, eps=0.2),
    Target("p95 gap %", "<=", 2.0, eps=0.2),
    Target("max gap %", "<=", 10.0, eps=0.2),
    Target("min sigma %", ">", 0.0, eps=0.2, scale=1.0),
    Target("flight-test faster than DiffG&C", ">=", 3.0, eps=0.2),
    Target("median gap %", "<=", 0.2, eps=0.5),
    Target("p95 gap %", "<=", 2.0, eps=0.5),
)
"""The flagship issue's targets; seed-wise measures take the worst over the choice seeds."""


def _worst(row: pd.Series, measure: str, direction: str, seeds: list[int]) -> float:
    cols = [f"{measure} (seed {s})" for s in seeds if f"{measure} (seed {s})" in row.index]
    cols = cols or [c for c in row.index if c == measure or c.startswith(f"{measure} (seed")]
    values = row[cols].to_numpy(float) if cols else np.array([np.nan])
    return float(np.nanmax(values) if direction == "<=" else np.nanmin(values)) if np.isfinite(values).any() else np.nan


def choose(table: pd.DataFrame, seeds: list[int]) -> pd.DataFrame:
    """``table`` with, per candidate, ``targets met``, ``worst miss``, ``shortfall`` and ``misses`` (each missed
    target with its value), and ``ship`` marking, for each eps, the candidate the rule picks.

    A miss counts by how far it falls short, in units of its target (:meth:`Target.miss`: held 87 %
    against 98 % is 0.11; a max gap of 30 % against 10 % is 2; a measure that is missing is 1). The
    rule ships the candidate whose **worst** miss is smallest, so one that misses a target by a lot
    cannot win by meeting many others. Worst misses within :data:`WORST_MISS_TIE` of the smallest
    are a tie (a max gap is one or two flights of a few hundred: 41 % on one seed is 30 % on the
    next), and ties go to the smaller total shortfall, then more targets met, then the lower p95 gap.
    """
    choice = [s for s in seeds if s != 0] or seeds
    met, worst, short, misses, p95 = [], [], [], [], []
    for _, row in table.iterrows():
        eps = float(row.get("eps", 0.2))
        count, gaps, missed = 0, [], []
        for target in (t for t in TARGETS if t.applies(eps)):
            value = _worst(row, target.measure, target.direction, choice)
            gap = target.miss(value)
            count += gap == 0.0
            gaps.append(gap)
            if gap > 0:
                missed.append(f"{target.measure} {value:.3g} (target {target.direction} {target.value:g})")
        met.append(count)
        worst.append(max(gaps, default=0.0))
        short.append(sum(gaps))
        misses.append("; ".join(missed) or "none")
        p95.append(_worst(row, "p95 gap %", "<=", choice))
    out = table.copy()
    out["targets met"], out["worst miss"], out["shortfall"] = met, np.round(worst, 4), np.round(short, 4)
    out["misses"] = misses
    out["ship"] = False
    eps_col = out["eps"] if "eps" in out else pd.Series(0.2, index=out.index)
    for _, group in out.groupby(eps_col, sort=False):
        at = [out.index.get_loc(i) for i in group.index]
        floor = min(worst[j] for j in at) * (1.0 + WORST_MISS_TIE)
        tied = [j for j in at if worst[j] <= floor + 1e-12]
        best = min(tied, key=lambda j: (short[j], -met[j], np.nan_to_num(p95[j], nan=np.inf)))
        out.iloc[best, out.columns.get_loc("ship")] = True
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
            rows[name][f"max gap % (seed {seed})"] = float(np.nanmax(gap)) if m["success"].all() else float("nan")
        sweep = delay_sweep(policies, config, taus=SWEEP_UP_TO_48_MS, n=n, seed=seed)
        for name, m in sweep.groupby("policy", sort=False):
            held = m.groupby("delay_ms")["success"].mean()
            for ms in (18, 36):
                rows[name][f"held % @{ms} ms (seed {seed})"] = 100 * float(held.loc[ms])
            rows[name][f"sweep held % (<= 48 ms) (seed {seed})"] = 100 * float(held.min())
    _against_diffgc(rows, candidates, config)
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


def _against_diffgc(rows: dict[str, dict], candidates: list[tuple[str, Path]], config: Quad2DConfig) -> None:
    """The flight test (worst gap to the expert, targets where faster than DiffG&C) and the sigma grid's minimum."""
    policies: dict = {
        name: (lambda cfg, path=path, name=name: GCNetPolicy.load(path, name)) for name, path in candidates
    }
    policies[DIFFGC] = lambda cfg: DiffGC(cfg)
    starts = np.array([relative_start(FLIGHT_TEST_START, target) for target in FLIGHT_TEST_TARGETS])
    flights = flight_test(policies, config)
    theirs = flights[flights.policy == DIFFGC]["arrival_time"].to_numpy(float)
    for name, m in flights[flights.policy != DIFFGC].groupby("policy", sort=False):
        optimal = expert_tf(starts, float(rows[name]["eps"]), config=config, progress=False)["arrival"].to_numpy()
        mine = m["arrival_time"].to_numpy(float)
        gap = 100 * optimality_gap(mine, optimal)
        rows[name]["flight-test worst gap %"] = float(np.max(gap)) if m["success"].all() else float("nan")
        rows[name]["flight-test faster than DiffG&C"] = int(np.sum(m["success"].to_numpy() & (mine < theirs)))
    grid = sigma_grid(policies, config, baseline=DIFFGC)
    for name, m in grid[grid.policy != DIFFGC].groupby("policy", sort=False):
        worst = m.loc[m["sigma"].idxmin()] if m["sigma"].notna().all() else None
        rows[name]["min sigma %"] = float("nan") if worst is None else 100 * float(worst["sigma"])
        rows[name]["min sigma at"] = "" if worst is None else f"({worst['x_f']:g}, {worst['z_f']:g})"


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
            f" ({args.robust_n} starts each). Min sigma: over the paper's target grid, against DiffG&C. The rule"
            " ships, per eps, the candidate whose worst miss of the flagship targets (`TARGETS` in the script;"
            " each miss in units of its target) is smallest, then the smallest total shortfall; MAE (the larger"
            " of u1 and u2, stored at training) is a diagnostic, not part of the rule.",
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
