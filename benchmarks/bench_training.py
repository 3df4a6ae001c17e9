"""Training speed: behaviour-cloning epochs per precision, batch size and architecture.

    python benchmarks/bench_training.py [--rows 200000] [--rounds 3] [--threads 2] [--write]

Times ``train.bc.train_bc``'s own epoch loop (the ``seconds`` of its history: the
minibatch steps, without validation) on generated state-control pairs, for the
paper's 3 x 100 G&CNet and the shipped eps = 0.2 architecture, in float32 and in
bfloat16 autocast (``BCConfig.precision``). Every figure is the median over
``--rounds`` interleaved rounds in this one process, and the speed-up is against
float32 at the same batch size and architecture, so the ratios compare like with
like on a noisy machine. What bf16 does to the fitted MAE is a separate, real-data
measurement, written beside the table in BENCHMARKS.md. ``--write`` replaces the
"Training speed" section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from sections import publish, utc_stamp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from policies.gcnet import load_gcnet  # noqa: E402
from quad2d_env import PAPER_INITIAL_BOX  # noqa: E402
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES  # noqa: E402
from train.bc import BCConfig, train_bc  # noqa: E402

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


def epoch_seconds(splits: dict, hidden: tuple[int, ...], asinh: tuple[float, ...], precision: str,
                  batch: int, threads: int) -> float:
    """Seconds of one training epoch (train_bc's history), for a fresh network of that architecture."""
    config = BCConfig(epochs=1, batch_size=batch, lr=1e-4, loss="l1", hidden=hidden, asinh_scales=asinh,
                      precision=precision, threads=threads, seed=0)
    history = train_bc(splits, config, progress=False)[1]
    return float(history["seconds"].iloc[-1])


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rows", type=int, default=200_000, help="training pairs per epoch")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[512, 2048])
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args(argv)
    if args.rows < 1 or args.rounds < 1 or args.threads < 1 or min(args.batch_sizes) < 1:
        parser.error("--rows, --rounds, --threads and --batch-sizes must be >= 1")
    shipped = load_gcnet(ROOT / "policies" / "models" / "gcnet_eps0.2").config
    archs = {"paper 3 x 100": ((100, 100, 100), ()),
             f"shipped eps 0.2 ({' x '.join(map(str, shipped.hidden))}, asinh inputs)":
                 (tuple(shipped.hidden), tuple(shipped.asinh_scales))}
    splits = {"train": generated_pairs(args.rows, 0), "val": generated_pairs(1000, 1)}
    epoch_seconds(splits, (16,), (), "bf16", 512, args.threads)  # warm-up: thread pool, oneDNN kernels
    samples: dict[tuple, list[float]] = {}
    for _ in range(args.rounds):
        for arch, (hidden, asinh) in archs.items():
            for batch in args.batch_sizes:
                for precision in ("fp32", "bf16"):
                    samples.setdefault((arch, batch, precision), []).append(
                        epoch_seconds(splits, hidden, asinh, precision, batch, args.threads))
    rows = []
    for (arch, batch, precision), secs in samples.items():
        base = float(np.median(samples[(arch, batch, "fp32")]))
        med = float(np.median(secs))
        rows.append({"network": arch, "batch": batch, "precision": precision, "epoch s (median)": med,
                     "pairs / s": args.rows / med, "speed-up vs fp32": base / med})
    table = pd.DataFrame(rows)
    out = ROOT / "benchmarks" / "results" / "training_speed.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(out, index=False)
    command = "python benchmarks/bench_training.py" + "".join(f" {a}" for a in (argv or sys.argv[1:]) if a != "--write")
    cpu = platform.processor() or "unknown CPU"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    md = "\n".join([
        "## Training speed", "",
        f"Measured {utc_stamp()} on {cpu}, {args.threads} torch threads, torch {torch.__version__}, with `{command}`"
        f" ({args.rows} generated pairs an epoch, median of {args.rounds} interleaved rounds; results also in"
        " `benchmarks/results/training_speed.csv`). Epoch: `train.bc`'s minibatch loop (L1, Adam), without validation.",
        "", table.to_markdown(index=False, floatfmt=".3g"), ""])
    publish(md, BEGIN, END, args.write)
    return table


if __name__ == "__main__":
    main()
