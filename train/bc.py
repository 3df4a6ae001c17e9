"""Behaviour cloning of the G&CNet on expert state-control pairs (paper, section II.C).

Defaults are the paper's: MSE loss, Adam, minibatch 256, learning rate 1e-3.
Optional: an L1 loss (the reported metric itself), a learning-rate schedule,
early stopping on the validation split, a warm start from a saved G&CNet
(``--init``). The report gives the MAE of u1 and u2 on the train, validation
and test splits, as in the paper's table (eps = 0.2: 0.0105 / 0.0107 train,
0.0108 / 0.0109 test).

The pairs are every node of every trajectory except the last: at the final
node the drone is at rest on the target with no time left, so the optimal
control there is not defined by the state (the solver returns whatever the
last interval ended with). Near hover, ``--hold-labels`` replaces the expert's
labels by a blend with a delay-robust regulator (:mod:`train.hold_labels`), so
that the network can stay at the target for the hold window.

A checkpoint is written after every epoch (``OUT.checkpoint.pt``); rerunning
the same command after a crash or kill resumes from it. The checkpoint records
a hash of the data (the datasets' manifests, the DAgger labels files, the
``--init`` weights): a rerun on other data is refused (``--restart`` starts
afresh instead). Refused unless a flag says otherwise: an incomplete dataset
(``--allow-incomplete``, which records the true counts), an existing model at
``--out`` (``--overwrite``), and an ``--init`` network made for another eps
than the data's (``--allow-mixed-eps``). Refused outright: data that end at a velocity (a
final-velocity or course dataset, as its manifest says) without ``--goal``, since a network
that cannot see the goal would learn to stop where those trajectories fly through.

    python -m train.bc --data data/eps0.2 --out policies/models/gcnet_eps0.2 --epochs 30 --seed 0
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

from policies.gcnet import ACTIVATION_NAMES, GOAL_NAMES, GCNet, GCNetConfig, input_names, model_files, save_gcnet
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES
from train.hold_labels import HoldLabels, HoverRegulator, hold_pairs, relabel

__all__ = [
    "BCConfig",
    "train_gcnet_bc",
    "action_errors",
    "mae_by_split",
    "load_splits",
    "training_metadata",
    "dagger_pairs",
    "bc_settings",
    "data_key",
    "CheckpointMismatch",
    "check_eps",
]


class CheckpointMismatch(ValueError):
    """A checkpoint exists but was written by a run with other settings or on other data."""


@dataclass(frozen=True)
class BCConfig:
    """Training hyper-parameters (the paper's defaults)."""

    epochs: int = 30
    batch_size: int = 256
    lr: float = 1e-3
    loss: str = "mse"
    """"mse" (the paper) or "l1" (the mean absolute error the paper reports)."""
    schedule: str = "none"
    """"none", "cosine" (to lr/100 over the epochs) or "plateau" (halve after 2 flat epochs)."""
    patience: int = 0
    """Stop after this many epochs without validation improvement (0: never); the best epoch is kept."""
    seed: int = 0
    device: str = "cpu"
    """"cpu", "cuda" or "auto"."""
    hidden: tuple[int, ...] = (100, 100, 100)
    activation: str = "softplus"
    asinh_scales: tuple[float, ...] = ()
    """Per-state scales of the optional asinh input features (see GCNetConfig); empty: the paper's inputs."""
    precision: str = "fp32"
    """"fp32", or "bf16": the training forward and backward passes under ``torch.autocast`` in
    bfloat16 (weights, Adam and every reported error stay float32). Faster where the CPU has
    AMX/AVX-512 bf16 units; see BENCHMARKS.md "Training speed" for what it does to the MAE."""
    flush_denormal: bool = False
    """Treat denormal floats as zero on the CPU (``torch.set_flush_denormal``). A trained
    network's saturated softplus units produce denormals, which x86 cores compute tens of
    times slower, so fine-tunes run several times faster with it (BENCHMARKS.md "Training
    speed"). Off by default so that the shipped networks' commands reproduce as they ran.
    Worker threads inherit the mode when torch starts its thread pool, so the commands set it
    first thing; a caller of :func:`train_gcnet_bc` that ran parallel torch work before should too."""
    goal: bool = False
    """Also feed the velocity to arrive with (``vx_f, vz_f``, :data:`policies.gcnet.GOAL_NAMES`): the
    goal-conditioned G&CNet for consecutive manoeuvres. Rows of a dataset that stops at rest have goal 0."""
    threads: int = 1
    """CPU threads for torch; the paper's small MLP at minibatch 256 trains fastest on one
    (thread synchronisation costs more than it saves); raise it for wide nets or big batches."""

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0 or self.threads < 1:
            raise ValueError("BCConfig: epochs, batch_size and threads must be >= 1 and lr > 0")
        if self.loss not in ("mse", "l1"):
            raise ValueError(f"BCConfig.loss must be mse or l1, got {self.loss!r}")
        if self.schedule not in ("none", "cosine", "plateau"):
            raise ValueError(f"BCConfig.schedule must be none, cosine or plateau, got {self.schedule!r}")
        if self.device not in ("cpu", "cuda", "auto"):
            raise ValueError(f"BCConfig.device must be cpu, cuda or auto, got {self.device!r}")
        if self.precision not in ("fp32", "bf16"):
            raise ValueError(f"BCConfig.precision must be fp32 or bf16, got {self.precision!r}")


def bc_settings(stored: Mapping) -> dict:
    """``asdict`` of the BCConfig a run recorded in ``stored``: a field added after the run
    was written takes its default, so the run still resumes (checkpoints, DAgger settings)."""
    return {**asdict(BCConfig()), **stored}


def _device(name: str) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("BCConfig.device='cuda' but torch sees no CUDA device")
    return torch.device(name)


def _arrays(frame: pd.DataFrame, names: Sequence[str] = STATE_NAMES) -> tuple[np.ndarray, np.ndarray]:
    missing = [c for c in (*names, *CONTROL_NAMES) if c not in frame.columns]
    if missing:
        raise ValueError(f"dataset is missing columns {missing}")
    x = np.array(frame[list(names)].to_numpy(np.float64))  # a writable copy for torch
    u = np.array(frame[list(CONTROL_NAMES)].to_numpy(np.float32))
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        raise ValueError("dataset holds non-finite states or controls")
    return x, u


@torch.no_grad()
def _predict(model: GCNet, x: np.ndarray, device: torch.device, chunk: int = 65536) -> np.ndarray:
    out = [model(torch.from_numpy(x[i : i + chunk]).to(device)).cpu().numpy() for i in range(0, len(x), chunk)]
    return np.concatenate(out) if out else np.zeros((0, 2), np.float32)


def action_errors(model: GCNet, frame: pd.DataFrame, device: str = "cpu") -> np.ndarray:
    """``|u_net - u_expert|`` at every node of ``frame``, ``(n, 2)`` (u1, u2), in the frame's row order."""
    dev = _device(device)
    x, u = _arrays(frame, input_names(model.config))
    return np.abs(_predict(model.to(dev).eval(), x, dev) - u)


def mae_by_split(model: GCNet, splits: Mapping[str, pd.DataFrame], device: str = "cpu") -> pd.DataFrame:
    """MAE of u1 and u2 on each split, a row per split."""
    rows = []
    for name, frame in splits.items():
        err = action_errors(model, frame, device)
        mae = err.mean(axis=0) if len(err) else [math.nan] * 2  # an empty split (a tiny dataset): NaN
        rows.append({"split": name, "pairs": len(err), "mae_u1": float(mae[0]), "mae_u2": float(mae[1])})
    return pd.DataFrame(rows)


def train_gcnet_bc(
    splits: Mapping[str, pd.DataFrame],
    config: BCConfig = BCConfig(),
    metadata: dict | None = None,
    progress: bool = True,
    init: GCNet | None = None,
    checkpoint: str | Path | None = None,
    on_epoch: Callable[[dict], None] | None = None,
    report_splits: Mapping[str, pd.DataFrame] | None = None,
    data: str | None = None,
) -> tuple[GCNet, pd.DataFrame, pd.DataFrame]:
    """Train a G&CNet on ``splits["train"]``, validating on ``splits["val"]``.

    ``init``: start from this network (its architecture and input normalisation
    are kept) instead of a fresh one. ``checkpoint``: a file written after every
    epoch; if it exists when training starts, training resumes from it.
    ``on_epoch``: called with each epoch's history row, after the checkpoint.
    ``report_splits``: the splits the final MAE table covers (default: ``splits``).
    ``data``: a key of the training data (:func:`data_key`), recorded in the checkpoint;
    a checkpoint with another key is refused (``CheckpointMismatch``), as one with other settings.

    Returns the model (best validation epoch), the per-epoch history and the
    MAE table over every split given.
    """
    if "train" not in splits or "val" not in splits:
        raise ValueError("train_gcnet_bc needs 'train' and 'val' splits")
    torch.manual_seed(config.seed)
    if config.flush_denormal:
        torch.set_flush_denormal(True)
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    device = _device(config.device)
    names = (
        input_names(init.config)
        if init is not None
        else (*STATE_NAMES, *GOAL_NAMES)
        if config.goal
        else tuple(STATE_NAMES)
    )
    if init is not None and config.goal != (len(names) > len(STATE_NAMES)):
        raise ValueError(f"BCConfig.goal is {config.goal} but the network to fine-tune reads {list(names)}")
    x_train, u_train = _arrays(splits["train"], names)
    x_val, u_val = _arrays(splits["val"], names)
    if len(x_train) == 0:
        raise ValueError("the training split is empty")
    if init is None:
        model = GCNet(
            GCNetConfig(
                hidden=config.hidden,
                activation=config.activation,
                inputs=len(names),
                asinh_scales=config.asinh_scales,
                metadata=dict(metadata or {}),
            )
        )
        model.set_normalisation(x_train)
    else:
        model = init
        metadata = dict(metadata or {})
        if "bc" in metadata:  # a fine-tune trains the given network's architecture, not the config's defaults
            metadata["bc"] = {
                **metadata["bc"],
                "hidden": list(init.config.hidden),
                "activation": init.config.activation,
                "asinh_scales": list(init.config.asinh_scales),
            }
        model.config = dataclasses.replace(model.config, metadata=metadata)
    model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    sched: torch.optim.lr_scheduler.LRScheduler | torch.optim.lr_scheduler.ReduceLROnPlateau | None
    if config.schedule == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, config.epochs, eta_min=config.lr / 100)
    elif config.schedule == "plateau":
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=2)
    else:
        sched = None
    # Normalise once: the minibatch loop then runs the MLP alone, in float32.
    with torch.no_grad():
        zt = model.normalise(torch.from_numpy(x_train).to(device)).float()
    ut = torch.from_numpy(u_train).to(device)

    def mse(x: np.ndarray, u: np.ndarray) -> float:
        return float(np.mean((_predict(model, x, device) - u) ** 2)) if len(u) else math.nan

    def objective(pred: np.ndarray, u: np.ndarray) -> float:
        err = pred - u
        return float(np.mean(err**2) if config.loss == "mse" else np.mean(np.abs(err))) if len(u) else math.nan

    model.eval()
    checkpoint = None if checkpoint is None else Path(checkpoint)
    if checkpoint is not None:
        checkpoint.parent.mkdir(parents=True, exist_ok=True)
    if checkpoint is not None and checkpoint.is_file():
        ck = torch.load(checkpoint, map_location=device, weights_only=False)
        if bc_settings(ck["config"]) != asdict(config):
            raise CheckpointMismatch(
                f"{checkpoint} was written by a run with other settings {ck['config']}; delete it to start afresh"
            )
        if ck.get("data") != data:
            raise CheckpointMismatch(
                f"{checkpoint} was trained on other data (data key {ck.get('data')}, this run's"
                f" {data}); rerun with the data it was made with, or delete it to start afresh"
            )
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        if sched is not None:
            sched.load_state_dict(ck["sched"])
        rng.bit_generator.state = ck["rng"]
        torch.set_rng_state(ck["torch_rng"])
        history, best, best_state, stale, first = ck["history"], ck["best"], ck["best_state"], ck["stale"], ck["epoch"]
    else:
        # Epoch 0: the starting network, the baseline the loss curve starts from.
        history = [
            {
                "epoch": 0,
                "train_loss": objective(_predict(model, x_train, device), u_train),
                "val_mse": mse(x_val, u_val),
                "val_loss": objective(_predict(model, x_val, device), u_val),
                "lr": config.lr,
            }
        ]
        best, best_state, stale, first = math.inf, None, 0, 0
    steps_per_epoch = math.ceil(len(zt) / config.batch_size)
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=config.precision == "bf16")
    bar = tqdm(
        range(first, config.epochs),
        desc="behaviour cloning",
        unit="epoch",
        disable=not progress,
        initial=first,
        total=config.epochs,
    )
    for epoch in bar:
        if config.patience and stale >= config.patience:
            break
        model.train()
        start = time.perf_counter()
        perm = torch.from_numpy(rng.permutation(len(zt))).to(device)
        total = 0.0
        for k in range(steps_per_epoch):
            idx = perm[k * config.batch_size : (k + 1) * config.batch_size]
            with autocast:
                logits = model.mlp(zt[idx])
            err = torch.sigmoid(logits.float()) - ut[idx]
            loss = torch.mean(err**2) if config.loss == "mse" else torch.mean(torch.abs(err))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        model.eval()
        val_pred = _predict(model, x_val, device)
        val_mse = float(np.mean((val_pred - u_val) ** 2)) if len(u_val) else math.nan
        val_mae = np.abs(val_pred - u_val).mean(axis=0) if len(u_val) else np.array([math.nan] * 2)
        history.append(
            {
                "epoch": epoch + 1,
                "train_loss": total / len(zt),
                "val_mse": val_mse,
                "val_loss": objective(val_pred, u_val),
                "val_mae_u1": float(val_mae[0]),
                "val_mae_u2": float(val_mae[1]),
                "lr": opt.param_groups[0]["lr"],
                "seconds": time.perf_counter() - start,
            }
        )
        bar.set_postfix(train_loss=f"{total / len(zt):.2e}", val_mae=f"{val_mae.mean():.4f}")
        val_loss = history[-1]["val_loss"]
        if val_loss < best:
            best, stale = val_loss, 0
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            stale += 1
        if isinstance(sched, torch.optim.lr_scheduler.ReduceLROnPlateau):  # schedule "plateau"
            sched.step(val_loss)
        elif sched is not None:
            sched.step()
        if checkpoint is not None:
            tmp = checkpoint.with_name(checkpoint.name + ".tmp")
            torch.save(
                {
                    "config": asdict(config),
                    "model": model.state_dict(),
                    "opt": opt.state_dict(),
                    "sched": None if sched is None else sched.state_dict(),
                    "rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(),
                    "history": history,
                    "best": best,
                    "best_state": best_state,
                    "stale": stale,
                    "epoch": epoch + 1,
                    "data": data,
                },
                tmp,
            )
            tmp.replace(checkpoint)
        if on_epoch is not None:
            on_epoch(history[-1])
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    report = mae_by_split(model, splits if report_splits is None else report_splits, config.device)
    return model.cpu(), pd.DataFrame(history), report


