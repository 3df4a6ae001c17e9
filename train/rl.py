"""Reinforcement-learning baselines with Stable-Baselines3 (PPO, SAC) on the native batch.

    python -m train.rl --algo ppo --steps 20000000 --envs 64 --seed 0 --out runs/ppo_seed0
    python -m train.rl --algo sac --steps 300000 --envs 8 --seed 0 --out runs/sac_seed0
    python -m train.rl --algo ppo --env waypoints --steps 8000000 --envs 64 --out runs/ppo_course

A killed run resumes from its last checkpoint when the same command is run again.
Rerun with a smaller ``--steps`` than the checkpoints reached to stop there: no more
training, the checkpoints are compared and the best is shipped. The run records its
settings (every option its checkpoints depend on) in ``OUT/settings.json`` before it
trains: a rerun with other settings is refused, naming them (``--restart`` deletes the
checkpoints and starts afresh). A finished run (``summary.json`` written, or a
``model.zip`` with no checkpoints to resume) is refused unless ``--overwrite``; with it, the
same settings resume from the run's checkpoints (to a larger ``--steps``, say).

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

``--env waypoints``: the course environment ``Quad2DWaypoints-v0`` instead
(``Quad2DWaypointsSB3VecEnv``, ``course="random"``, ``lookahead=1``: observations of 8),
with its own rewards (time, power, failure, progress 1 per m toward the waypoint in
force, 1 per gate passed and for completion) plus the same potential shaping as on the
target, toward the waypoint in force (``--shaping`` 1.0, ``--shaping-near`` 1.0 by
default; its potential is recomputed for the new waypoint after a gate, so a gate
costs nothing). Without the shaping (``--shaping 0``) a 9M-step run passed every gate of
the validation courses but circled the final stop at 1-2 m/s within 0.5 m and never
arrived (the stop needs 0.1 m and 0.1 m/s, and only the time cost rewards it). Episodes: the suite's hold at
the final stop (``hold_time`` 2 s) within :data:`COURSE_EPISODE_TIME` s. Each drone
draws its courses from its own seeded stream, seeds ``COURSE_STREAM_SEED + seed + i``
(a stream's first course is ``random_course`` of its seed, so the offset keeps the
course suite's seeds 0..199 out of training). Checkpoints are compared on
:data:`COURSE_VALIDATION_N` validation courses ``random_course(COURSE_VALIDATION_SEED + i)``
flown as the course suite flies them (delay 0, 2 s hold, 90 s limit): most completed,
then lowest mean course time, then most waypoints reached; the summary reports the same on the named courses and
the suite's first ``--eval-n`` random courses.

Observations and rewards are normalised by SB3's ``VecNormalize``
(``--no-normalize`` turns it off); its observation statistics are saved in
``summary.json`` (key ``obs_norm``) and used by :func:`policies.rl_runs.load_rl_policy`.

Written to ``--out``: ``model.zip`` (SB3's format), ``checkpoints/``,
``checkpoint_selection.csv`` (the checkpoints compared), ``learning_curve.csv`` and ``.png`` (episode return,
length and arrival rate against env steps), ``summary.json`` (env steps, wall time,
the selected checkpoint, the command, the settings, the observation statistics, and
the deterministic policy's success rate and median arrival time on ``--eval-n``
starts from the paper's box; with ``--env waypoints``: its completion rate and mean
course time on courses).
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
from quad2d_env.waypoints_sb3_vec_env import Quad2DWaypointsSB3VecEnv
from train.rl_rerun import prepare_out, rl_settings
from train.run_settings import RerunRefused

__all__ = ["train_rl", "load_rl_policy", "HYPERPARAMETERS", "ENVS", "select_checkpoint", "evaluate_courses"]

ALGOS: dict[str, type[PPO] | type[SAC]] = {"ppo": PPO, "sac": SAC}
ENVS = ("target", "waypoints")
"""``--env``: ``Quad2DTarget-v0`` (the default) or the course environment ``Quad2DWaypoints-v0``."""
SHAPING_DEFAULTS = {"target": (1.0, 0.0, 1.0), "waypoints": (1.0, 0.0, 1.0)}
"""(shaping, shaping_speed, shaping_near) per env when not given (see the module docstring)."""
COURSE_LOOKAHEAD = 1
"""Waypoint offsets the course policy observes."""
COURSE_EPISODE_TIME = 30.0
"""Training episodes on courses: simulated seconds before truncation (the hold included)."""
COURSE_STREAM_SEED = 100_000
"""Training courses: drone i draws from the stream of seed ``COURSE_STREAM_SEED + seed + i``."""
COURSE_VALIDATION_SEED = 5000
"""Checkpoint selection on courses: ``random_course(COURSE_VALIDATION_SEED + i)``, seeds no suite flies."""
COURSE_VALIDATION_N = 50
"""How many of them."""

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


def course_flight_config() -> Quad2DConfig:
    """How the course suite flies a course at delay 0: the 2 s hold at the final stop, the suite's time limit."""
    import dataclasses

    from evaluate.course_suite import COURSE_TIME_LIMIT
    from evaluate.suites import HOLD, with_hold

    base = Quad2DConfig()
    return with_hold(dataclasses.replace(base, max_episode_time=max(base.max_episode_time, COURSE_TIME_LIMIT)), HOLD)


