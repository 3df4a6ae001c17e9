"""How consistent the expert's labels are: re-solve from states the dataset already labelled.

    python benchmarks/label_consistency.py [NAME=MODEL:DATASET ...] [--data DATASET ...] [--n 2000] [--write]

Every node of a stored optimal trajectory is a state with a label (the control the
solver chose there). Behaviour cloning treats the labels as a function of the state,
but they come from one solve over the *whole* flight, on that flight's time grid
(t_f / (K - 1) apart). This script picks ``--n`` (trajectory, node) pairs from the
test split (the split ``python -m train.bc`` reports; node 0 and the last node left
out), solves the optimal-control problem again *from that node's state*, exactly as
the dataset solves a start (same eps, K, warm-start library, tolerances), and compares:

* the fresh label ``u(0)`` with the stored label at the node: how far the expert is
  from itself when asked about the same state again. No state-to-control map can be
  closer than half of this to both sets of labels at once (the triangle inequality),
  so it is the scale below which an MAE target measures the grid and the local
  optimum a solve happened to land on, not the optimal control;
* the fresh arrival time with the stored time left, ``t_f - t_k``, and the fresh cost
  with the stored cost-to-go (Bellman's principle: on a truly optimal trajectory they
  agree; a fresh solve that is clearly cheaper means the stored one was a worse
  local optimum);
* for each ``NAME=MODEL:DATASET``, the G&CNet's MAE at the same states against the stored labels
  and against the fresh ones.

The figures are by flight phase (t_k / t_f), the phases of ``mae_profile.py``. Needs the dataset
(``python -m expert.dataset``; not in git). ``--write`` replaces the "How consistent the
expert's labels are" section of BENCHMARKS.md and saves the per-state tables as Parquet.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from mae_profile import parse_case, phase_masks
from sections import publish, utc_stamp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from expert.dataset import DatasetSpec, load_manifest  # noqa: E402
from expert.relabel import solve_states  # noqa: E402
from policies.gcnet import GCNetPolicy, model_files  # noqa: E402
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES  # noqa: E402
from train.bc import load_splits  # noqa: E402

BEGIN, END = "<!-- label_consistency:begin -->", "<!-- label_consistency:end -->"
RESULTS = ROOT / "benchmarks" / "results"


def pick_nodes(frame: pd.DataFrame, n: int, seed: int) -> pd.DataFrame:
    """``n`` distinct (trajectory, node) rows of ``frame``, uniform over its interior nodes, seeded."""
    last = frame.groupby("traj_id")["node"].transform("max")
    interior = frame[(frame["node"] > 0) & (frame["node"] < last)]
    if len(interior) < n:
        raise ValueError(f"only {len(interior)} interior nodes to pick {n} from")
    rng = np.random.default_rng(seed)
    return interior.iloc[np.sort(rng.choice(len(interior), size=n, replace=False))].reset_index(drop=True)


def cost_to_go(traj: pd.DataFrame, node: int, eps: float) -> float:
    """The stored trajectory's cost from ``node`` to the end, by the transcription's own quadrature.

    Hermite-Simpson with ``u_mid = (u_k + u_{k+1}) / 2``: each interval adds
    ``h / 6 (|u_k|^2 + 4 |u_mid|^2 + |u_{k+1}|^2)`` to the power integral.
    """
    tail = traj[traj["node"] >= node]
    u = tail[list(CONTROL_NAMES)].to_numpy(float)
    t = tail["t"].to_numpy(float)
    h = np.diff(t)
    mid = 0.5 * (u[1:] + u[:-1])
    power = np.sum(h / 6 * ((u[:-1] ** 2).sum(1) + 4 * (mid**2).sum(1) + (u[1:] ** 2).sum(1)))
    return float((1 - eps) * (t[-1] - t[0]) + eps * power)


def summarise(table: pd.DataFrame, models: list[str]) -> pd.DataFrame:
    """One row per flight phase (and "all"): label disagreement, Bellman check, each model's MAE."""
    rows = []
    for name, inside in [("all", np.ones(len(table), bool)), *phase_masks(table).items()]:
        part = table[inside]
        ok = part[part["solved"]]
        row = {"phase t/t_f": name, "states": len(part), "re-solved %": 100 * len(ok) / max(len(part), 1)}
        if len(ok):
            stored = ok[list(CONTROL_NAMES)].to_numpy()
            du = np.abs(ok[["fresh_u1", "fresh_u2"]].to_numpy() - stored)
            row.update(
                {
                    "label |fresh - stored| mean": du.mean(),
                    "median": np.median(du),
                    "share > 0.1 %": 100 * (du > 0.1).mean(),
                    "time left: fresh / stored - 1, median %": 100
                    * np.median(ok["fresh_tf"] / (ok["tf"] - ok["t"]) - 1),
                    "cost-to-go: fresh / stored - 1, median %": 100
                    * np.median(ok["fresh_cost"] / ok["stored_cost_to_go"] - 1),
                    "fresh >= 1 % cheaper, %": 100 * np.mean(ok["fresh_cost"] < 0.99 * ok["stored_cost_to_go"]),
                }
            )
            for m in models:
                net = ok[[f"{m}: u1", f"{m}: u2"]].to_numpy()
                row[f"{m}: MAE vs stored"] = np.abs(net - stored).mean()
                row[f"{m}: MAE vs fresh"] = np.abs(net - ok[["fresh_u1", "fresh_u2"]].to_numpy()).mean()
        rows.append(row)
    return pd.DataFrame(rows)