def _relabel_rest(frame: pd.DataFrame, hold: HoldLabels, regulator: HoverRegulator) -> pd.DataFrame:
    """:func:`relabel` of the rows whose goal is rest (all rows of a frame without goal columns)."""
    if not set(GOAL_NAMES) <= set(frame.columns):
        return relabel(frame, hold, regulator)
    rest = (frame[list(GOAL_NAMES)] == 0.0).all(axis=1).to_numpy()
    out = frame.copy()
    out.loc[rest] = relabel(frame.loc[rest].reset_index(drop=True), hold, regulator).set_axis(frame.index[rest])
    return out


def load_splits(
    path: str | Path, seed: int = 0, final_node: bool = False, allow_incomplete: bool = False
) -> tuple[dict[str, pd.DataFrame], dict]:
    """The expert dataset at ``path`` as the paper's 80/10/10 split by trajectory, and its manifest.

    ``final_node=False`` leaves out each trajectory's last node, where the control
    is not a function of the state (see the module docstring). An incomplete dataset
    (a stopped run, missing shards, counts that disagree with the manifest) is a
    ``ValueError`` unless ``allow_incomplete``; the manifest returned then holds the
    counts of what is on disk, and its problems under ``"incomplete"``.
    """
    from expert.course_data import is_course_data, load_course_splits
    from expert.dataset import dataset_status, load_dataset, split_ids

    path = Path(path)
    if is_course_data(path):  # phases of multi-phase optima, split by course
        return load_course_splits(path, seed=seed)
    if not (path / "manifest.json").is_file():
        raise FileNotFoundError(
            f"no expert dataset at {path} (expected {path / 'manifest.json'}); make one with python -m expert.dataset"
        )
    manifest, counts, problems = dataset_status(path)
    if problems and not allow_incomplete:
        raise ValueError(f"the expert dataset at {path} is incomplete: {'; '.join(problems)}")
    manifest = {**manifest, "counts": counts, **({"incomplete": problems} if problems else {})}
    frame = load_dataset(path)
    if frame.empty:
        raise ValueError(f"the expert dataset at {path} holds no solved trajectory")
    if not final_node:
        frame = frame[frame["node"] < frame.groupby("traj_id")["node"].transform("max")]
    ids = split_ids(frame["traj_id"].unique(), seed=seed)
    splits = {name: frame[frame["traj_id"].isin(part)].reset_index(drop=True) for name, part in ids.items()}
    return splits, manifest