def evaluate_courses(policy, courses: list) -> dict:
    """Deterministic flights over ``courses`` as the course suite flies them (delay 0)."""
    from evaluate.course_suite import fly_courses

    flown = fly_courses(policy, course_flight_config(), courses)
    done = flown["completed"].to_numpy(dtype=bool)
    waypoints = np.array([c.num_waypoints for c in courses])
    return {
        "eval_courses": len(courses),
        "completion_rate": float(done.mean()),
        "mean_course_time_s": float(flown["course_time"][done].mean()) if done.any() else None,
        # gates passed and the stop held, as a share of the waypoints: what tells apart runs that complete nothing
        "waypoint_rate": float(((flown["gates_passed"].to_numpy() + done) / waypoints).mean()),
    }


def validation_courses(n: int = COURSE_VALIDATION_N) -> list:
    """The courses checkpoints are compared on: ``random_course(COURSE_VALIDATION_SEED + i)``, ``i < n``."""
    from quad2d_env.courses import random_course

    return [random_course(COURSE_VALIDATION_SEED + i) for i in range(n)]


def make_policy(model, algo: str, norm: dict | None, env: str = "target"):
    """The deterministic policy of ``model`` for ``env``'s observations (``norm``: VecNormalize statistics)."""
    from policies.base import SB3Policy
    from policies.rl_runs import SB3CoursePolicy

    if env == "waypoints":
        return SB3CoursePolicy(model, algo.upper(), (-1.0, 1.0), lookahead=COURSE_LOOKAHEAD, **(norm or {}))
    return SB3Policy(model, algo.upper(), (-1.0, 1.0), **(norm or {}))


VALIDATION_SEED = 12345
"""Box starts for choosing among checkpoints: not the starts the summary and the leaderboard use."""
VALIDATION_N = 200
"""How many of them."""


def select_checkpoint(
    out: Path,
    algo: str,
    venv,
    n: int | None = None,
    device: str = "cpu",
    progress: bool = True,
    env: str = "target",
) -> tuple[PPO | SAC, dict | None, pd.DataFrame]:
    """The checkpoint that flies best from ``n`` validation starts of the paper's box
    (:data:`VALIDATION_N` by default), or, for ``env="waypoints"``, over ``n`` validation
    courses (:func:`validation_courses`, :data:`COURSE_VALIDATION_N` by default).

    Best: highest success rate, then lowest median arrival time; on courses, highest
    completion rate, then lowest mean course time, then (among checkpoints that complete
    none) the highest share of waypoints reached. The last update is not always the
    best, so the run keeps all checkpoints and picks on starts that no reported number uses.
    Returns (model, observation statistics, one row per checkpoint).
    """
    courses = validation_courses(COURSE_VALIDATION_N if n is None else n) if env == "waypoints" else None
    rows: list[dict[str, Any]] = []
    best: tuple[tuple[float, ...], PPO | SAC, dict | None] | None = None
    for steps, path in tqdm(_checkpoints(out, algo), desc="checkpoint selection", disable=not progress):
        norm_file = path.with_name(f"{algo}_vecnormalize_{steps}_steps.pkl")
        model = ALGOS[algo].load(path, device=device)
        norm = _obs_norm(VecNormalize.load(str(norm_file), venv)) if norm_file.is_file() else None
        policy = make_policy(model, algo, norm, env)
        key: tuple[float, ...]
        if courses is not None:
            result = evaluate_courses(policy, courses)
            rows.append(
                {
                    "timesteps": steps,
                    "completion_rate": result["completion_rate"],
                    "mean_course_time_s": result["mean_course_time_s"],
                    "waypoint_rate": result["waypoint_rate"],
                }
            )
            key = (result["completion_rate"], -(result["mean_course_time_s"] or np.inf), result["waypoint_rate"])
        else:
            result = evaluate_box(policy, Quad2DConfig(), VALIDATION_N if n is None else n, VALIDATION_SEED)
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


