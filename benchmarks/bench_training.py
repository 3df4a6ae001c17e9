"""Training speed: behaviour-cloning epochs per precision, denormal mode and network.

    python benchmarks/bench_training.py [--rows 200000] [--rounds 3] [--threads 2] [--write]

Times ``train.bc.train_gcnet_bc``'s own epoch loop (the ``seconds`` of its history: the
minibatch steps, without validation) on generated state-control pairs, fine-tuning
each shipped G&CNet from its own weights (as every later training run here does:
a trained network, whose saturated softplus units produce denormal floats), in
float32 and bfloat16 autocast (``BCConfig.precision``), with denormals kept or
flushed to zero (``BCConfig.flush_denormal``). Each measurement runs in a fresh
process, since torch's worker threads take the denormal mode when they start.
Every figure is the median over ``--rounds`` interleaved rounds, and the speed-up is
against float32 with denormals kept, for the same network and batch, so the ratios
compare like with like on a noisy machine. What each mode does to the fitted MAE is
a separate, real-data measurement written beside the table in BENCHMARKS.md.
``--write`` replaces the "Training speed" section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from sections import cpu_model, publish, utc_stamp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from policies.gcnet import load_gcnet  # noqa: E402
from quad2d_env import PAPER_INITIAL_BOX  # noqa: E402
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES  # noqa: E402
from train.bc import BCConfig, train_gcnet_bc  # noqa: E402

BEGIN, END = "<!-- bench_training:begin -->", "<!-- bench_training:end -->"


def generated_pairs(n: int, seed: int = 0) -> pd.DataFrame:
    """``n`` states from the paper's box with smooth controls in (0, 1): the timing needs shapes, not optimality."""
    rng = np.random.default_rng(seed)
    box = np.asarray(PAPER_INITIAL_BOX)
    x = rng.uniform(box[:, 0], box[:, 1], (n, len(STATE_NAMES)))
    u = 1 / (1 + np.exp(-np.stack([x[:, 0] - x[:, 4], x[:, 1] + x[:, 4]], axis=1)))
    frame = pd.DataFrame(x, columns=list(STATE_NAMES))
    for k, name in enumerate(CONTROL_NAMES):
        frame[name] = u[:, k].astype(np.float32)
    return frame


def epoch_seconds(model: str, rows: int, precision: str, flush: bool, batch: int, threads: int) -> float:
    """Seconds of one fine-tune epoch of ``policies/models/MODEL`` (train_gcnet_bc's history), in this process."""
    if flush:  # before any parallel torch work: the worker threads inherit it
        torch.set_flush_denormal(True)
    splits = {"train": generated_pairs(rows, 0), "val": generated_pairs(1000, 1)}
    config = BCConfig(
        epochs=1,
        batch_size=batch,
        lr=1e-5,
        loss="l1",
        precision=precision,
        flush_denormal=flush,
        threads=threads,
        seed=0,
    )
    init = load_gcnet(ROOT / "policies" / "models" / model)
    return float(train_gcnet_bc(splits, config, progress=False, init=init)[1]["seconds"].iloc[-1])


def _in_fresh_process(*args) -> float:
    run = subprocess.run([sys.executable, __file__, "--one", *map(str, args)], capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"the timing run {args} failed:\n{run.stderr[-2000:]}")
    return float(json.loads(run.stdout.strip().splitlines()[-1])["seconds"])


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rows", type=int, default=200_000, help="training pairs per epoch")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[512])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "training_speed.csv")
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    parser.add_argument(
        "--one", nargs=6, metavar=("MODEL", "ROWS", "PRECISION", "FLUSH", "BATCH", "THREADS"), help=argparse.SUPPRESS
    )
    args = parser.parse_args(argv)
    if args.one:
        model, rows, precision, flush, batch, threads = args.one
        print(
            json.dumps(
                {"seconds": epoch_seconds(model, int(rows), precision, flush == "True", int(batch), int(threads))}
            )
        )
        return pd.DataFrame()
    if args.rows < 1 or args.rounds < 1 or args.threads < 1 or min(args.batch_sizes) < 1:
        parser.error("--rows, --rounds, --threads and --batch-sizes must be >= 1")
    networks = {}
    for name in ("gcnet_eps0.5", "gcnet_eps0.2"):
        cfg = load_gcnet(ROOT / "policies" / "models" / name).config
        networks[name] = f"{name} ({' x '.join(map(str, cfg.hidden))}{', asinh inputs' if cfg.asinh_scales else ''})"
    modes = [("fp32", False), ("fp32", True), ("bf16", False), ("bf16", True)]
    samples: dict[tuple, list[float]] = {}
    for _ in range(args.rounds):
        for name in networks:
            for batch in args.batch_sizes:
                for precision, flush in modes:
                    samples.setdefault((name, batch, precision, flush), []).append(
                        _in_fresh_process(name, args.rows, precision, flush, batch, args.threads)
                    )
    rows = []
    for (name, batch, precision, flush), secs in samples.items():
        base = float(np.median(samples[(name, batch, "fp32", False)]))
        med = float(np.median(secs))
        rows.append(
            {
                "network (fine-tuned from its weights)": networks[name],
                "batch": batch,
                "precision": precision,
                "denormals": "flushed" if flush else "kept",
                "epoch s (median)": med,
                "pairs / s": args.rows / med,
                "speed-up": base / med,
            }
        )
    table = pd.DataFrame(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out, index=False)
    command = "python benchmarks/bench_training.py" + "".join(f" {a}" for a in (argv or sys.argv[1:]) if a != "--write")
    md = "\n".join(
        [
            "## Training speed",
            "",
            f"Measured {utc_stamp()} on {cpu_model()}, {args.threads} torch threads, torch {torch.__version__}, with `{command}`"
            f" ({args.rows} generated pairs an epoch, median of {args.rounds} interleaved rounds; results also in"
            " `benchmarks/results/training_speed.csv`). Epoch: `train.bc`'s minibatch loop (L1, Adam, lr 1e-5), without"
            " validation; speed-up: against fp32 with denormals kept, same network and batch.",
            "",
            table.to_markdown(index=False, floatfmt=".3g"),
            "",
        ]
    )
    publish(md, BEGIN, END, args.write)
    return table


if __name__ == "__main__":
    main()