def data_key(manifests: list[dict], files: Sequence[Path] = (), options: Mapping | None = None) -> str:
    """A sha256 of what a run trains on: each dataset's content key and counts, the bytes of ``files``
    (DAgger labels, the ``--init`` weights) and the data ``options``; paths do not count, so a moved
    dataset still resumes."""
    from policies.model_files import sha256_file

    content = {
        "datasets": [{"content_key": m.get("content_key"), "counts": m.get("counts")} for m in manifests],
        "files": [sha256_file(f) for f in files],
        "options": dict(options or {}),
    }
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


def check_eps(init_eps: float | None, data_eps: float | None, allow_mixed: bool, what: str) -> bool:
    """Whether a network made for ``init_eps`` is trained on ``data_eps`` data: ``ValueError`` unless allowed."""
    if init_eps is None or data_eps is None or math.isclose(init_eps, data_eps):
        return False
    if allow_mixed:
        return True
    raise ValueError(
        f"{what} was trained for eps = {init_eps:g} but the data were solved with eps = {data_eps:g}; "
        "pass --allow-mixed-eps to fine-tune across eps"
    )


def dagger_pairs(labels: pd.DataFrame, rounds: int | None = None) -> pd.DataFrame:
    """State-control pairs from the expert's answers in a ``train.gcnet_dagger`` labels table.

    Only solved states count (a failed solve is recorded there, never trained on);
    ``rounds``: keep those asked in rounds 1..rounds (None: all).
    """
    missing = [c for c in (*STATE_NAMES, "round", "solved", "fresh_u1", "fresh_u2") if c not in labels.columns]
    if missing:
        raise ValueError(f"not a train.gcnet_dagger labels table: it lacks the columns {missing}")
    keep = labels["solved"].astype(bool)
    if rounds is not None:
        keep &= labels["round"] <= rounds
    ok = labels[keep]
    return pd.DataFrame(
        {
            **{n: ok[n].to_numpy(np.float64) for n in STATE_NAMES},
            "u1": ok["fresh_u1"].to_numpy(np.float32),
            "u2": ok["fresh_u2"].to_numpy(np.float32),
        }
    )