def training_config(env: str, shaping: float, shaping_speed: float, shaping_near: float) -> Quad2DConfig:
    """The config training flies: the default one with the shaping; on courses also the suite's hold and
    :data:`COURSE_EPISODE_TIME`."""
    if env == "waypoints":
        from evaluate.suites import HOLD

        return make_config(
            shaping=shaping,
            shaping_speed=shaping_speed,
            shaping_near=shaping_near,
            hold_time=HOLD,
            max_episode_time=COURSE_EPISODE_TIME,
        )
    return make_config(shaping=shaping, shaping_speed=shaping_speed, shaping_near=shaping_near)


def training_vec_env(env: str, envs: int, seed: int, config: Quad2DConfig) -> Quad2DTargetSB3VecEnv:
    """The batch training steps (actions in [-1, 1]): on courses, random courses from the streams of
    seeds ``COURSE_STREAM_SEED + seed + i``."""
    if env == "waypoints":
        return Quad2DWaypointsSB3VecEnv(
            envs,
            course="random",
            lookahead=COURSE_LOOKAHEAD,
            config=config,
            seed=COURSE_STREAM_SEED + seed,
            symmetric_actions=True,
        )
    return Quad2DTargetSB3VecEnv(envs, config=config, seed=seed, symmetric_actions=True)


