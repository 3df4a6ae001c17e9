"""Do the expert datasets on this machine reproduce a G&CNet's stored MAE?

    python benchmarks/verify_datasets.py [MODEL ...] [--write]

A network trained by ``python -m train.bc`` stores the MAE of u1 and u2 per split
(the first dataset's train, val and test splits, each further dataset's test
split) and the dataset folders it was trained on. The datasets are not in git:
they are made again with the commands in "Shipped G&CNets". This script loads the
folders a network names, computes its MAE on the same splits exactly as
``train.bc`` reported it, and sets it beside the stored figure. Equal figures mean
the regenerated dataset holds the same solves; a difference means some solves
came out differently (another machine, another code version). A folder that is
missing is reported as such, not skipped silently.

``MODEL``: G&CNet path prefixes (default: the two shipped networks). ``--write``
replaces the "Do the datasets reproduce the shipped networks?" section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from sections import publish, utc_stamp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from policies.gcnet import load_gcnet, model_files  # noqa: E402
from train.bc import load_splits, mae_by_split  # noqa: E402

BEGIN, END = "<!-- verify_datasets:begin -->", "<!-- verify_datasets:end -->"
SHIPPED = ("policies/models/gcnet_eps0.2", "policies/models/gcnet_eps0.5")


def verify(model_path: Path) -> pd.DataFrame:
    """One row per stored MAE record of the network at ``model_path``: stored and recomputed MAE, their difference."""
    model = load_gcnet(model_path)
    meta = model.config.metadata
    if not meta.get("mae"):
        raise ValueError(f"{model_path}: the network stores no MAE table (not trained by python -m train.bc)")
    recorded = pd.DataFrame(meta["mae"]).set_index("split")  # mae_by_split's own table, as train.bc stored it
    # train.bc's report: the first dataset's three splits, then each further dataset's test split as test:NAME.
    folders = [Path(meta["dataset"]), *(Path(e["dataset"]) for e in meta.get("extra_datasets", []))]
    parts = []
    for i, folder in enumerate(folders):
        names = [s for s in (("train", "val", "test") if i == 0 else (f"test:{folder.name}",)) if s in recorded.index]
        base = {"model": str(model_path), "dataset": str(folder)}
        if not (ROOT / folder / "manifest.json").is_file():
            parts.append(pd.DataFrame([{**base, "split": s, "status": "dataset not on this machine"} for s in names]))
            continue
        splits = load_splits(ROOT / folder)[0]
        here = mae_by_split(model, {s: splits["test" if s.startswith("test:") else s] for s in names}).set_index(
            "split"
        )
        old = recorded.loc[names]
        diff = (here[["mae_u1", "mae_u2"]] - old[["mae_u1", "mae_u2"]]).abs().max(axis=1)
        same = (diff < 1e-7) & (here["pairs"] == old["pairs"])
        parts.append(
            pd.DataFrame(
                {
                    **base,
                    "split": names,
                    "pairs": here["pairs"].to_numpy(int),
                    "stored pairs": old["pairs"].to_numpy(int),
                    "stored MAE u1": old["mae_u1"].to_numpy(),
                    "stored MAE u2": old["mae_u2"].to_numpy(),
                    "MAE u1 here": here["mae_u1"].to_numpy(),
                    "MAE u2 here": here["mae_u2"].to_numpy(),
                    "largest difference": diff.to_numpy(),
                    "status": np.where(same.to_numpy(), "same", "differs"),
                }
            )
        )
    return pd.concat(parts, ignore_index=True)


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="*", type=Path, default=[Path(p) for p in SHIPPED], metavar="MODEL")
    parser.add_argument("--write", action="store_true", help="replace the section in BENCHMARKS.md")
    args = parser.parse_args(argv)
    for path in args.models:
        missing = [str(f) for f in model_files(ROOT / path) if not f.is_file()]
        if missing:
            parser.error(f"no G&CNet at {path} (missing {', '.join(missing)})")
    table = pd.concat([verify(path) for path in args.models], ignore_index=True)
    command = "python benchmarks/verify_datasets.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    md = "\n".join(
        [
            "## Do the datasets reproduce the shipped networks?",
            "",
            f"Produced {utc_stamp()} on this machine by `{command.strip()}`. The MAE each network stored at training"
            ' against its MAE on the dataset folders of this machine, made again with the commands in "Shipped'
            ' G&CNets" (same splits: seed 0, last node left out). "same": equal pair counts and a difference'
            " below 1e-7.",
            "",
            table.to_markdown(index=False, floatfmt=".6g"),
            "",
        ]
    )
    publish(md, BEGIN, END, args.write)
    return table


if __name__ == "__main__":
    main()