def training_metadata(
    data: list[Path], manifests: list[dict], command: str, config: BCConfig, init: tuple[Path, dict] | None = None
) -> dict:
    """What a trained network records about its making: the datasets, the command, the settings and,
    for a fine-tune, the network it started from (``init``: its path and metadata) with that one's own history.

    ``benchmarks/report_models.py`` reads it to trace a shipped network back to its data.
    """
    meta: dict[str, Any] = {
        "eps": manifests[0].get("eps"),
        "dataset": str(data[0]),
        "trajectories": manifests[0].get("counts"),
        "dataset_seed": manifests[0].get("seed"),
        "extra_datasets": [
            {
                "dataset": str(d),
                "trajectories": m.get("counts"),
                "dataset_seed": m.get("seed"),
                "box": m.get("spec", {}).get("box"),
            }
            for d, m in zip(data[1:], manifests[1:])
        ],
        "command": command,
        "bc": {**asdict(config), "hidden": list(config.hidden)},
    }
    if init is not None:
        path, start = init
        meta["init"] = {
            "path": str(path),
            "command": start.get("command"),
            "init": start.get("init"),
            "extra_datasets": start.get("extra_datasets", []),
        }
        if start.get("dagger"):  # which round of its DAgger run it was (the run's OUT is its last round)
            meta["init"]["dagger"] = {"round": start["dagger"].get("round")}
    incomplete = {str(d): m["incomplete"] for d, m in zip(data, manifests) if m.get("incomplete")}
    if incomplete:  # trained with --allow-incomplete: "trajectories" are the counts on disk
        meta["incomplete_datasets"] = incomplete
    meta["final_node"] = False
    meta["provenance"] = provenance(manifests)
    return meta