def train_rl(
    algo: str,
    steps: int,
    out: Path,
    envs: int = 64,
    seed: int = 0,
    shaping: float | None = None,
    shaping_speed: float | None = None,
    shaping_near: float | None = None,
    normalize: bool = True,
    device: str = "cpu",
    eval_n: int = 100,
    progress: bool = True,
    checkpoint_every: int = 500_000,
    command: str = "",
    threads: int = 1,
    select: bool = True,
    env: str = "target",
    overwrite: bool = False,
    restart: bool = False,
) -> dict:
    """Train ``algo`` ('ppo' or 'sac') for ``steps`` env steps; returns the summary written to ``out``.

    Resumes from the newest complete checkpoint in ``out/checkpoints`` if there is one.
    ``threads``: torch CPU threads (the small MLPs gain nothing from more; the simulator
    has its own OpenMP threads). ``select``: ship the checkpoint that flies best from
    validation starts (:func:`select_checkpoint`) rather than the last one. ``env``: one of
    :data:`ENVS`; the shaping arguments default to :data:`SHAPING_DEFAULTS` of it.
    ``overwrite``, ``restart``: see :func:`train.rl_rerun.check_rerun`, which refuses before anything is written.
    """
    import torch

    torch.set_num_threads(threads)
    if algo not in HYPERPARAMETERS:
        raise ValueError(f"algo must be one of {sorted(HYPERPARAMETERS)}, got {algo!r}")
    if env not in ENVS:
        raise ValueError(f"env must be one of {list(ENVS)}, got {env!r}")
    defaults = SHAPING_DEFAULTS[env]
    shaping = defaults[0] if shaping is None else shaping
    shaping_speed = defaults[1] if shaping_speed is None else shaping_speed
    shaping_near = defaults[2] if shaping_near is None else shaping_near
    if steps < 1 or envs < 1 or checkpoint_every < 1:
        raise ValueError("steps, envs and checkpoint_every must be >= 1")
    out = Path(out)
    shaped = (shaping, shaping_speed, shaping_near)
    settings = rl_settings(
        algo, env, envs, seed, shaped, normalize, device, threads, checkpoint_every, HYPERPARAMETERS[algo]
    )
    prepare_out(out, settings, overwrite, restart)
    params = dict(HYPERPARAMETERS[algo])
    config = training_config(env, shaping, shaping_speed, shaping_near)
    venv: VecEnv = VecMonitor(training_vec_env(env, envs, seed, config))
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
        model, norm, table = select_checkpoint(out, algo, model.get_env(), device=device, progress=progress, env=env)
        table.to_csv(out / "checkpoint_selection.csv", index=False)
        selected = int(model.num_timesteps)
    model.save(out / "model.zip")
    table = pd.DataFrame(rows, columns=["timesteps", "return", "length", "arrived"])
    table.to_csv(out / "learning_curve.csv", index=False)
    _plot(table, out / "learning_curve.png", algo)
    policy = make_policy(model, algo, norm, env)
    if env == "waypoints":
        from evaluate.course_suite import suite_courses

        courses = suite_courses(eval_n, 0)
        selection = (
            f"best of the checkpoints on {COURSE_VALIDATION_N} validation courses "
            f"(random_course seeds {COURSE_VALIDATION_SEED}..{COURSE_VALIDATION_SEED + COURSE_VALIDATION_N - 1}): "
            "completion rate, then mean course time, then share of waypoints reached"
        )
        scores = {
            "eval": f"the named courses and random_course seeds 0..{eval_n - 1}, delay 0, 2 s hold",
            **evaluate_courses(policy, courses),
        }
    else:
        selection = f"best of the checkpoints on {VALIDATION_N} validation box starts (seed {VALIDATION_SEED})"
        scores = evaluate_box(policy, Quad2DConfig(), eval_n, seed)
    course_keys = (
        {
            "env": "Quad2DWaypoints-v0",
            "course": "random",
            "lookahead": COURSE_LOOKAHEAD,
            "course_stream_seed": COURSE_STREAM_SEED + seed,
            "hold_time_s": config.hold_time,
            "max_episode_time_s": config.max_episode_time,
        }
        if env == "waypoints"
        else {}
    )
    summary = {
        "algo": algo,
        **course_keys,
        "env_steps": final_steps,
        "selected_checkpoint_steps": selected,
        "selection": selection if select else "last update",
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
        **scores,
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
        if getattr(args, name) is not None and not math.isfinite(getattr(args, name)):
            parser.error(f"--{name.replace('_', '-')} must be a finite number, got {getattr(args, name)}")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out} is a file; give a run directory")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        prog="python -m train.rl", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", choices=sorted(HYPERPARAMETERS), required=True)
    parser.add_argument("--steps", type=int, required=True, help="environment steps (all drones together)")
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument(
        "--env",
        choices=ENVS,
        default="target",
        help="target: Quad2DTarget-v0 (default); waypoints: Quad2DWaypoints-v0 on random courses",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--shaping", type=float, default=None, help="default: 1.0")
    parser.add_argument("--shaping-speed", type=float, default=None, help="default: 0")
    parser.add_argument("--shaping-near", type=float, default=None, help="default: 1.0")
    parser.add_argument("--no-normalize", action="store_true", help="train on raw observations and rewards")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--eval-n", type=int, default=100)
    parser.add_argument("--checkpoint-every", type=int, default=500_000)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--last", action="store_true", help="keep the last update instead of the best checkpoint")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--overwrite", action="store_true", help="replace a finished run at --out")
    parser.add_argument(
        "--restart",
        action="store_true",
        help="delete OUT/checkpoints and start afresh (checkpoints of other settings are refused otherwise)",
    )
    args = parser.parse_args(argv)
    _check_args(parser, args)
    command = "python -m train.rl " + " ".join(argv if argv is not None else sys.argv[1:])
    try:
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
            env=args.env,
            overwrite=args.overwrite,
            restart=args.restart,
        )
    except RerunRefused as exc:  # raised before anything is written
        parser.error(str(exc))
    print(json.dumps({k: v for k, v in summary.items() if k != "obs_norm"}, indent=2, default=str))
    return summary


if __name__ == "__main__":
    main()
