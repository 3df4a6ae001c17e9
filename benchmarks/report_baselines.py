"""The shipped learning baselines: how each was trained, what it cost, what it reached.

    python benchmarks/report_baselines.py [--write]

Reads what the training commands wrote next to the models (``policies/models/ppo/summary.json``,
``sac/summary.json`` from ``python -m train.rl``; the JSON of each imitation baseline in
``evaluate.registry.IMITATION_MODELS`` from ``python -m train.imitation_il``); ``--write`` replaces the
"Learning baselines" section of BENCHMARKS.md. Success in closed loop on the shared suites is
in LEADERBOARD.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd
from sections import publish, utc_stamp

from evaluate.registry import IMITATION_MODELS

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "policies" / "models"
BEGIN, END = "<!-- report_baselines:begin -->", "<!-- report_baselines:end -->"


def rl_rows() -> list[dict]:
    rows = []
    for summary_file in sorted(MODELS.glob("*/summary.json")):
        s = json.loads(summary_file.read_text())
        rows.append(
            {
                "model": f"{summary_file.parent.name}/",
                "method": f"SB3 {s['algo'].upper()}",
                "env steps": s["env_steps"],
                "expert queries": 0,
                "wall time [min]": s["wall_time_s"] / 60,
                "shipped checkpoint [steps]": s.get("selected_checkpoint_steps", s["env_steps"]),
                f"box success (deterministic, {s['eval_starts']} starts)": s["success_rate"],
                "box median arrival [s]": s.get("median_arrival_time_s"),
                "command": s.get("command", ""),
            }
        )
    return rows


def imitation_rows() -> list[dict]:
    rows = []
    for prefix, _ in IMITATION_MODELS:
        meta_file = MODELS / f"{prefix}.json"
        if not meta_file.is_file():
            continue
        m = json.loads(meta_file.read_text())["metadata"]
        rows.append(
            {
                "model": prefix,
                "method": m.get("algorithm", ""),
                "env steps": m.get("env_steps", 0),
                "expert queries": m.get("expert_queries", 0),
                "wall time [min]": m.get("wall_s", float("nan")) / 60,
                "demonstration pairs": m.get("samples"),
                "command": m.get("command", ""),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args(argv)
    stamp = utc_stamp()
    parts = [
        "## Learning baselines",
        "",
        f"Read {stamp} by `python benchmarks/report_baselines.py` from the files the training commands"
        " wrote next to the models (wall time: this machine, 2 cores shared with other jobs while they ran).",
        "",
    ]
    for title, rows in (
        ("Reinforcement learning (Stable-Baselines3)", rl_rows()),
        ("Imitation learning (imitation 1.0.1, in the imitation install)", imitation_rows()),
    ):
        parts += [f"### {title}", ""]
        if rows:
            table = pd.DataFrame(rows)
            commands = table.pop("command")
            parts += [
                table.to_markdown(index=False, floatfmt=".3g"),
                "",
                *[f"- `{m}`: `{c}`" for m, c in zip(table.model, commands)],
                "",
            ]
        else:
            parts += ["(none shipped)", ""]
    md = "\n".join(parts)
    return publish(md, BEGIN, END, args.write)


if __name__ == "__main__":
    main()
