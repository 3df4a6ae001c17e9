"""RL training throughput: env steps per second, end to end, batched PPO against SB3's PPO on the same env.

    python benchmarks/bench_rl_throughput.py [--seconds 60] [--rounds 2] [--out benchmarks/results]
    python benchmarks/bench_rl_throughput.py --smoke            # seconds, tiny batches (the tests run it)

End to end: sampling (the native batch stepped, the networks evaluated) and the PPO updates,
as ``python -m train.ppo_batched`` and ``python -m train.rl --algo ppo`` train, from a fresh
start; each learner runs whole updates until ``--seconds`` have passed, after one warm-up update
that is not timed. Both fly the same environment (``Quad2DTarget-v0`` with the batched recipe's
reward at delay 0). The batched learner takes the recipe's settings (:class:`train.batched.settings.
PPOSettings`: drones, rollout, action repeat, epochs, minibatches); SB3's PPO takes ``train.rl``'s
(64 drones in one native batch, 256-step rollouts, 10 epochs of 4096-sample minibatches, behind
VecNormalize). Rounds are interleaved, so both see the same load; each figure is the median over
rounds. torch runs ``--threads`` threads in both. Writes ``rl_throughput.csv`` and prints the
markdown table (``rl_throughput.md`` beside it).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from train.batched.run import Trainer  # noqa: E402
from train.batched.settings import PPOSettings, env_configs  # noqa: E402

SMOKE: dict[str, Any] = {"envs": 64, "rollout": 8, "minibatches": 2, "epochs": 1}
"""The batched learner's sizes in ``--smoke`` (SB3 gets 8 drones, 64-step rollouts): the code path, not a figure."""


def batched_rate(settings: PPOSettings, seconds: float) -> dict:
    """Env steps/s of whole batched PPO updates (rollout and update) for ``seconds`` after one warm-up update."""
    trainer = Trainer(settings)
    trainer.segment(1, progress=False)  # warm-up: first allocations, the normaliser's first statistics
    start_updates, t0 = trainer.updates, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        trainer.segment(trainer.updates + 1, progress=False)
    wall = time.perf_counter() - t0
    steps = (trainer.updates - start_updates) * settings.update_steps
    return {
        "learner": "batched PPO (train.ppo_batched)",
        "envs": settings.envs,
        "batch": settings.batch,
        "action_repeat": settings.action_repeat,
        "env_steps": steps,
        "wall_s": wall,
    }


def sb3_rate(settings: PPOSettings, seconds: float, smoke: bool) -> dict:
    """Env steps/s of SB3 PPO with ``train.rl``'s hyperparameters on the same env, whole rollouts and updates."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from quad2d_env.sb3_vec_env import Quad2DTargetSB3VecEnv
    from train.rl import HYPERPARAMETERS

    params = dict(HYPERPARAMETERS["ppo"])
    envs = 8 if smoke else 64
    if smoke:
        params |= {"n_steps": 64, "n_epochs": 1}
    params["batch_size"] = min(params["batch_size"], params["n_steps"] * envs)
    config = env_configs(dataclasses.replace(settings, delays=(0.0,)))[0]
    venv = VecNormalize(
        VecMonitor(Quad2DTargetSB3VecEnv(envs, config=config, seed=settings.seed, symmetric_actions=True))
    )
    model = PPO("MlpPolicy", venv, seed=settings.seed, device="cpu", verbose=0, **params)
    per_update = params["n_steps"] * envs
    model.learn(per_update)  # warm-up
    t0, steps = time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        model.learn(per_update, reset_num_timesteps=False)
        steps += per_update
    return {
        "learner": "SB3 PPO (train.rl)",
        "envs": envs,
        "batch": per_update,
        "action_repeat": 1,
        "env_steps": steps,
        "wall_s": time.perf_counter() - t0,
    }


def measure(settings: PPOSettings, seconds: float, rounds: int, smoke: bool) -> pd.DataFrame:
    """One row per learner: the median env steps/s over interleaved rounds."""
    torch.set_num_threads(settings.threads)
    rows = []
    for r in range(rounds):
        for fn in (lambda: batched_rate(settings, seconds), lambda: sb3_rate(settings, seconds, smoke)):
            row = fn()
            rows.append({**row, "round": r, "env_steps_per_s": row["env_steps"] / row["wall_s"]})
    raw = pd.DataFrame(rows)
    table = raw.groupby("learner", sort=False).agg(
        envs=("envs", "first"),
        batch=("batch", "first"),
        action_repeat=("action_repeat", "first"),
        env_steps_per_s=("env_steps_per_s", "median"),
        rounds=("round", "count"),
    )
    table.insert(0, "threads", settings.threads)
    table["kernel_threads"] = os.environ.get("QUAD2D_NUM_THREADS", "auto")
    table["load_1min"] = os.getloadavg()[0]
    sb3 = table["env_steps_per_s"].iloc[-1]
    table["vs_sb3"] = table["env_steps_per_s"] / sb3
    return table.reset_index()


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0, help="timed seconds per learner per round")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (both learners)")
    parser.add_argument("--smoke", action="store_true", help="tiny batches and a second per learner (tests)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.rounds < 1 or args.threads < 1:
        parser.error("--seconds must be > 0, --rounds and --threads >= 1")
    settings = PPOSettings(threads=args.threads)
    seconds, rounds = args.seconds, args.rounds
    if args.smoke:
        settings = dataclasses.replace(settings, **SMOKE)
        seconds, rounds = min(seconds, 1.0), 1
    table = measure(settings, seconds, rounds, args.smoke)
    args.out.mkdir(parents=True, exist_ok=True)
    name = "rl_throughput_smoke" if args.smoke else "rl_throughput"
    table.to_csv(args.out / f"{name}.csv", index=False)
    markdown = table.to_markdown(index=False, floatfmt=".3g")
    (args.out / f"{name}.md").write_text(markdown + "\n")
    print(markdown)
    return table


if __name__ == "__main__":
    main()
