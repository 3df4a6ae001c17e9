"""Environment speed: single Quad2DTarget-v0 against CartPole-v1, and the native batch.

    python benchmarks/bench_env.py [--rounds 5] [--write]

Every figure is the median over ``--rounds`` interleaved rounds measured in
this one process, so the ratios compare like with like on a noisy machine.
``--write`` replaces the environment section of BENCHMARKS.md with the table.
Every returned observation and info array is a fresh array (nothing aliases the
simulator's buffers), so the vector figures include those copies.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
from sections import cpu_model, replace_section, utc_stamp

import quad2d_env
from quad2d_env import _sim
from quad2d_env.episode import Episodes
from quad2d_env.simulator import Simulator
from quad2d_env.vector import Quad2DTargetVectorEnv

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- bench_env:begin -->", "<!-- bench_env:end -->"


def single_env_rate(env_id: str, steps: int, seed: int = 0) -> float:
    """Env steps per second of ``gymnasium.make(env_id)`` (with its default wrappers)."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(1024)]
    env.reset(seed=seed)
    start = time.perf_counter()
    for k in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[k & 1023])
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def batch_rate(kind: str, n: int, min_env_steps: int, seed: int = 0, threads: int | None = None) -> float:
    """Env steps per second (drones x steps) of the batched simulator at N = n.

    ``threads`` sets ``Simulator.max_threads`` (None: the package default)."""
    cfg = quad2d_env.Quad2DConfig()
    rng = np.random.default_rng(seed)
    reps = max(20, min_env_steps // n)
    # Throttles around hover keep drones flying (not failing) for the whole run.
    actions = (cfg.hover_throttle + rng.uniform(-0.05, 0.05, (16, n, 2))).astype(np.float32)
    if kind == "kernel":
        sim = Simulator(cfg, n)
        box = np.asarray(cfg.initial_box)
        sim.reset(slice(None), rng.uniform(box[:, 0], box[:, 1], (n, 6)), np.zeros((n, 2)))
        step = sim.step
    elif kind == "task":
        task = Episodes(cfg, n, autoreset=True)
        task.seed([seed + i for i in range(n)])
        task.reset()
        sim, step = task.sim, task.step
    else:
        venv = Quad2DTargetVectorEnv(num_envs=n)
        venv.reset(seed=seed)
        sim, step = venv.episodes.sim, venv.step
    if threads is not None:
        sim.max_threads = threads
    step(actions[0])  # warm-up (the pool's workers start at the first threaded step)
    start = time.perf_counter()
    for k in range(reps):
        step(actions[k & 15])
    return n * reps / (time.perf_counter() - start)


# Kernel variants at N = 4096 beside the package default (max_threads 0: from _sim.PAR_MIN drones,
# every core while the pool measures faster than one thread): each thread count forced.
THREAD_VARIANTS = {"1 thread": 1, **({f"{_sim.CPU_COUNT} threads": _sim.CPU_COUNT} if _sim.CPU_COUNT > 1 else {})}


def load() -> str:
    return "load average {:.2f} / {:.2f} / {:.2f} (1 / 5 / 15 min)".format(*os.getloadavg())


def machine() -> str:
    return f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, gymnasium {gym.__version__}, numpy {np.__version__}"


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--single-steps", type=int, default=100_000)
    parser.add_argument("--batch-env-steps", type=int, default=20_000_000)
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args(argv)

    samples: dict[str, list[float]] = {}
    load_before = load()
    for _ in range(args.rounds):
        for env_id in ("Quad2DTarget-v0", "CartPole-v1"):
            samples.setdefault(f"single|gymnasium.make('{env_id}')|1", []).append(
                single_env_rate(env_id, args.single_steps)
            )
        for kind, label in (
            ("kernel", "Simulator.step"),
            ("task", "Episodes.step (autoreset)"),
            ("vector", "make_vec VectorEnv.step"),
        ):
            for n in (1, 64, 4096):
                budget = args.batch_env_steps if n > 1 else args.single_steps * 4
                samples.setdefault(f"batch|{label}|{n}", []).append(batch_rate(kind, n, budget))
        for label, threads in THREAD_VARIANTS.items():
            samples.setdefault(f"batch|Simulator.step, {label}|4096", []).append(
                batch_rate("kernel", 4096, args.batch_env_steps, threads=threads)
            )
    rows = []
    for key, values in samples.items():
        group, what, n = key.split("|")
        rows.append(
            {
                "group": group,
                "what": what,
                "N": int(n),
                "median steps/s": float(np.median(values)),
                "min": float(np.min(values)),
                "max": float(np.max(values)),
                "rounds": len(values),
            }
        )
    table = pd.DataFrame(rows)
    quad = table.loc[table.what == "gymnasium.make('Quad2DTarget-v0')", "median steps/s"].item()
    cart = table.loc[table.what == "gymnasium.make('CartPole-v1')", "median steps/s"].item()

    def rate(what: str, n: int) -> float:
        return table.loc[(table.what == what) & (table.N == n), "median steps/s"].item() / 1e6

    stamp = utc_stamp()
    out_dir = ROOT / "benchmarks" / "results"
    out_dir.mkdir(parents=True, exist_ok=True)
    table.to_csv(out_dir / "env_speed.csv", index=False)

    fmt = table.copy()
    for col in ("median steps/s", "min", "max"):
        fmt[col] = fmt[col].map(lambda v: f"{v / 1e6:.2f} M" if v >= 1e6 else f"{v / 1e3:.0f} k")
    md = "\n".join(
        [
            f"Measured {stamp} on {machine()}, with `python benchmarks/bench_env.py --rounds {args.rounds}`"
            " (results also in `benchmarks/results/env_speed.csv`). Machine load: "
            f"{load_before} before, {load()} after; other jobs share the cores, so compare figures within this table.",
            "",
            fmt.to_markdown(index=False),
            "",
            f"Single environment: Quad2DTarget-v0 / CartPole-v1 = **{quad / cart:.2f}x** (target: >= 3).  ",
            f"make_vec VectorEnv.step: **{rate('make_vec VectorEnv.step', 4096):.1f} M** env-steps/s at N = 4096 "
            f"(target: >= 20 M), **{rate('make_vec VectorEnv.step', 64):.1f} M** at N = 64 (target: >= 6 M).  ",
            f"Kernel at N = 4096: **{rate('Simulator.step', 4096):.1f} M** with the package default (from "
            f"`_sim.PAR_MIN` = {_sim.PAR_MIN} drones the kernel's own pool on all {_sim.CPU_COUNT} cores, while it "
            "measures faster than one thread; workers asleep between steps), "
            + ", ".join(
                f"**{rate('Simulator.step, ' + label, 4096):.1f} M** on {label} forced" for label in THREAD_VARIANTS
            )
            + " (target: >= 25 M).",
        ]
    )
    print(md)
    if args.write:
        replace_section(ROOT / "BENCHMARKS.md", BEGIN, END, md, heading="## Environment speed")
    return table


if __name__ == "__main__":
    main()
