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
    stored = {rec["split"]: rec for rec in meta.get("mae", [])}
    if not stored:
        raise ValueError(f"{model_path}: the network stores no MAE table (not trained by python -m train.bc)")
    # train.bc's report: the first dataset's three splits, then each further dataset's test split as test:NAME.
    folders = [Path(meta["dataset"]), *(Path(e["dataset"]) for e in meta.get("extra_datasets", []))]
    rows = []
    for i, folder in enumerate(folders):
        names = ("train", "val", "test") if i == 0 else (f"test:{folder.name}",)
        base = {"model": str(model_path), "dataset": str(folder)}
        if not (ROOT / folder / "manifest.json").is_file():
            rows += [{**base, "split": s, "status": "dataset not on this machine"} for s in names if s in stored]
            continue
        splits = load_splits(ROOT / folder)[0]
        wanted = {s: splits["test" if s.startswith("test:") else s] for s in names if s in stored}
        fresh = mae_by_split(model, wanted).set_index("split")
        for split in wanted:
            rec = stored[split]
            diff = max(abs(fresh.loc[split, "mae_u1"] - rec["mae_u1"]), abs(fresh.loc[split, "mae_u2"] - rec["mae_u2"]))
            rows.append({**base, "split": split, "pairs": int(fresh.loc[split, "pairs"]),
                         "stored pairs": int(rec["pairs"]),
                         "stored MAE u1": rec["mae_u1"], "stored MAE u2": rec["mae_u2"],
                         "MAE u1 here": float(fresh.loc[split, "mae_u1"]), "MAE u2 here": float(fresh.loc[split, "mae_u2"]),
                         "largest difference": float(diff),
                         "status": "same" if diff < 1e-7 and int(fresh.loc[split, "pairs"]) == int(rec["pairs"])
                         else "differs"})
    return pd.DataFrame(rows)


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
    md = "\n".join([
        "## Do the datasets reproduce the shipped networks?", "",
        f"Produced {utc_stamp()} on this machine by `{command.strip()}`. The MAE each network stored at training"
        " against its MAE on the dataset folders of this machine, made again with the commands in \"Shipped"
        " G&CNets\" (same splits: seed 0, last node left out). \"same\": equal pair counts and a difference"
        " below 1e-7.", "",
        table.drop(columns="model").to_markdown(index=False, floatfmt=".6g") if len(args.models) == 1
        else table.to_markdown(index=False, floatfmt=".6g"), ""])
    publish(md, BEGIN, END, args.write)
    return table


if __name__ == "__main__":
    main()
