"""The README's main command: the paper's evaluation with the shipped models, or everything from scratch.

    python -m evaluate.main                      # shipped G&CNets, DiffG&C, references from the expert
    python -m evaluate.main --from-scratch --trajectories 2000 --epochs 20
                                                 # expert dataset -> behaviour cloning -> the same evaluation

Default: the leaderboard of every shipped controller (G&CNets, DiffG&C, the
expert, cascaded PD, and the imitation and RL baselines) over the paper's suites
(flight test, sigma grid, box, delay) and the robustness suite, printed, with
CSV tables and plots in ``--out``. With
``--from-scratch`` it first solves ``--trajectories`` optimal problems per eps
with the CasADi expert, trains a G&CNet on each and evaluates those instead
of the shipped ones (everything under ``--out``; resumable: rerun the same
command after an interruption).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from .leaderboard import BOX_N
from .registry import shipped_gcnet

EPS = (0.2, 0.5)


def _run(args: list[str]) -> None:
    print("$ " + " ".join(args), flush=True)
    subprocess.run([sys.executable, *args], check=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("outputs/main"))
    parser.add_argument("--from-scratch", action="store_true", help="regenerate data and models first")
    parser.add_argument("--trajectories", type=int, default=2000, help="per eps, with --from-scratch")
    parser.add_argument("--epochs", type=int, default=20, help="with --from-scratch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--box-n", type=int, default=BOX_N, help="box starts (default %(default)s)")
    parser.add_argument("--delay-n", type=int, default=100)
    parser.add_argument("--grid", type=int, nargs=2, default=(10, 6), metavar=("NX", "NZ"))
    parser.add_argument("--policies", nargs="+", default=None, help="default: every controller")
    parser.add_argument("--write", action="store_true", help="also update LEADERBOARD.md")
    parser.add_argument(
        "--workers", type=int, default=None, help="processes for the leaderboard's flights (default: every core)"
    )
    args = parser.parse_args(argv)
    if args.trajectories < 10 or args.epochs < 1:
        parser.error("--trajectories must be >= 10 and --epochs >= 1")
    board = [
        "-m",
        "evaluate.leaderboard",
        "--out",
        str(args.out / "leaderboard"),
        "--seed",
        str(args.seed),
        "--box-n",
        str(args.box_n),
        "--delay-n",
        str(args.delay_n),
        "--grid",
        *map(str, args.grid),
    ]
    if args.policies:
        board += ["--policies", *args.policies]
    if args.workers is not None:
        board += ["--workers", str(args.workers)]
    if args.from_scratch:
        models = args.out / "models"
        for eps in EPS:
            data = args.out / "data" / f"eps{eps:g}"
            _run(
                [
                    "-m",
                    "expert.dataset",
                    "--n",
                    str(args.trajectories),
                    "--eps",
                    f"{eps:g}",
                    "--seed",
                    str(args.seed),
                    "--out",
                    str(data),
                ]
            )
            _run(
                [
                    "-m",
                    "train.bc",
                    "--data",
                    str(data),
                    "--out",
                    str(shipped_gcnet(eps, models)),
                    "--epochs",
                    str(args.epochs),
                    "--seed",
                    str(args.seed),
                ]
            )
        board += ["--models", str(models)]
    elif args.write:
        board.append("--write")
    _run(board)


if __name__ == "__main__":
    main()
