"""The shipped G&CNets: the command that made each, its data, and its MAE per split.

    python benchmarks/report_models.py [--write]

Reads only the models' JSON descriptions (written by ``python -m train.bc``);
``--write`` replaces the "Shipped G&CNets" section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

import pandas as pd
from sections import publish, utc_stamp

from policies.mlp import parse_header

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "policies" / "models"
BEGIN, END = "<!-- report_models:begin -->", "<!-- report_models:end -->"
PAPER = {"train": (0.0105, 0.0107), "test": (0.0108, 0.0109)}  # eps = 0.2, the paper's Table
TARGET = 0.005


def _out_of(command: str) -> str | None:
    """The ``--out`` of a training command line."""
    words = shlex.split(command)
    return words[words.index("--out") + 1] if "--out" in words[:-1] else None


def _copied_to(meta: dict, dest: str, files: str = ".*") -> str:
    """How the last command's output reached ``dest``: nothing if it wrote there, else the copy,
    naming the round when a DAgger run's shipped round is not its last (``OUT.roundR``)."""
    command = str(meta.get("command"))
    out = _out_of(command)
    if out is None or Path(out) == Path(dest):
        return ""
    words = shlex.split(command)
    asked = int(words[words.index("--rounds") + 1]) if "--rounds" in words[:-1] else None
    r = (meta.get("dagger") or {}).get("round")
    if r is not None and Path(dest) == Path(f"{out}.round{r}"):  # the next stage read the round's own files
        return ""
    if r is not None and asked is not None and int(r) != asked:
        return f", its round {r} (`{out}.round{r}.*`) copied to `{dest}{files}`"
    return f", its output copied to `{dest}{files}`"


def _init_chain(meta: dict) -> list[str]:
    """The commands of the networks a fine-tuned one started from, oldest first, each in backticks.

    Where a stage's output was copied to where the next stage read it (its ``--init``),
    the copy is stated, so the chain can be rerun as written.
    """
    chain, init = [], meta.get("init")
    while init:
        if init.get("command"):
            copied = _copied_to(init, init["path"], files="") if init.get("path") else ""
            chain.insert(0, f"`{init['command']}`{copied}")
        init = init.get("init")
    return chain


def _start_options(spec: dict) -> str:
    """The dataset command's options for the expert's starts where its manifest's spec differs from the defaults."""
    from expert.multistart import DEFAULT_AGREE, DEFAULT_MIN_STARTS, DEFAULT_STARTS

    out = ""
    if spec.get("starts") is not None and tuple(spec["starts"]) != tuple(DEFAULT_STARTS):
        out += f" --starts {','.join(spec['starts'])}"
    if "agree" in spec and spec["agree"] != DEFAULT_AGREE:
        out += f" --agree {spec['agree'] if spec['agree'] is not None else 'none'}"
    if spec.get("min_starts") not in (None, DEFAULT_MIN_STARTS):
        out += f" --min-starts {spec['min_starts']}"
    return out


def _extra_data(meta: dict) -> list[str]:
    """Dataset commands of the extra datasets used by a network or the ones it started from."""
    out, node = [], meta
    while node:
        for extra in node.get("extra_datasets") or []:
            counts = extra.get("trajectories") or {}
            box = json.dumps(extra.get("box")).replace(" ", "") if extra.get("box") else None
            text = (
                f"`python -m expert.dataset --n {counts.get('trajectories_done', '?')} --eps {meta.get('eps')}"
                f" --out {extra['dataset']} --seed {extra.get('dataset_seed')}"
                + (f" --box '{box}'" if box else "")
                + f"` ({counts.get('trajectories_solved', '?')} solved)"
            )
            if text not in out:
                out.append(text)
        node = node.get("init")
    return out


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args(argv)
    rows, commands = [], []
    for meta_path in sorted(MODELS.glob("gcnet_eps*.json")):
        meta = parse_header(json.loads(meta_path.read_text())).metadata  # either description layout
        counts = meta.get("trajectories") or {}
        for rec in meta.get("mae", []):
            rows.append(
                {
                    "model": meta_path.stem,
                    "eps": meta.get("eps"),
                    "split": rec["split"],
                    "pairs": rec["pairs"],
                    "MAE u1": rec["mae_u1"],
                    "MAE u2": rec["mae_u2"],
                    "<= 0.005": "yes" if max(rec["mae_u1"], rec["mae_u2"]) <= TARGET else "no",
                }
            )
        seed = meta.get("dataset_seed")
        manifest = ROOT / str(meta.get("dataset")) / "manifest.json"
        spec = json.loads(manifest.read_text()).get("spec", {}) if manifest.is_file() else {}
        if seed is None:
            seed = spec.get("seed")
        commands.append(
            f"- `{meta_path.stem}`: data `python -m expert.dataset --n {counts.get('trajectories_done', '?')} "
            f"--eps {meta.get('eps')} --out {meta.get('dataset')} --seed {seed}{_start_options(spec)}` "
            f"({counts.get('trajectories_solved', '?')} solved)"
            + "".join(f" and {e}" for e in _extra_data(meta))
            + ", then "
            + "".join(f"{c}, then " for c in _init_chain(meta))
            + f"`{meta.get('command')}`"
            + _copied_to(meta, f"policies/models/{meta_path.stem}")
        )
    table = pd.DataFrame(rows)
    stamp = utc_stamp()
    md = "\n".join(
        [
            "## Shipped G&CNets",
            "",
            f"Read {stamp} from `policies/models/*.json` by `python benchmarks/report_models.py`;"
            " the numbers were computed by the training command at the end of training.",
            "",
            "Pairs are every node of every trajectory but the last, where the drone is at rest on the target"
            " and the optimal control is not a function of the state (see `train/bc.py`); networks trained"
            " before that rule (metadata without `final_node`) were scored on all 81 nodes.",
            "",
            *commands,
            "",
            table.to_markdown(index=False, floatfmt=".4f") if len(table) else "(no shipped model)",
            "",
            f"Paper (eps = 0.2): MAE u1/u2 {PAPER['train'][0]}/{PAPER['train'][1]} train, "
            f"{PAPER['test'][0]}/{PAPER['test'][1]} test. Target here: <= {TARGET} on each output.",
        ]
    )
    return publish(md, BEGIN, END, args.write)


if __name__ == "__main__":
    main()
