"""Reinforcement-learning baselines with Stable-Baselines3 (PPO, SAC) on the native batch.

    python -m train.rl --algo ppo --steps 20000000 --envs 64 --seed 0 --out runs/ppo_seed0
    python -m train.rl --algo sac --steps 300000 --envs 8 --seed 0 --out runs/sac_seed0

A killed run resumes from its last checkpoint when the same command is run again.

Environment: ``Quad2DTargetSB3VecEnv`` (all drones in one native batch) with
actions in [-1, 1] (mapped to throttles by (a + 1) / 2). Reward: the
environment's, i.e. the negative of the paper's cost per step (-dt while not
at the target, ``-eps * int(u^2) dt``), ``-failure_penalty`` on failure, plus
potential-based shaping ``shaping * (phi - phi')`` with
``phi = d + shaping_speed * |v| + shaping_near * log(1 + d / 0.1 m)`` (``--shaping`` 1.0,
``--shaping-speed`` 0, ``--shaping-near`` 1.0 by default). The near-target log term
keeps the last centimetres worth reaching; the speed term is off because, under
discounting, it taxes accelerating now and refunds braking later. The shaping is
not discounted with gamma: the per-step bonus ``(1 - gamma) phi`` for staying away
would outweigh the time cost. docs/history.md records the runs behind these defaults.

Observations and rewards are normalised by SB3's ``VecNormalize``
(``--no-normalize`` turns it off); its observation statistics are saved in
``summary.json`` (key ``obs_norm``) and used by :func:`policies.rl_runs.load_rl_policy`.

Written to ``--out``: ``model.zip`` (SB3's format), ``checkpoints/``,
``checkpoint_selection.csv`` (the checkpoints compared), ``learning_curve.csv`` and ``.png`` (episode return,
length and arrival rate against env steps), ``summary.json`` (env steps, wall time,
the selected checkpoint, the command, the settings, the observation statistics, and
the deterministic policy's success rate and median arrival time on ``--eval-n``
starts from the paper's box).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize
from tqdm.auto import tqdm

from policies.rl_runs import load_rl_policy
from quad2d_env.config import Quad2DConfig, make_config
from quad2d_env.sb3_vec_env import Quad2DTargetSB3VecEnv

__all__ = ["train_rl", "load_rl_policy", "HYPERPARAMETERS"]

ALGOS: dict[str, type[PPO] | type[SAC]] = {"ppo": PPO, "sac": SAC}

HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    # PPO: 64 drones x 256 steps per rollout, a narrow initial action noise (log std -1:
    # std 0.37 on [-1, 1]) because full-width noise tumbles the drone before it learns to hover.
    "ppo": {
        "n_steps": 256,
        "batch_size": 4096,
        "n_epochs": 10,
        "learning_rate": 3e-4,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.0,
        "max_grad_norm": 0.5,
        "policy_kwargs": {"net_arch": [128, 128], "log_std_init": -1.0},
    },
    "sac": {
        "learning_rate": 3e-4,
        "buffer_size": 1_000_000,
        "batch_size": 256,
        "gamma": 0.99,
        "tau": 0.005,
        "learning_starts": 5_000,
        "train_freq": 1,
        "gradient_steps": 1,
        "policy_kwargs": {"net_arch": [256, 256]},
    },
}


class _Curve(BaseCallback):
    """Records finished episodes (VecMonitor's ``episode`` info), drives a tqdm bar and
    writes a checkpoint (model, normaliser, curve, wall time) every ``every`` env steps."""

    def __init__(
        self, total: int, progress: bool, out: Path, algo: str, every: int, rows: list[dict], wall0: float
    ) -> None:
        super().__init__()
        self.rows = rows
        self.total, self.progress, self.out, self.algo, self.every = total, progress, out, algo, every
        self.wall0 = wall0
        self.bar: tqdm | None = None  # made in _on_training_start

    def _on_training_start(self) -> None:
        self.start = time.perf_counter()
        self.next_save = (self.num_timesteps // self.every + 1) * self.every
        self.bar = tqdm(
            total=self.total, initial=self.num_timesteps, unit="step", desc=f"RL {self.algo}", disable=not self.progress
        )

    def wall(self) -> float:
        return self.wall0 + time.perf_counter() - self.start

    def _on_step(self) -> bool:
        assert self.bar is not None
        for info in self.locals.get("infos", []):
            ep = info.get("episode")
            if ep is not None:
                self.rows.append(
                    {
                        "timesteps": self.num_timesteps,
                        "return": ep["r"],
                        "length": ep["l"],
                        "arrived": float(info.get("arrived", False)),
                    }
                )
        self.bar.update(self.training_env.num_envs)
        if self.rows and self.n_calls % 50 == 0:
            recent = pd.DataFrame(self.rows[-500:])
            self.bar.set_postfix(ret=f"{recent['return'].mean():.2f}", arrived=f"{recent.arrived.mean():.0%}")
        if self.num_timesteps >= self.next_save:
            self.next_save += self.every
            save_checkpoint(self.model, self.out, self.algo, self.rows, self.wall())
        return True

    def _on_training_end(self) -> None:
        assert self.bar is not None
        self.bar.close()


def _checkpoints(out: Path, algo: str) -> list[tuple[int, Path]]:
    found = []
    for f in (out / "checkpoints").glob(f"{algo}_*_steps.zip"):
        m = re.fullmatch(rf"{algo}_(\d+)_steps\.zip", f.name)
        if m:
            found.append((int(m.group(1)), f))
    return sorted(found)


def save_checkpoint(model, out: Path, algo: str, rows: list[dict], wall: float) -> None:
    """Model, normaliser statistics, learning curve and wall time at ``model.num_timesteps``.

    The ``state.json`` naming the checkpoint is written last, so a run killed while
    saving resumes from the previous complete checkpoint.
    """
    ckpt = out / "checkpoints"
    ckpt.mkdir(parents=True, exist_ok=True)
    steps = int(model.num_timesteps)
    model.save(ckpt / f"{algo}_{steps}_steps.zip")
    venv = model.get_env()
    if isinstance(venv, VecNormalize):
        venv.save(str(ckpt / f"{algo}_vecnormalize_{steps}_steps.pkl"))
    if algo == "sac":
        model.save_replay_buffer(ckpt / f"{algo}_replay_buffer.pkl")
    pd.DataFrame(rows, columns=["timesteps", "return", "length", "arrived"]).to_csv(ckpt / "curve.csv", index=False)
    tmp = ckpt / "state.json.tmp"
    tmp.write_text(json.dumps({"timesteps": steps, "wall_time_s": wall}))
    tmp.replace(ckpt / "state.json")


def _obs_norm(venv) -> dict | None:
    if not isinstance(venv, VecNormalize):
        return None
    rms = venv.obs_rms
    assert isinstance(rms, RunningMeanStd)  # a Box observation space: one statistic, not one per key
    return {
        "obs_mean": rms.mean.tolist(),
        "obs_var": rms.var.tolist(),
        "clip_obs": float(venv.clip_obs),
        "epsilon": float(venv.epsilon),
    }


def evaluate_box(policy, config: Quad2DConfig, n: int, seed: int) -> dict:
    """Deterministic flights from ``n`` starts of the paper's box."""
    from evaluate.rollout import fly_batch
    from evaluate.suites import box_starts

    flights = fly_batch(policy, config, box_starts(config, n, seed), np.zeros((n, 2)))
    ok = flights.success
    t = np.where(ok, flights.arrival_time, np.nan)
    return {
        "eval_starts": n,
        "success_rate": float(ok.mean()),
        "median_arrival_time_s": float(np.nanmedian(t)) if ok.any() else None,
    }


VALIDATION_SEED = 12345
"""Box starts for choosing among checkpoints: not the starts the summary and the leaderboard use."""
VALIDATION_N = 200
"""How many of them."""


def select_checkpoint(
    out: Path, algo: str, venv, n: int = VALIDATION_N, device: str = "cpu", progress: bool = True
) -> tuple[PPO | SAC, dict | None, pd.DataFrame]:
    """The checkpoint that flies best from ``n`` validation starts of the paper's box.

    Best: highest success rate, then lowest median arrival time. The last update is not always the
    best, so the run keeps all checkpoints and picks on starts that no reported number uses.
    Returns (model, observation statistics, one row per checkpoint).
    """
    from policies.base import SB3Policy

    rows: list[dict[str, Any]] = []
    best: tuple[tuple[float, float], PPO | SAC, dict | None] | None = None
    for steps, path in tqdm(_checkpoints(out, algo), desc="checkpoint selection", disable=not progress):
        norm_file = path.with_name(f"{algo}_vecnormalize_{steps}_steps.pkl")
        model = ALGOS[algo].load(path, device=device)
        norm = _obs_norm(VecNormalize.load(str(norm_file), venv)) if norm_file.is_file() else None
        result = evaluate_box(
            SB3Policy(model, algo.upper(), (-1.0, 1.0), **(norm or {})), Quad2DConfig(), n, VALIDATION_SEED
        )
        rows.append(
            {
                "timesteps": steps,
                "success_rate": result["success_rate"],
                "median_arrival_time_s": result["median_arrival_time_s"],
            }
        )
        key = (result["success_rate"], -(result["median_arrival_time_s"] or np.inf))
        if best is None or key > best[0]:
            best = (key, model, norm)
    if best is None:
        raise ValueError(f"no {algo} checkpoints in {out / 'checkpoints'}")
    return best[1], best[2], pd.DataFrame(rows)


def train_rl(
    algo: str,
    steps: int,
    out: Path,
    envs: int = 64,
    seed: int = 0,
    shaping: float = 1.0,
    shaping_speed: float = 0.0,
    shaping_near: float = 1.0,
    normalize: bool = True,
    device: str = "cpu",
    eval_n: int = 100,
    progress: bool = True,
    checkpoint_every: int = 500_000,
    command: str = "",
    threads: int = 1,
    select: bool = True,
) -> dict:
    """Train ``algo`` ('ppo' or 'sac') for ``steps`` env steps; returns the summary written to ``out``.

    Resumes from the newest complete checkpoint in ``out/checkpoints`` if there is one.
    ``threads``: torch CPU threads (the small MLPs gain nothing from more; the simulator
    has its own OpenMP threads). ``select``: ship the checkpoint that flies best from
    validation starts (:func:`select_checkpoint`) rather than the last one.
    """
    import torch

    from policies.base import SB3Policy

    torch.set_num_threads(threads)
    if algo not in HYPERPARAMETERS:
        raise ValueError(f"algo must be one of {sorted(HYPERPARAMETERS)}, got {algo!r}")
    if steps < 1 or envs < 1 or checkpoint_every < 1:
        raise ValueError("steps, envs and checkpoint_every must be >= 1")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    params = dict(HYPERPARAMETERS[algo])
    config = make_config(shaping=shaping, shaping_speed=shaping_speed, shaping_near=shaping_near)
    venv: VecEnv = VecMonitor(Quad2DTargetSB3VecEnv(envs, config=config, seed=seed, symmetric_actions=True))
    if algo == "ppo":
        params["batch_size"] = min(params["batch_size"], params["n_steps"] * envs)
    cls = ALGOS[algo]
    state_file = out / "checkpoints" / "state.json"
    rows: list[dict] = []
    wall0 = 0.0
    if state_file.is_file():
        state = json.loads(state_file.read_text())
        done = int(state["timesteps"])
        ckpt = out / "checkpoints"
        if normalize:
            venv = VecNormalize.load(str(ckpt / f"{algo}_vecnormalize_{done}_steps.pkl"), venv)
        model = cls.load(ckpt / f"{algo}_{done}_steps.zip", env=venv, device=device)
        if isinstance(model, SAC) and (ckpt / f"{algo}_replay_buffer.pkl").is_file():
            model.load_replay_buffer(ckpt / f"{algo}_replay_buffer.pkl")
        curve = pd.read_csv(ckpt / "curve.csv")
        rows = curve[curve.timesteps <= done].to_dict(orient="records")
        wall0 = float(state["wall_time_s"])
        print(f"resuming {algo} from {done} env steps ({wall0:.0f} s so far)", file=sys.stderr)
    else:
        if normalize:
            venv = VecNormalize(venv, gamma=params["gamma"], clip_obs=10.0)
        model = cls("MlpPolicy", venv, seed=seed, device=device, verbose=0, **params)
    callback = _Curve(steps, progress, out, algo, checkpoint_every, rows, wall0)
    if model.num_timesteps < steps:
        model.learn(
            total_timesteps=steps - model.num_timesteps, callback=callback, reset_num_timesteps=not state_file.is_file()
        )
        wall = callback.wall()
    else:
        wall = wall0
    final_steps = int(model.num_timesteps)
    norm = _obs_norm(model.get_env())
    selected = final_steps
    if select and _checkpoints(out, algo):
        save_checkpoint(model, out, algo, rows, wall)  # the last update is a candidate too
        model, norm, table = select_checkpoint(out, algo, model.get_env(), device=device, progress=progress)
        table.to_csv(out / "checkpoint_selection.csv", index=False)
        selected = int(model.num_timesteps)
    model.save(out / "model.zip")
    table = pd.DataFrame(rows, columns=["timesteps", "return", "length", "arrived"])
    table.to_csv(out / "learning_curve.csv", index=False)
    _plot(table, out / "learning_curve.png", algo)
    policy = SB3Policy(model, algo.upper(), action_range=(-1.0, 1.0), **(norm or {}))
    summary = {
        "algo": algo,
        "env_steps": final_steps,
        "selected_checkpoint_steps": selected,
        "selection": f"best of the checkpoints on {VALIDATION_N} validation box starts (seed {VALIDATION_SEED})"
        if select
        else "last update",
        "wall_time_s": wall,
        "envs": envs,
        "seed": seed,
        "threads": threads,
        "shaping": shaping,
        "shaping_speed": shaping_speed,
        "shaping_near": shaping_near,
        "normalize": normalize,
        "hyperparameters": HYPERPARAMETERS[algo],
        "command": command,
        "obs_norm": norm,
        **evaluate_box(policy, Quad2DConfig(), eval_n, seed),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def _plot(table: pd.DataFrame, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), constrained_layout=True)
    if len(table):
        roll = table.astype(float).rolling(max(1, len(table) // 50), min_periods=1).mean()
        axes[0].plot(table.timesteps, roll["return"])
        axes[1].plot(table.timesteps, 100 * roll["arrived"])
    axes[0].set(xlabel="env steps", ylabel="episode return", title=f"{title}: return")
    axes[1].set(xlabel="env steps", ylabel="arrived [%]", title=f"{title}: episodes that arrived")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Every option checked before any work: a bad one used to fail only after training (--eval-n 0)."""
    for name in ("steps", "envs", "eval_n", "checkpoint_every", "threads"):
        value = getattr(args, name)
        if value < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    for name in ("shaping", "shaping_speed", "shaping_near"):
        if not math.isfinite(getattr(args, name)):
            parser.error(f"--{name.replace('_', '-')} must be a finite number, got {getattr(args, name)}")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out} is a file; give a run directory")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=sorted(HYPERPARAMETERS), required=True)
    parser.add_argument("--steps", type=int, required=True, help="environment steps (all drones together)")
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--shaping", type=float, default=1.0)
    parser.add_argument("--shaping-speed", type=float, default=0.0)
    parser.add_argument("--shaping-near", type=float, default=1.0)
    parser.add_argument("--no-normalize", action="store_true", help="train on raw observations and rewards")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--eval-n", type=int, default=100)
    parser.add_argument("--checkpoint-every", type=int, default=500_000)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--last", action="store_true", help="keep the last update instead of the best checkpoint")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    _check_args(parser, args)
    command = "python -m train.rl " + " ".join(argv if argv is not None else sys.argv[1:])
    summary = train_rl(
        args.algo,
        args.steps,
        args.out,
        args.envs,
        args.seed,
        args.shaping,
        args.shaping_speed,
        args.shaping_near,
        not args.no_normalize,
        args.device,
        args.eval_n,
        checkpoint_every=args.checkpoint_every,
        command=command,
        threads=args.threads,
        select=not args.last,
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "obs_norm"}, indent=2, default=str))
    return summary


if __name__ == "__main__":
    main()