def provenance(manifests: list[dict]) -> dict:
    """The git commit (and whether the tree had changes), package versions, UTC date and each dataset
    manifest's content key: enough to say what made a network."""
    import datetime as dt
    import importlib.metadata as md
    import subprocess

    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str | None:
        try:
            return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    versions: dict[str, str | None] = {}
    for name in ("quad2d", "numpy", "torch", "casadi", "gymnasium", "stable-baselines3", "pandas"):
        try:
            versions[name] = md.version(name)
        except md.PackageNotFoundError:
            versions[name] = None
    status = git("status", "--porcelain", "--untracked-files=no")
    return {
        "git_commit": git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
        "versions": versions,
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "manifest_keys": [m.get("content_key") for m in manifests],
    }


def check_common_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The options ``train.bc`` and ``train.gcnet_dagger`` share, checked before any work (``parser.error``)."""
    checks = [
        ("--epochs", args.epochs, args.epochs >= 1, ">= 1"),
        ("--batch-size", args.batch_size, args.batch_size >= 1, ">= 1"),
        ("--lr", args.lr, math.isfinite(args.lr) and args.lr > 0, "a positive number"),
        ("--threads", args.threads, args.threads >= 1, ">= 1"),
    ]
    for name, value, ok, need in checks:
        if not ok:
            parser.error(f"{name} must be {need}, got {value}")
    for folder in args.data:
        if not (folder / "manifest.json").is_file():
            parser.error(f"--data: no expert dataset at {folder} (expected {folder / 'manifest.json'})")
    _check_data_kind(parser, args)
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error(
            "--device cuda: torch sees no CUDA device here; pass --device cpu (or auto: CUDA where there is one)"
        )
    for labels_path in args.dagger_labels or ():
        if not labels_path.is_file():
            parser.error(f"--dagger-labels: no labels file at {labels_path}")
    if args.dagger_rounds is not None and args.dagger_rounds < 1:
        parser.error(f"--dagger-rounds must be >= 1, got {args.dagger_rounds}")


def _goal_data(folder: Path) -> str | None:
    """What makes the dataset at ``folder`` end at a velocity other than rest (its manifest says), or None."""
    from expert.course_data import FORMAT as COURSE_FORMAT

    manifest = json.loads((folder / "manifest.json").read_text())
    if manifest.get("format") == COURSE_FORMAT:
        return "a course dataset (python -m expert.course_data): its phases end at the gates' pass velocities"
    final_speed = (manifest.get("spec") or {}).get("final_speed")
    if final_speed is not None:
        return f"a final-velocity dataset (python -m expert.dataset --final-speed {' '.join(map(str, final_speed))})"
    return None


def _check_data_kind(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse data that end at a velocity for a network without the goal inputs: a 6-input network
    cannot see the velocity to arrive with, so it would learn an average of flying through and stopping."""
    if getattr(args, "goal", False):
        return
    fix = "pass --goal" if hasattr(args, "goal") else "this command trains stop networks only"
    for folder in args.data:
        try:
            kind = _goal_data(folder)
        except (ValueError, OSError) as exc:  # json.JSONDecodeError is a ValueError
            parser.error(f"--data: the manifest of {folder} is unreadable: {exc}")
        if kind is not None:
            parser.error(
                f"--data {folder} is {kind}; a network without the goal inputs cannot see the velocity to arrive with: {fix}"
            )


def _check_out(parser: argparse.ArgumentParser, out: Path, overwrite: bool) -> None:
    """``--out`` is a model path prefix whose folder can exist and that holds no model (unless ``overwrite``)."""
    if out.is_dir():
        parser.error(f"--out {out} is a directory; give a model path prefix such as {out / 'gcnet'}")
    # The first ancestor on disk must be a folder, else the checkpoint's mkdir fails after the data are loaded.
    on_disk = next(p for p in out.parents if p.exists())
    if not on_disk.is_dir():
        parser.error(f"--out {out}: {on_disk} is a file, not a folder the model can be written in")
    weights_out, meta_out = model_files(out)
    if (weights_out.exists() or meta_out.exists()) and not overwrite:
        parser.error(f"--out: a model exists at {weights_out}; pass --overwrite to replace it")


