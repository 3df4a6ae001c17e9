"""How precise is a test MAE? Its standard error over trajectories, on each dataset's test split.

    python benchmarks/mae_error.py MODEL DATASET [DATASET ...]

The errors of one trajectory's nodes are strongly correlated (one bang-bang switch
the network places late spoils several nodes), so the independent samples are the
trajectories, not the pairs. Per dataset this prints the test split's MAE of u1 and
u2 (the figure ``train.bc`` stores), and its standard error: the standard deviation
of the per-trajectory mean error over the square root of the number of trajectories.
With several datasets a last row pools their test splits (every trajectory of all of them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from policies.gcnet import load_gcnet  # noqa: E402
from train.bc import action_errors, load_splits  # noqa: E402


def _row(name: str, err: np.ndarray, traj: np.ndarray) -> dict:
    """MAE of each output over the pairs, and its standard error over the trajectories ``traj`` (0..T-1)."""
    nodes = np.bincount(traj)
    row = {"dataset": name, "trajectories": len(nodes), "pairs": len(err)}
    for k, output in enumerate(("u1", "u2")):
        per_traj = np.bincount(traj, weights=err[:, k]) / nodes
        row[f"MAE {output}"] = float(err[:, k].mean())
        row[f"SE {output}"] = float(per_traj.std(ddof=1) / np.sqrt(len(nodes)))
    return row


def mae_error(model_path: Path, datasets: list[Path]) -> pd.DataFrame:
    """One row per dataset: trajectories, pairs, and the test MAE of u1 and u2 with its standard error;
    with several datasets, a last row pooling them."""
    model = load_gcnet(model_path)
    rows, errs, trajs, offset = [], [], [], 0
    for path in datasets:
        test = load_splits(path)[0]["test"]
        err = action_errors(model, test, "cpu")
        traj, ids = pd.factorize(test["traj_id"])
        rows.append(_row(str(path), err, traj))
        # Trajectory ids restart in each dataset: offset them so that the pooled row keeps them apart.
        trajs.append(traj + offset)
        offset += len(ids)
        errs.append(err)
    if len(datasets) > 1:
        rows.append(_row(f"pooled ({len(datasets)} datasets)", np.concatenate(errs), np.concatenate(trajs)))
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", type=Path, help="G&CNet path prefix")
    parser.add_argument("datasets", type=Path, nargs="+", help="expert dataset folders")
    args = parser.parse_args(argv)
    table = mae_error(args.model, args.datasets)
    print(table.to_markdown(index=False, floatfmt=".6g"))
    return table


if __name__ == "__main__":
    main()
