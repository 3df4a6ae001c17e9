"""Reinforcement-learning baselines with Stable-Baselines3 (PPO, SAC) on the native batch.

    python -m train.rl --algo ppo --steps 2000000 --envs 64 --seed 0 --out runs/ppo_seed0
    python -m train.rl --algo sac --steps 300000 --envs 8 --seed 0 --out runs/sac_seed0

Environment: ``Quad2DTargetSB3VecEnv`` (all drones in one native batch) with
actions in [-1, 1] (mapped to throttles by (a + 1) / 2). Reward: the
environment's, i.e. the negative of the paper's cost per step (-dt while not
at the target, ``-eps * int(u^2) dt``), ``-failure_penalty`` on failure, plus
potential-based shaping on the distance to the target (``--shaping``, default
1.0; potential-based, so the optimal policy is unchanged).

Written to ``--out``: ``model.zip`` (SB3's format), ``checkpoints/``,
``learning_curve.csv`` and ``.png`` (episode return, length and arrival rate
against env steps), ``summary.json`` (env steps, wall time, the command, and
the deterministic policy's success rate and median arrival time on
``--eval-n`` starts from the paper's box).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, CallbackList
from stable_baselines3.common.vec_env import VecMonitor
from tqdm.auto import tqdm

from quad2d_env.config import Quad2DConfig, make_config
from quad2d_env.sb3_vec_env import Quad2DTargetSB3VecEnv

__all__ = ["train_rl", "HYPERPARAMETERS"]

HYPERPARAMETERS = {
    # Starting points from SB3's zoo defaults for continuous control; not tuned on this task yet.
    "ppo": {"n_steps": 256, "batch_size": 2048, "n_epochs": 5, "learning_rate": 3e-4, "gamma": 0.995,
            "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0, "policy_kwargs": {"net_arch": [128, 128]}},
    "sac": {"learning_rate": 3e-4, "buffer_size": 1_000_000, "batch_size": 256, "gamma": 0.995, "tau": 0.005,
            "learning_starts": 5_000, "train_freq": 1, "gradient_steps": 1, "policy_kwargs": {"net_arch": [256, 256]}},
}


class _Curve(BaseCallback):
    """Records finished episodes (VecMonitor's ``episode`` info) and drives a tqdm bar."""

    def __init__(self, total: int, progress: bool) -> None:
        super().__init__()
        self.rows: list[dict] = []
        self.bar = tqdm(total=total, unit="step", desc="RL", disable=not progress)

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            ep = info.get("episode")
            if ep is not None:
                self.rows.append({"timesteps": self.num_timesteps, "return": ep["r"], "length": ep["l"],
                                  "arrived": bool(info.get("arrived", False))})
        self.bar.update(self.training_env.num_envs)
        if self.rows and self.n_calls % 50 == 0:
            recent = pd.DataFrame(self.rows[-200:])
            self.bar.set_postfix(ret=f"{recent['return'].mean():.2f}", arrived=f"{recent.arrived.mean():.0%}")
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def evaluate_box(model, config: Quad2DConfig, n: int, seed: int) -> dict:
    """Deterministic flights from ``n`` starts of the paper's box."""
    from evaluate.rollout import fly_batch
    from evaluate.suites import box_starts
    from policies.base import SB3Policy

    flights = fly_batch(SB3Policy(model, "rl", action_range=(-1.0, 1.0)), config, box_starts(config, n, seed),
                        np.zeros((n, 2)))
    t = np.where(flights.arrived, flights.end * config.dt, np.nan)
    return {"eval_starts": n, "success_rate": float(flights.arrived.mean()),
            "median_arrival_time_s": float(np.nanmedian(t)) if flights.arrived.any() else None}


def train_rl(algo: str, steps: int, out: Path, envs: int = 64, seed: int = 0, shaping: float = 1.0,
             device: str = "cpu", eval_n: int = 100, progress: bool = True, checkpoint_every: int = 200_000,
             command: str = "") -> dict:
    """Train ``algo`` ('ppo' or 'sac') for ``steps`` env steps; returns the summary written to ``out``."""
    if algo not in HYPERPARAMETERS:
        raise ValueError(f"algo must be one of {sorted(HYPERPARAMETERS)}, got {algo!r}")
    if steps < 1 or envs < 1:
        raise ValueError("steps and envs must be >= 1")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = make_config(shaping=shaping)
    venv = VecMonitor(Quad2DTargetSB3VecEnv(envs, config=config, seed=seed, symmetric_actions=True))
    params = dict(HYPERPARAMETERS[algo])
    if algo == "ppo":
        params["batch_size"] = min(params["batch_size"], params["n_steps"] * envs)
    cls = PPO if algo == "ppo" else SAC
    model = cls("MlpPolicy", venv, seed=seed, device=device, verbose=0, **params)
    curve = _Curve(steps, progress)
    every = max(1, checkpoint_every // envs)
    callbacks = CallbackList([curve, CheckpointCallback(every, str(out / "checkpoints"), name_prefix=algo)])
    start = time.perf_counter()
    model.learn(total_timesteps=steps, callback=callbacks)
    wall = time.perf_counter() - start
    model.save(out / "model.zip")
    table = pd.DataFrame(curve.rows, columns=["timesteps", "return", "length", "arrived"])
    table.to_csv(out / "learning_curve.csv", index=False)
    _plot(table, out / "learning_curve.png", algo)
    summary = {"algo": algo, "env_steps": int(model.num_timesteps), "wall_time_s": wall, "envs": envs,
               "seed": seed, "shaping": shaping, "hyperparameters": HYPERPARAMETERS[algo], "command": command,
               **evaluate_box(model, Quad2DConfig(), eval_n, seed)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def _plot(table: pd.DataFrame, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), constrained_layout=True)
    if len(table):
        roll = table.rolling(max(1, len(table) // 50), min_periods=1).mean(numeric_only=True)
        axes[0].plot(table.timesteps, roll["return"])
        axes[1].plot(table.timesteps, 100 * roll["arrived"])
    axes[0].set(xlabel="env steps", ylabel="episode return", title=f"{title}: return")
    axes[1].set(xlabel="env steps", ylabel="arrived [%]", title=f"{title}: episodes that arrived")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=sorted(HYPERPARAMETERS), required=True)
    parser.add_argument("--steps", type=int, required=True, help="environment steps (all drones together)")
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--shaping", type=float, default=1.0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--eval-n", type=int, default=100)
    parser.add_argument("--checkpoint-every", type=int, default=200_000)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    command = "python -m train.rl " + " ".join(argv if argv is not None else sys.argv[1:])
    summary = train_rl(args.algo, args.steps, args.out, args.envs, args.seed, args.shaping, args.device,
                       args.eval_n, checkpoint_every=args.checkpoint_every, command=command)
    print(json.dumps(summary, indent=2, default=str))
    return summary


if __name__ == "__main__":
    main()
