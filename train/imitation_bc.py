"""imitation's behaviour cloning on a seeded subset of the expert dataset (the ``bc`` sub-command).

:func:`load_subset` draws the trajectories both sub-commands train on, and
:func:`_prepare` flattens them; :func:`train_imitation_bc` trains ``bc.BC`` for
``config.epochs`` passes (then ``config.final_batches`` annealed batches) and
exports the network with its metadata, per-epoch history and imitation's log.
"""

from __future__ import annotations

import datetime
import math
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import torch
from imitation.data import rollout, types
from imitation.util import logger as imit_logger

from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES

from .imitation_config import TrainConfig, _spaces
from .imitation_data import frame_to_trajectories, subset_ids
from .imitation_network import action_mae, anneal, export_policy, make_bc, make_policy

__all__ = ["load_subset", "train_imitation_bc"]


def load_subset(
    data: str | Path, config: TrainConfig
) -> tuple[list[types.Trajectory], list[types.Trajectory], dict, np.ndarray]:
    """(train trajectories, val trajectories, manifest, train ids) from the dataset folder ``data``.

    The train ids are ``config.trajectories`` drawn with ``config.seed`` from the
    training split of the paper's split (``split_ids`` seed 0, the one ``train.bc``
    uses), so ``bc`` and ``dagger`` with the same seed see the same trajectories.
    """
    from expert.dataset import load_dataset, load_manifest

    data = Path(data)
    if not (data / "manifest.json").is_file():
        raise FileNotFoundError(
            f"no expert dataset at {data} (expected {data / 'manifest.json'}); make one with python -m expert.dataset"
        )
    frame = load_dataset(data, columns=[*STATE_NAMES, *CONTROL_NAMES])
    if frame.empty:
        raise ValueError(f"the expert dataset at {data} holds no solved trajectory")
    train_ids = subset_ids(frame, config.trajectories, seed=config.seed, split="train")
    val = []
    if config.val_trajectories:
        val_pool = subset_ids(frame, None, split="val")
        val_ids = (
            subset_ids(frame, min(config.val_trajectories, len(val_pool)), seed=config.seed, split="val")
            if len(val_pool)
            else val_pool
        )
        val = frame_to_trajectories(frame[frame["traj_id"].isin(val_ids)]) if len(val_ids) else []
    train = frame_to_trajectories(frame[frame["traj_id"].isin(train_ids)])
    return train, val, load_manifest(data), train_ids


def _flat(trajectories: Sequence[types.Trajectory]) -> tuple[np.ndarray, np.ndarray]:
    if not trajectories:
        return np.zeros((0, 6), np.float32), np.zeros((0, 2), np.float32)
    t = rollout.flatten_trajectories(list(trajectories))
    return np.asarray(t.obs, dtype=np.float32), np.asarray(t.acts, dtype=np.float32)


def _versions() -> dict[str, str]:
    import imitation
    import stable_baselines3

    return {
        "imitation": imitation.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gym.__version__,
        "torch": torch.__version__,
    }


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _prepare(
    data: str | Path, out: str | Path, config: TrainConfig
) -> tuple[
    Path,
    list[types.Trajectory],
    list[types.Trajectory],
    dict,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
]:
    """What both sub-commands start from: torch threads set, the subset drawn and flattened."""
    torch.set_num_threads(config.threads)
    train, val, manifest, train_ids = load_subset(data, config)
    obs, acts = _flat(train)
    val_obs, val_acts = _flat(val)
    return Path(out), train, val, manifest, train_ids, obs, acts, val_obs, val_acts


def train_imitation_bc(
    data: str | Path,
    out: str | Path,
    config: TrainConfig = TrainConfig(),
    command: str | None = None,
    progress: bool = True,
    name: str | None = None,
) -> dict:
    """``bc`` sub-command: train imitation's BC on the dataset subset and export it; returns the metadata."""
    start = time.perf_counter()
    out, train, val, manifest, train_ids, obs, acts, val_obs, val_acts = _prepare(data, out, config)
    obs_space, act_space = _spaces()
    policy = make_policy(obs_space, act_space, obs, config)
    with tempfile.TemporaryDirectory(prefix="imitation-bc-") as log_dir:
        logger = imit_logger.configure(log_dir, ["csv"])
        trainer, meter = make_bc(policy, obs, acts, config, logger)
        history = [
            {
                "epoch": 0,
                "phase": "start",
                "loss": math.nan,
                **dict(zip(("val_mae_u1", "val_mae_u2"), action_mae(policy, val_obs, val_acts))),
                "seconds": 0.0,
            }
        ]
        epoch_start = [time.perf_counter()]

        def on_epoch_end(phase: str = "constant lr") -> None:
            mae = action_mae(trainer.policy, val_obs, val_acts)
            now = time.perf_counter()
            history.append(
                {
                    "epoch": len(history),
                    "phase": phase,
                    "loss": meter.take(),
                    "val_mae_u1": mae[0],
                    "val_mae_u2": mae[1],
                    "seconds": now - epoch_start[0],
                }
            )
            epoch_start[0] = now

        trainer.train(
            n_epochs=config.epochs,
            on_epoch_end=on_epoch_end,
            log_rollouts_venv=None,
            progress_bar=progress,
            log_interval=500,
        )
        if config.final_batches:
            anneal(trainer, config, progress)
            on_epoch_end(f"anneal ({config.final_batches} batches)")
        logger.dump()
        progress_csv = Path(log_dir) / "progress.csv"
        wall = time.perf_counter() - start
        final = history[-1]
        metadata = {
            "name": name or f"BC-imitation(eps={manifest.get('eps'):g})",
            "algorithm": "imitation.algorithms.bc.BC",
            "eps": manifest.get("eps"),
            "dataset": str(data),
            "dataset_seed": manifest.get("seed"),
            "trajectories": int(len(train_ids)),
            "samples": int(len(obs)),
            "val_trajectories": len(val),
            "val_mae_u1": final["val_mae_u1"],
            "val_mae_u2": final["val_mae_u2"],
            "epochs": config.epochs,
            "batches": config.epochs * (len(obs) // config.batch_size) + config.final_batches,
            "seed": config.seed,
            "train": {**asdict(config), "hidden": list(config.hidden)},
            "expert_queries": 0,
            "wall_s": round(wall, 1),
            "date": _now(),
            "versions": _versions(),
            "command": command or f"train_imitation_bc({str(data)!r}, {str(out)!r})",
        }
        export_policy(trainer.policy, out, metadata)
        pd.DataFrame(history).to_csv(out.with_name(out.name + ".history.csv"), index=False)
        if progress_csv.is_file():
            shutil.copyfile(progress_csv, out.with_name(out.name + ".progress.csv"))
    return metadata
