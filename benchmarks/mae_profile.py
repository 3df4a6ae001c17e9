"""Where a G&CNet's action error sits: the MAE split by how large and where the errors are.

    python benchmarks/mae_profile.py NAME=MODEL:DATASET [NAME=MODEL:DATASET ...] [--write]

For each G&CNet (path prefix ``MODEL``) on the test split of the expert dataset at
``DATASET`` (the paper's 80/10/10 split, seed 0, last node left out: the split
``python -m train.bc`` reports), over every (node, output) error |u_net - u_expert|:
the MAE; the median and the 99th percentile; the share of the total error carried
by the largest 1 %, 5 % and 10 % of errors; and the MAE at *switch* nodes (where the
expert's control on that output jumps by more than 0.5 to a neighbouring node,
0.05 of the trajectory apart: a bang-bang switch falls between them) against all
other nodes. A second table splits the MAE by the phase of the flight (t / t_f of
the node). It answers what an MAE target asks for: whether the error is spread
thinly or concentrated where the optimal control is discontinuous, and when.

Needs the datasets (``python -m expert.dataset``; not in git). ``--write`` replaces the
"Where the MAE comes from" section of BENCHMARKS.md.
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
from quad2d_env.dynamics import CONTROL_NAMES  # noqa: E402
from train.bc import action_errors, load_splits  # noqa: E402

BEGIN, END = "<!-- mae_profile:begin -->", "<!-- mae_profile:end -->"
SWITCH_JUMP = 0.5
"""A jump of the expert's control between neighbouring nodes above this marks a switch."""
PHASES = (0.0, 0.1, 0.25, 0.75, 0.9, 1.0)
"""Edges of the flight phases (t / t_f) of the second table."""


def parse_case(text: str) -> tuple[str, Path, Path]:
    """``NAME=MODEL:DATASET`` -> (name, model prefix, dataset folder)."""
    name, sep, rest = text.partition("=")
    model, sep2, data = rest.rpartition(":")
    if not (sep and sep2 and name and model and data):
        raise argparse.ArgumentTypeError(f"a case is NAME=MODEL:DATASET, got {text!r}")
    return name, Path(model), Path(data)


def switch_nodes(frame: pd.DataFrame) -> np.ndarray:
    """``(n, 2)`` bool: the expert's control on each output jumps by more than SWITCH_JUMP to a neighbour node."""
    u = frame[list(CONTROL_NAMES)].to_numpy(float)
    same_next = (frame["traj_id"].to_numpy()[1:] == frame["traj_id"].to_numpy()[:-1])[:, None]
    jump = (np.abs(np.diff(u, axis=0)) > SWITCH_JUMP) & same_next
    out = np.zeros_like(u, dtype=bool)
    out[:-1] |= jump
    out[1:] |= jump
    return out


def profile(errors: np.ndarray, switch: np.ndarray) -> dict[str, float]:
    """The row of one model from its ``(n, 2)`` absolute errors and switch mask."""
    flat = np.sort(errors.ravel())[::-1]
    total = flat.sum()
    row = {
        "test MAE": float(errors.mean()),
        "median |error|": float(np.median(flat)),
        "p99 |error|": float(np.quantile(flat, 0.99)),
    }
    for q in (0.01, 0.05, 0.10):
        row[f"share of the error in the largest {q:.0%}"] = float(flat[: int(round(q * len(flat)))].sum() / total)
    row["switch nodes %"] = 100.0 * float(switch.mean())
    row["MAE at switch nodes"] = float(errors[switch].mean()) if switch.any() else float("nan")
    row["MAE elsewhere"] = float(errors[~switch].mean())
    row["share of the error at switch nodes"] = float(errors[switch].sum() / total)
    return row


def phase_masks(frame: pd.DataFrame) -> dict[str, np.ndarray]:
    """``{"[a, b)": mask}``: the nodes with t / t_f in each phase of the flight (the last one closed)."""
    phase = (frame["t"] / frame["tf"]).to_numpy(float)
    out = {}
    for a, b in zip(PHASES[:-1], PHASES[1:]):
        last = b >= PHASES[-1]
        out[f"[{a:g}, {b:g}{']' if last else ')'}"] = (phase >= a) & ((phase <= b) if last else (phase < b))
    return out


def by_phase(errors: np.ndarray, frame: pd.DataFrame) -> dict[str, float]:
    """MAE over the nodes in each phase of the flight, t / t_f in [a, b) (the last one closed)."""
    return {
        f"MAE at t/t_f in {name}": float(errors[inside].mean()) if inside.any() else float("nan")
        for name, inside in phase_masks(frame).items()
    }


def run(cases: list[tuple[str, Path, Path]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    rows, phases, tests = [], [], {}
    for name, model_path, data in cases:
        if data not in tests:
            frame = load_splits(data)[0]["test"].sort_values(["traj_id", "node"]).reset_index(drop=True)
            tests[data] = frame
        frame = tests[data]
        errors = action_errors(load_gcnet(model_path), frame)
        rows.append({"model": name, "test pairs": len(frame), **profile(errors, switch_nodes(frame))})
        phases.append({"model": name, **by_phase(errors, frame)})
    return pd.DataFrame(rows), pd.DataFrame(phases)


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cases", nargs="+", type=parse_case, metavar="NAME=MODEL:DATASET")
    parser.add_argument("--write", action="store_true", help="replace the section in BENCHMARKS.md")
    args = parser.parse_args(argv)
    for name, model, data in args.cases:
        if not (data / "manifest.json").is_file():
            parser.error(f"case {name!r}: no expert dataset at {data}")
        missing = [str(f) for f in model_files(model) if not f.is_file()]
        if missing:
            parser.error(f"case {name!r}: no G&CNet at {model} (missing {', '.join(missing)})")
    table, phases = run(args.cases)
    command = "python benchmarks/mae_profile.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    md = "\n".join(
        [
            "## Where the MAE comes from",
            "",
            f"Produced {utc_stamp()} on this machine by `{command}`. Errors |u_net - u_expert| over every node and "
            f"output of each dataset's test split. Switch nodes: the expert's control on that output jumps by more "
            f"than {SWITCH_JUMP} to a neighbouring node (a bang-bang switch lies between them).",
            "",
            table.to_markdown(index=False, floatfmt=".4g"),
            "",
            "MAE by the phase of the flight (t / t_f of the node; the nodes are evenly spaced in time, so each "
            "phase holds its share of them):",
            "",
            phases.to_markdown(index=False, floatfmt=".4g"),
            "",
        ]
    )
    return publish(md, BEGIN, END, args.write)


if __name__ == "__main__":
    main()