def run(data: Path, n: int, seed: int, models: list[tuple[str, Path]], workers: int) -> pd.DataFrame:
    """The per-state table: stored label and time, fresh solve, and each model's action."""
    manifest = load_manifest(data)
    spec = DatasetSpec.from_json(manifest["spec"])
    # The split train.bc reports on, with every trajectory's last node: the cost-to-go needs it.
    frame = load_splits(data, final_node=True)[0]["test"]
    picked = pick_nodes(frame, n, seed)
    by_traj = {tid: g for tid, g in frame[frame["traj_id"].isin(picked["traj_id"])].groupby("traj_id")}
    picked["stored_cost_to_go"] = [
        cost_to_go(by_traj[t], k, spec.eps) for t, k in zip(picked["traj_id"], picked["node"])
    ]
    states = picked[list(STATE_NAMES)].to_numpy(float)
    library = data / "library.npz"
    fresh = solve_states(states, spec, library if library.is_file() else None, workers)
    table = pd.concat([picked, fresh], axis=1)
    for name, path in models:
        u = GCNetPolicy.load(path).act(states)
        table[f"{name}: u1"], table[f"{name}: u2"] = u[:, 0], u[:, 1]
    return table


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "cases",
        nargs="*",
        type=parse_case,
        metavar="NAME=MODEL:DATASET",
        help="a G&CNet to score at the re-solved states of DATASET",
    )
    parser.add_argument("--data", type=Path, nargs="+", default=[], help="datasets to check without a model")
    parser.add_argument("--n", type=int, default=2000, help="states to re-solve per dataset")
    parser.add_argument("--seed", type=int, default=0, help="which nodes are picked")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--write", action="store_true", help="replace the section in BENCHMARKS.md, save the per-state tables"
    )
    args = parser.parse_args(argv)
    datasets = list(dict.fromkeys([*(d for _, _, d in args.cases), *args.data]))
    if not datasets:
        parser.error("give at least one NAME=MODEL:DATASET or --data DATASET")
    if args.n < 1 or args.workers < 1:
        parser.error("--n and --workers must be >= 1")
    for data in datasets:
        if not (data / "manifest.json").is_file():
            parser.error(f"no expert dataset at {data}")
    for name, path, _ in args.cases:
        missing = [str(f) for f in model_files(path) if not f.is_file()]
        if missing:
            parser.error(f"model {name!r}: no G&CNet at {path} (missing {', '.join(missing)})")
    command = "python benchmarks/label_consistency.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    lines = [
        "## How consistent the expert's labels are",
        "",
        f"Produced {utc_stamp()} on this machine by `{command}`. Per dataset, {args.n} (trajectory, node) pairs of "
        f"the test split, uniform over the interior nodes (node 0 is the stored solve's own start, so it is left "
        f"out: the MAE here is over the other nodes); from each node's state the problem is solved again exactly "
        f"as a dataset start is, and the fresh label u(0) is compared with the stored one (both outputs pooled). "
        f"Time left and cost-to-go compare the fresh solve with the rest of the stored trajectory. Per-state "
        f"tables: `benchmarks/results/label_consistency_*.parquet`.",
        "",
    ]
    for data in datasets:
        models = [(name, path) for name, path, d in args.cases if d == data]
        table = run(data, args.n, args.seed, models, args.workers)
        failed = table.loc[~table["solved"], "cause"].value_counts()
        spec = load_manifest(data)["spec"]
        lines += [
            f"`{data}` (eps = {spec['eps']:g}, K = {spec['K']}): {int((~table['solved']).sum())} failed "
            f"re-solves"
            + (" (" + ", ".join(f"{c}: {k}" for c, k in failed.items()) + ")" if len(failed) else "")
            + ".",
            "",
            summarise(table, [m for m, _ in models]).to_markdown(index=False, floatfmt=".4g"),
            "",
        ]
        if args.write:
            RESULTS.mkdir(parents=True, exist_ok=True)
            table.to_parquet(RESULTS / f"label_consistency_{data.name}.parquet", index=False)
    return publish("\n".join(lines), BEGIN, END, args.write)


if __name__ == "__main__":
    main()