def _check_init(parser: argparse.ArgumentParser, args: argparse.Namespace, init: GCNet) -> None:
    """The ``--init`` network fits ``--goal`` and ``--hidden`` (checked before the data are loaded)."""
    if len(input_names(init.config)) > len(STATE_NAMES) and not args.goal:
        parser.error(f"--init {args.init} reads the goal inputs {list(GOAL_NAMES)}; pass --goal to fine-tune it")
    old = init.config.hidden
    if args.hidden and (len(args.hidden) != len(old) or any(h < o for h, o in zip(args.hidden, old))):
        parser.error(
            f"--hidden {args.hidden}: with --init, the widths must keep the depth of {list(old)} and be no narrower"
        )


def load_init(parser: argparse.ArgumentParser, path: Path) -> GCNet:
    """The ``--init`` network, or ``parser.error`` naming the option and what is wrong with the files."""
    from policies.gcnet import load_gcnet

    try:
        return load_gcnet(path)
    except (FileNotFoundError, ValueError) as exc:
        parser.error(f"--init: {exc}")


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--data",
        type=Path,
        nargs="+",
        required=True,
        help="dataset folder(s) written by python -m expert.dataset; with several, training uses"
        " them all (each split by trajectory) and the MAE table reports the first one's"
        " splits plus each other's test split",
    )
    parser.add_argument(
        "--out", type=Path, required=True, help="model path prefix (.safetensors and .json are written)"
    )
    parser.add_argument(
        "--data-weight",
        type=int,
        nargs="+",
        default=None,
        metavar="W",
        help="one integer >= 1 per --data folder: its training split is repeated W times (default 1 each);"
        " a small dataset of a harder task otherwise drowns in a large one",
    )
    parser.add_argument("--epochs", type=int, default=BCConfig.epochs)
    parser.add_argument("--batch-size", type=int, default=BCConfig.batch_size)
    parser.add_argument("--lr", type=float, default=BCConfig.lr)
    parser.add_argument("--loss", default=BCConfig.loss, choices=["mse", "l1"])
    parser.add_argument("--init", type=Path, default=None, help="start from this saved G&CNet (fine-tuning)")
    parser.add_argument("--schedule", default=BCConfig.schedule, choices=["none", "cosine", "plateau"])
    parser.add_argument("--patience", type=int, default=BCConfig.patience)
    parser.add_argument("--seed", type=int, default=BCConfig.seed)
    parser.add_argument("--device", default=BCConfig.device, choices=["cpu", "cuda", "auto"])
    parser.add_argument(
        "--hidden",
        type=int,
        nargs="+",
        default=None,
        help=f"hidden layer widths (default {' '.join(map(str, BCConfig.hidden))}); with --init,"
        " wider layers than the loaded network's widen it, computing the same function",
    )
    parser.add_argument("--activation", default=BCConfig.activation, choices=ACTIVATION_NAMES)
    parser.add_argument(
        "--asinh-scales",
        type=float,
        nargs=len(STATE_NAMES),
        default=None,
        metavar="C",
        help="also feed asinh(s / C) for each state variable (x z vx vz theta q), a scale each; "
        "with --init, the loaded network gets these features with zero weights",
    )
    parser.add_argument("--threads", type=int, default=BCConfig.threads, help="torch CPU threads")
    parser.add_argument(
        "--precision",
        default=BCConfig.precision,
        choices=["fp32", "bf16"],
        help="bf16: train under torch.autocast in bfloat16 (weights stay float32)",
    )
    parser.add_argument(
        "--flush-denormal",
        action="store_true",
        help="treat denormal floats as zero: several times faster fine-tunes of trained networks",
    )
    parser.add_argument(
        "--dagger-labels",
        type=Path,
        nargs="+",
        default=None,
        metavar="LABELS",
        help="also train on the expert's answers in one or more python -m train.gcnet_dagger"
        " runs' OUT.labels.parquet (solved states only)",
    )
    parser.add_argument(
        "--dagger-rounds",
        type=int,
        default=None,
        help="with --dagger-labels: only the states asked in rounds 1..N of each file (default: all)",
    )
    parser.add_argument(
        "--label-weight",
        type=int,
        default=1,
        help="with --dagger-labels: each label is repeated this many times in the training split",
    )
    parser.add_argument(
        "--allow-incomplete",
        action="store_true",
        help="train on a dataset whose run was stopped or lost shards (the metadata records the counts on disk)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace a finished model at --out")
    parser.add_argument(
        "--restart",
        action="store_true",
        help="delete OUT.checkpoint.pt and start afresh (a checkpoint of other settings or data is refused otherwise)",
    )
    parser.add_argument(
        "--allow-mixed-eps",
        action="store_true",
        help="with --init: fine-tune a network made for another eps than the data's",
    )
    parser.add_argument(
        "--goal",
        action="store_true",
        help="the goal-conditioned G&CNet: also feed the velocity to arrive with (vx_f, vz_f); a"
        " dataset that stops at rest gives goal 0; with --init, a state-only network gets the"
        " goal inputs with zero weights",
    )
    parser.add_argument(
        "--hold-labels",
        action="store_true",
        help="near hover, blend the labels into a delay-robust LQR regulator (train/hold_labels.py)",
    )
    parser.add_argument(
        "--hold-synthetic",
        type=int,
        default=0,
        metavar="N",
        help="with --hold-labels: N regulator-labelled states drawn in the hold region",
    )
    parser.add_argument(
        "--hold-r",
        type=float,
        default=HoldLabels.r,
        help="with --hold-labels: the regulator's control weight (default %(default)s)",
    )
    parser.add_argument(
        "--hold-q",
        type=float,
        nargs=6,
        default=HoldLabels.q,
        metavar="Q",
        help="with --hold-labels: the regulator's LQR state weights, x z vx vz theta q (default %(default)s)",
    )
    parser.add_argument(
        "--hold-scales",
        type=float,
        nargs=6,
        default=HoldLabels.scales,
        metavar="S",
        help="with --hold-labels: per-state scales of the hold radius, x z vx vz theta q (default %(default)s)",
    )
    parser.add_argument(
        "--hold-radii",
        type=float,
        nargs=2,
        default=(HoldLabels.inner, HoldLabels.outer),
        metavar=("INNER", "OUTER"),
        help="with --hold-labels: normalised radii where the regulator alone / the expert alone"
        " label (default %(default)s)",
    )
    args = parser.parse_args(argv)
    check_common_args(parser, args)
    if args.flush_denormal:  # before any parallel torch work, so that torch's worker threads inherit it
        torch.set_flush_denormal(True)
    for name, value, ok, need in (
        ("--patience", args.patience, args.patience >= 0, ">= 0"),
        ("--label-weight", args.label_weight, args.label_weight >= 1, ">= 1"),
    ):
        if not ok:
            parser.error(f"{name} must be {need}, got {value}")
    if args.data_weight is not None and (len(args.data_weight) != len(args.data) or min(args.data_weight) < 1):
        parser.error(
            f"--data-weight needs one integer >= 1 per --data folder ({len(args.data)}), got {args.data_weight}"
        )
    if args.hidden is not None and min(args.hidden) < 1:
        parser.error(f"--hidden widths must be >= 1, got {args.hidden}")
    if args.asinh_scales is not None and not all(math.isfinite(c) and c > 0 for c in args.asinh_scales):
        parser.error(f"--asinh-scales must be positive numbers, got {args.asinh_scales}")
    if args.goal and args.dagger_labels is not None:
        parser.error("--goal with --dagger-labels: the labels of train.gcnet_dagger have no goal velocity")
    if args.dagger_labels is None and (args.dagger_rounds is not None or args.label_weight != 1):
        parser.error("--dagger-rounds and --label-weight need --dagger-labels")
    _check_out(parser, args.out, args.overwrite)
    init = None if args.init is None else load_init(parser, args.init)
    if init is not None:
        _check_init(parser, args, init)
    hidden = tuple(args.hidden) if args.hidden else (init.config.hidden if init is not None else BCConfig.hidden)
    config = BCConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        loss=args.loss,
        schedule=args.schedule,
        patience=args.patience,
        seed=args.seed,
        device=args.device,
        hidden=hidden,
        activation=args.activation,
        threads=args.threads,
        precision=args.precision,
        flush_denormal=args.flush_denormal,
        goal=args.goal,
        asinh_scales=tuple(args.asinh_scales or ()),
    )
    try:
        loaded = [load_splits(path, allow_incomplete=args.allow_incomplete) for path in args.data]
    except ValueError as exc:
        parser.error(f"--data: {exc}; pass --allow-incomplete to train on what is there")
    if args.goal:  # a dataset that stops at rest: its goal is zero velocity
        for sp, _ in loaded:
            for name, frame in sp.items():
                sp[name] = frame.assign(**{g: frame[g] if g in frame else 0.0 for g in GOAL_NAMES})
    splits = loaded[0][0]
    eps = {m.get("eps") for _, m in loaded}
    if len(eps) > 1:
        parser.error(
            f"--data: the datasets {[str(p) for p in args.data]} were solved with different eps {sorted(eps, key=lambda e: (e is None, e))}"
        )
    init_eps, data_eps = None if init is None else init.config.metadata.get("eps"), loaded[0][1].get("eps")
    try:
        mixed = check_eps(init_eps, data_eps, args.allow_mixed_eps, f"--init {args.init}")
    except ValueError as exc:
        parser.error(str(exc))
    report_splits = dict(splits)
    if len(loaded) > 1:
        for path, (extra_splits, _) in zip(args.data[1:], loaded[1:]):
            report_splits[f"test:{path.name}"] = extra_splits["test"]
        weight = args.data_weight or [1] * len(loaded)
        splits = {
            name: pd.concat(
                [f for (sp, _), w in zip(loaded, weight) for f in [sp[name]] * (w if name == "train" else 1)],
                ignore_index=True,
            )
            for name in splits
        }
    elif args.data_weight and args.data_weight[0] > 1:
        splits["train"] = pd.concat([splits["train"]] * args.data_weight[0], ignore_index=True)
    hold = None
    if args.hold_labels:
        try:
            hold = HoldLabels(
                r=args.hold_r,
                synthetic=args.hold_synthetic,
                inner=args.hold_radii[0],
                outer=args.hold_radii[1],
                scales=tuple(args.hold_scales),
                q=tuple(args.hold_q),
            )
        except ValueError as exc:
            parser.error(f"--hold-q / --hold-r / --hold-scales / --hold-radii / --hold-synthetic: {exc}")
        regulator = HoverRegulator(hold)
        extra = [hold_pairs(hold, regulator, config.seed)] if hold.synthetic else []
        if args.goal:  # the regulator holds a target at rest: it labels goal-0 states only
            extra = [e.assign(**{g: 0.0 for g in GOAL_NAMES}) for e in extra]
        splits["train"] = pd.concat([_relabel_rest(splits["train"], hold, regulator), *extra], ignore_index=True)
        splits["val"] = _relabel_rest(splits["val"], hold, regulator)
    elif (
        args.hold_synthetic
        or args.hold_r != HoldLabels.r
        or tuple(args.hold_scales) != HoldLabels.scales
        or tuple(args.hold_q) != HoldLabels.q
        or tuple(args.hold_radii) != (HoldLabels.inner, HoldLabels.outer)
    ):
        parser.error("--hold-synthetic, --hold-q, --hold-r, --hold-scales and --hold-radii need --hold-labels")
    if args.dagger_labels is not None:
        per_file = [dagger_pairs(pd.read_parquet(path), args.dagger_rounds) for path in args.dagger_labels]
        labelled = pd.concat(per_file, ignore_index=True)
        splits["train"] = pd.concat([splits["train"], *[labelled] * args.label_weight], ignore_index=True)
    command = "python -m train.bc " + " ".join(argv if argv is not None else __import__("sys").argv[1:])
    if init is not None:
        from policies.gcnet import add_asinh_features, widen_gcnet

        meta0 = init.config.metadata
        if config.hidden != init.config.hidden:  # the same function, with room to fit more
            init = widen_gcnet(init, config.hidden, seed=config.seed)
        if args.asinh_scales is not None:  # the same function, with room to use the new features
            init = add_asinh_features(
                init, config.asinh_scales, splits["train"][list(STATE_NAMES)].to_numpy(np.float64)
            )
        if args.goal and init.config.inputs == len(STATE_NAMES):  # the same function, with the goal inputs
            from policies.gcnet import add_goal_inputs

            init = add_goal_inputs(init, splits["train"][list(GOAL_NAMES)].to_numpy(np.float64))
    metadata = training_metadata(
        args.data, [m for _, m in loaded], command, config, None if init is None else (args.init, meta0)
    )
    if args.dagger_labels is not None:
        # One file keeps the single "path" that networks trained before several files were allowed record.
        where = (
            {"path": str(args.dagger_labels[0])}
            if len(args.dagger_labels) == 1
            else {"paths": [str(p) for p in args.dagger_labels], "labels_per_file": [len(f) for f in per_file]}
        )
        metadata["dagger_labels"] = {
            **where,
            "rounds": args.dagger_rounds,
            "weight": args.label_weight,
            "labels": len(labelled),
        }
    if args.data_weight:
        metadata["data_weight"] = list(args.data_weight)
    if mixed:  # --allow-mixed-eps
        metadata["mixed_eps"] = {"init": init_eps, "data": data_eps}
    key = data_key(
        [m for _, m in loaded],
        [*(args.dagger_labels or ()), *([model_files(args.init)[0]] if init else [])],
        {
            "dagger_rounds": args.dagger_rounds,
            "label_weight": args.label_weight,
            **({"goal": True} if args.goal else {}),
            **({"data_weight": list(args.data_weight)} if args.data_weight else {}),
            **({"hold_labels": hold.as_dict()} if hold is not None else {}),
        },
    )
    metadata["data_sha256"] = key
    if hold is not None:  # the training and validation labels near hover; the test MAE is against the expert's
        metadata["hold_labels"] = {**hold.as_dict(), "K": regulator.K.tolist()}
    checkpoint = args.out.with_name(args.out.name + ".checkpoint.pt")
    if args.restart:
        checkpoint.unlink(missing_ok=True)
    try:
        model, history, report = train_gcnet_bc(
            splits, config, metadata, init=init, checkpoint=checkpoint, report_splits=report_splits, data=key
        )
    except CheckpointMismatch as exc:
        parser.error(f"{exc} (or pass --restart)")
    model.config.metadata["mae"] = report.to_dict(orient="records")
    weights, _ = save_gcnet(model, args.out)
    checkpoint.unlink(missing_ok=True)
    history.to_csv(args.out.with_name(args.out.name + ".history.csv"), index=False)
    report.to_csv(args.out.with_name(args.out.name + ".mae.csv"), index=False)
    print(report.to_string(index=False, float_format=lambda v: f"{v:.5f}"))
    print(json.dumps({"model": str(weights)}))
    return report


if __name__ == "__main__":
    main()
