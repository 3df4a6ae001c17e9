"""Behaviour cloning and DAgger with the `imitation` library, on the expert dataset.

    python -m train.imitation_il bc --data data/eps0.2 --out policies/models/bc_imitation_eps0.2 \\
        --trajectories 5000 --epochs 20 --seed 0
    python -m train.imitation_il dagger --data data/eps0.2 --out policies/models/dagger_eps0.2 \\
        --trajectories 5000 --epochs 20 --rounds 8 --episodes 16 --label-every 5 --seed 0

Needs the imitation install (``scripts/setup_env.sh imitation``: imitation 1.0.1,
SB3 2.2.1, gymnasium 0.29).

Both sub-commands train the same network, an SB3 ``ActorCriticPolicy`` with the
G&CNet's architecture: the inputs standardised by the training states' mean and
standard deviation (fixed, part of the model, as in the G&CNet), policy MLP
``pi=[100, 100, 100]`` with Softplus, a linear mean-action layer and a
state-independent Gaussian log std (the value head, ``vf=[]``, is unused by BC).
imitation's ``bc.BC`` minimises the Gaussian's negative log-likelihood of the
expert's action (plus its small entropy bonus, ``ent_weight`` 1e-3); the
deterministic action is the mean, clipped to [0, 1].

``bc``: ``--trajectories`` trajectories drawn (seeded) from the training split of
the paper's 80/10/10 split, converted by :mod:`train.imitation_data`, ``--epochs``
passes of ``bc.BC``.

``dagger``: imitation's ``DAggerTrainer`` driven by the loop below. Round 0 holds
the same expert trajectories (with the same seed, the round-0 policy is the ``bc``
one); every later round flies ``--episodes`` episodes of ``Quad2DTarget-v0``
from the paper's box with the current policy (with probability ``beta`` per step,
imitation's beta schedule, the expert's label is flown instead), asks our CasADi
:class:`~expert.policy.ExpertPolicy` (``label``: independent optimal-control
solves, warm-started from the dataset's ``library.npz``) for the optimal control
at every ``--label-every``-th visited state, adds the labelled states to the
aggregate and trains ``--round-batches`` more BC batches on all of it. A label
the expert cannot give (NaN: no accepted solution) is recorded in
``OUT.failed_labels.csv`` and dropped, never trained on. ``--rollout-env`` flies
the learner in a perturbed environment (JSON of ``gym.make`` overrides, e.g.
``'{"delay": 0.036, "param_noise": {"mass": 0.05}}'``) that the expert does not
know about: DAgger then learns to recover from the states delay and model error
lead to. ``--delay-aware`` makes the expert answer for the state the learner's
command will act on (the visited state carried forward through the env's delay
line) instead of the visited one. ``--final-batches N`` ends either command with N more
batches (dagger: on the whole aggregate) at a learning rate annealed from ``--lr`` to 0.

Written next to ``--out`` (a path prefix): ``OUT.safetensors`` + ``OUT.json`` (the
exported network, loadable without imitation by
:class:`policies.imitation_policy.ImitationPolicy`; the JSON holds the command,
seeds, sample and query counts, wall time), ``OUT.history.csv`` (bc: per epoch)
or ``OUT.rounds.csv``, ``OUT.failed_labels.csv`` and ``OUT.labels.parquet`` (dagger: per
round; every expert label of a learner state, so a new finish needs no new queries), and
``OUT.progress.csv`` (imitation's own training log).

A DAgger run is checkpointed after every round (``OUT.checkpoint.pt``): a killed
run, started again with the same command, resumes at its next round and ends with
the model the uninterrupted run gives (tested). Different settings refuse the
checkpoint rather than mix two runs.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import math
import shlex
import shutil
import sys
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import gymnasium as gym
import numpy as np
import pandas as pd
import torch
from gymnasium import spaces
from imitation.algorithms import bc
from imitation.algorithms.dagger import DAggerTrainer, LinearBetaSchedule, NeedsDemosException
from imitation.data import rollout, types
from imitation.util import logger as imit_logger
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn
from tqdm.auto import tqdm

import quad2d_env  # noqa: F401  (registers Quad2DTarget-v0)
from policies.imitation_policy import save_mlp_policy
from quad2d_env.config import Quad2DConfig
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES

from .imitation_data import frame_to_trajectories, subset_ids

__all__ = [
    "TrainConfig", "DAggerConfig", "StandardizeExtractor", "ShuffledBatches", "LossMeter", "ExpertLabeler",
    "AggregatingDAggerTrainer", "RoundData", "make_policy", "make_bc", "export_policy", "action_mae",
    "load_subset", "collect_round", "train_imitation_bc", "train_dagger", "main",
]

ENV_ID = "Quad2DTarget-v0"

# imitation 1.0.1 logs float(loss) of a tensor that still requires grad at every logged batch;
# harmless, and repeated on every log line.
warnings.filterwarnings("ignore", message="Converting a tensor with requires_grad=True to a scalar",
                        category=UserWarning)


# ---------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainConfig:
    """What both sub-commands share: the data subset, the network and BC's hyper-parameters."""

    trajectories: int = 5000
    """Expert trajectories from the training split (80 state-control pairs each)."""
    val_trajectories: int = 500
    """Trajectories from the validation split for the reported action MAE (never trained on)."""
    epochs: int = 20
    """BC passes over the expert pairs (dagger: its round 0)."""
    batch_size: int = 256
    lr: float = 1e-3
    ent_weight: float = 1e-3
    """imitation's default entropy bonus."""
    l2_weight: float = 0.0
    hidden: tuple[int, ...] = (100, 100, 100)
    seed: int = 0
    threads: int = 1
    """torch CPU threads: a 100-wide MLP at minibatch 256 is fastest on one."""
    final_batches: int = 0
    """After the constant-``lr`` training (bc: its epochs; dagger: its last round), this many more
    batches on the same pairs with the learning rate annealed from ``lr`` to 0 (cosine). At a
    constant 1e-3 the closed-loop tail moves a lot from one stopping point to the next; annealing
    lets the weights settle. 0: off (the models shipped before it existed)."""

    def __post_init__(self) -> None:
        for name in ("trajectories", "epochs", "batch_size", "threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if int(self.final_batches) < 0:
            raise ValueError(f"TrainConfig.final_batches must be >= 0, got {self.final_batches!r}")
        if self.val_trajectories < 0 or not self.lr > 0 or self.ent_weight < 0 or self.l2_weight < 0:
            raise ValueError("TrainConfig: val_trajectories >= 0, lr > 0, ent_weight >= 0, l2_weight >= 0")
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"TrainConfig.hidden must be positive widths, got {self.hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))


@dataclass(frozen=True)
class DAggerConfig:
    """The DAgger loop's budget."""

    rounds: int = 4
    """Rounds after round 0 (the expert dataset)."""
    episodes: int = 16
    """Episodes flown (in parallel) per round."""
    label_every: int = 5
    """Label every k-th visited state of an episode (k control periods apart, like the dataset's
    nodes rather than every 10 ms: neighbouring states carry nearly the same label)."""
    round_batches: int = 2000
    """BC batches on the whole aggregate after each round."""
    beta_rampdown: int = 1
    """imitation's LinearBetaSchedule(rampdown): beta = max(0, 1 - round / rampdown). 1: round 0 is the
    expert's (the dataset), every later round flies the learner alone."""
    max_episode_time: float | None = None
    """Cap on an episode's simulated time, s (default: the environment's 20 s)."""
    rollout_env: Mapping[str, Any] | Sequence[Mapping[str, Any]] = field(default_factory=dict)
    """``gym.make`` overrides for the learner's rollouts, e.g. ``{"delay": 0.036, "param_noise":
    {"mass": 0.05}}``: the learner then visits the states delay and model error push it into,
    and the expert (which knows neither) labels them with the nominal optimum. A list of such
    mappings: episode ``i`` of a round flies in ``rollout_env[i % len]`` (e.g. three delays)."""
    delay_aware: bool = False
    """Label the state the command will act on rather than the visited one: the visited state
    carried forward through the commands still in the rollout env's delay line, with nominal
    physics (:func:`quad2d_env.simulator.carry_forward`). The learner still sees the visited
    state, so it learns the expert's action for where it will be when its command lands. Without
    delay in a rollout env this is the plain label."""

    @property
    def rollout_envs(self) -> list[dict[str, Any]]:
        """The rollout overrides as a list (one mapping: every episode flies in it)."""
        envs = self.rollout_env
        return [dict(envs)] if isinstance(envs, Mapping) else [dict(e) for e in envs]

    def __post_init__(self) -> None:
        envs = self.rollout_env
        if not isinstance(envs, Mapping) and (isinstance(envs, (str, bytes)) or not isinstance(envs, Sequence)
                                             or not envs or not all(isinstance(e, Mapping) for e in envs)):
            raise ValueError("DAggerConfig.rollout_env must be a mapping of gym.make overrides or a non-empty "
                             f"list of them, got {envs!r}")
        for overrides in self.rollout_envs:
            if "observation_bias" in overrides:
                raise ValueError("DAggerConfig.rollout_env cannot bias observations: the expert labels the observation")
            env = _make_env(None, overrides)  # refuses unknown or invalid fields now, not after round 0
            lag = env.unwrapped.config.motor_time_constant
            env.close()
            if self.delay_aware and lag > 0:
                raise ValueError("DAggerConfig.delay_aware carries states forward without motor lag; rollout env "
                                 f"{overrides!r} has motor_time_constant={lag!r}")
        for name in ("rounds", "episodes", "label_every", "round_batches", "beta_rampdown"):
            v = getattr(self, name)
            if int(v) < (0 if name == "rounds" else 1):
                raise ValueError(f"DAggerConfig.{name} must be >= {0 if name == 'rounds' else 1}, got {v!r}")
        if self.max_episode_time is not None and not self.max_episode_time > 0:
            raise ValueError(f"DAggerConfig.max_episode_time must be > 0, got {self.max_episode_time!r}")


# ---------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------
class StandardizeExtractor(BaseFeaturesExtractor):
    """``(obs - mean) / scale`` with fixed statistics: the G&CNet's input normalisation.

    The raw observation spans +-10 m and +-5 m/s next to radians; unscaled, the Softplus
    MLP trains far more slowly. The statistics are buffers, so they are exported with the
    weights and never trained.
    """

    def __init__(self, observation_space: spaces.Box, mean: Sequence[float] = (0.0,) * 6,
                 scale: Sequence[float] = (1.0,) * 6) -> None:
        super().__init__(observation_space, features_dim=int(np.prod(observation_space.shape)))
        mean, scale = np.asarray(mean, dtype=np.float32), np.asarray(scale, dtype=np.float32)
        if mean.shape != (self.features_dim,) or scale.shape != (self.features_dim,) or not np.all(scale > 0):
            raise ValueError(f"mean and scale must be {self.features_dim} numbers, scale > 0")
        self.register_buffer("mean", torch.from_numpy(mean))
        self.register_buffer("scale", torch.from_numpy(scale))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return (observations.flatten(1) - self.mean) / self.scale


def make_policy(observation_space: spaces.Box, action_space: spaces.Box, states: np.ndarray,
                config: TrainConfig = TrainConfig()) -> ActorCriticPolicy:
    """The G&CNet-shaped ``ActorCriticPolicy``, its input normalisation from ``states`` (n, 6)."""
    states = np.asarray(states, dtype=np.float64)
    scale = states.std(axis=0)
    torch.manual_seed(config.seed)  # the initial weights
    return ActorCriticPolicy(
        observation_space, action_space,
        lr_schedule=lambda _: config.lr,  # unused: bc.BC builds its own optimiser
        net_arch=dict(pi=list(config.hidden), vf=[]),
        activation_fn=nn.Softplus,
        features_extractor_class=StandardizeExtractor,
        features_extractor_kwargs=dict(mean=states.mean(axis=0), scale=np.where(scale > 1e-12, scale, 1.0)),
    )


class ShuffledBatches:
    """Re-iterable minibatches ``{"obs", "acts"}`` of fixed size, a fresh seeded permutation per pass.

    imitation's ``bc.BC`` accepts any iterable of transition batches; this one
    indexes two tensors instead of collating ``Transitions`` sample by sample (the
    torch ``DataLoader`` path), which makes a BC step about 1.7x faster here. The
    last incomplete batch of a pass is dropped, as imitation's loader does.
    """

    def __init__(self, obs: np.ndarray, acts: np.ndarray, batch_size: int, seed: int = 0) -> None:
        if len(obs) != len(acts):
            raise ValueError(f"{len(obs)} observations but {len(acts)} actions")
        if len(obs) < batch_size:
            raise ValueError(f"{len(obs)} samples cannot fill one batch of {batch_size}")
        self.obs = torch.from_numpy(np.array(obs, dtype=np.float32))
        self.acts = torch.from_numpy(np.array(acts, dtype=np.float32))
        self.batch_size = int(batch_size)
        self.generator = torch.Generator().manual_seed(int(seed))

    def __len__(self) -> int:
        return len(self.obs) // self.batch_size

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        perm = torch.randperm(len(self.obs), generator=self.generator)
        for k in range(len(self)):
            idx = perm[k * self.batch_size:(k + 1) * self.batch_size]
            yield {"obs": self.obs[idx], "acts": self.acts[idx]}


class LossMeter:
    """Wraps ``bc.BC.loss_calculator`` to keep the mean training loss since the last :meth:`take`."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self._sum, self._n = 0.0, 0

    def __call__(self, policy: ActorCriticPolicy, obs: Any, acts: Any) -> Any:
        metrics = self.inner(policy, obs, acts)
        self._sum += float(metrics.loss.detach())
        self._n += 1
        return metrics

    def take(self) -> float:
        """Mean loss of the batches since the previous call (NaN if none), and reset."""
        mean = self._sum / self._n if self._n else math.nan
        self._sum, self._n = 0.0, 0
        return mean


def make_bc(policy: ActorCriticPolicy, obs: np.ndarray, acts: np.ndarray, config: TrainConfig,
            logger: imit_logger.HierarchicalLogger | None = None) -> tuple[bc.BC, LossMeter]:
    """imitation's ``bc.BC`` on (obs, acts) with ``policy``; returns it and its :class:`LossMeter`."""
    trainer = bc.BC(
        observation_space=policy.observation_space, action_space=policy.action_space,
        rng=np.random.default_rng(config.seed), policy=policy,
        demonstrations=ShuffledBatches(obs, acts, config.batch_size, config.seed),
        batch_size=config.batch_size, optimizer_kwargs={"lr": config.lr},
        ent_weight=config.ent_weight, l2_weight=config.l2_weight, device="cpu", custom_logger=logger,
    )
    meter = LossMeter(trainer.loss_calculator)
    trainer.loss_calculator = meter
    return trainer, meter


def anneal(trainer: bc.BC, config: TrainConfig, progress: bool = False) -> None:
    """``config.final_batches`` more batches of ``trainer`` on its current pairs, the learning rate
    falling from ``config.lr`` to 0 along a cosine; the optimiser is left at ``config.lr``."""
    n = int(config.final_batches)
    if n == 0:
        return
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(trainer.optimizer, T_max=n)
    trainer.train(n_batches=n, on_batch_end=schedule.step, log_rollouts_venv=None, progress_bar=progress,
                  log_interval=500)
    for g in trainer.optimizer.param_groups:
        g["lr"] = config.lr


_ACTIVATION_NAMES = {nn.Softplus: "softplus", nn.ReLU: "relu", nn.Tanh: "tanh"}


def export_policy(policy: ActorCriticPolicy, path: str | Path, metadata: Mapping[str, Any] | None = None
                  ) -> tuple[Path, Path]:
    """Write the deterministic mean-action network of ``policy`` as safetensors + JSON (no pickle).

    Exports the :class:`StandardizeExtractor` statistics, the linear layers of
    ``mlp_extractor.policy_net`` and ``action_net`` (and ``log_std``); raises
    ``ValueError`` for a policy of any other shape (another extractor, a squashed or
    non-Gaussian action distribution, mixed activations).
    """
    if not isinstance(policy.action_dist, DiagGaussianDistribution) or policy.squash_output:
        raise ValueError("export_policy handles an unsquashed diagonal-Gaussian ActorCriticPolicy")
    fe = policy.pi_features_extractor
    if not isinstance(fe, StandardizeExtractor):
        raise ValueError(f"export_policy needs the StandardizeExtractor, got {type(fe).__name__}")
    linears, activations = [], set()
    for module in policy.mlp_extractor.policy_net:
        if isinstance(module, nn.Linear):
            linears.append(module)
        elif type(module) in _ACTIVATION_NAMES:
            if isinstance(module, nn.Softplus) and (module.beta != 1 or module.threshold != 20):
                raise ValueError("only the default nn.Softplus (beta 1, threshold 20) is exported")
            activations.add(_ACTIVATION_NAMES[type(module)])
        else:
            raise ValueError(f"cannot export a {type(module).__name__} layer")
    if len(activations) > 1:
        raise ValueError(f"mixed activations {sorted(activations)}")
    linears.append(policy.action_net)
    layers = [(m.weight.detach().cpu().numpy(), m.bias.detach().cpu().numpy()) for m in linears]
    activation = activations.pop() if activations else "softplus"
    return save_mlp_policy(path, layers, fe.mean.cpu().numpy(), fe.scale.cpu().numpy(), activation,
                           metadata, log_std=policy.log_std.detach().cpu().numpy())


@torch.no_grad()
def action_mae(policy: ActorCriticPolicy, obs: np.ndarray, acts: np.ndarray) -> tuple[float, float]:
    """Mean absolute error of the deterministic (clipped) action against the expert's, per throttle."""
    if len(obs) == 0:
        return math.nan, math.nan
    pred = np.concatenate([policy.predict(obs[i:i + 65536], deterministic=True)[0]
                           for i in range(0, len(obs), 65536)])
    err = np.abs(pred - acts).mean(axis=0)
    return float(err[0]), float(err[1])


# ---------------------------------------------------------------------------
# Data
# ---------------------------------------------------------------------------
def load_subset(data: str | Path, config: TrainConfig) -> tuple[list[types.Trajectory], list[types.Trajectory],
                                                                  dict, np.ndarray]:
    """(train trajectories, val trajectories, manifest, train ids) from the dataset folder ``data``.

    The train ids are ``config.trajectories`` drawn with ``config.seed`` from the
    training split of the paper's split (``split_ids`` seed 0, the one ``train.bc``
    uses), so ``bc`` and ``dagger`` with the same seed see the same trajectories.
    """
    from expert.dataset import load_dataset, load_manifest

    data = Path(data)
    if not (data / "manifest.json").is_file():
        raise FileNotFoundError(f"no expert dataset at {data} (expected {data / 'manifest.json'}); "
                                "make one with python -m expert.dataset")
    frame = load_dataset(data, columns=[*STATE_NAMES, *CONTROL_NAMES])
    if frame.empty:
        raise ValueError(f"the expert dataset at {data} holds no solved trajectory")
    train_ids = subset_ids(frame, config.trajectories, seed=config.seed, split="train")
    val = []
    if config.val_trajectories:
        val_pool = subset_ids(frame, None, split="val")
        val_ids = subset_ids(frame, min(config.val_trajectories, len(val_pool)), seed=config.seed, split="val") \
            if len(val_pool) else val_pool
        val = frame_to_trajectories(frame[frame["traj_id"].isin(val_ids)]) if len(val_ids) else []
    train = frame_to_trajectories(frame[frame["traj_id"].isin(train_ids)])
    return train, val, load_manifest(data), train_ids


def _flat(trajectories: Sequence[types.Trajectory]) -> tuple[np.ndarray, np.ndarray]:
    if not trajectories:
        return np.zeros((0, 6), np.float32), np.zeros((0, 2), np.float32)
    t = rollout.flatten_trajectories(list(trajectories))
    return np.asarray(t.obs, dtype=np.float32), np.asarray(t.acts, dtype=np.float32)


def _make_env(max_episode_time: float | None = None, overrides: Mapping[str, Any] | None = None) -> gym.Env:
    kwargs = dict(overrides or {})
    if max_episode_time is not None:
        # gymnasium.make's own limit is the one in force (see quad2d_env.quad2d_target.make_registered).
        kwargs["max_episode_steps"] = max(1, int(math.ceil(max_episode_time / Quad2DConfig().dt - 1e-9)))
    return gym.make(ENV_ID, **kwargs)


def _spaces() -> tuple[spaces.Box, spaces.Box]:
    env = _make_env()
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def _command(sub: str, argv: Sequence[str] | None) -> str:
    args = list(argv) if argv is not None else sys.argv[1:]
    if args[:1] != [sub]:
        args = [sub, *args]
    return "python -m train.imitation_il " + shlex.join(args)


def _versions() -> dict[str, str]:
    import imitation
    import stable_baselines3

    return {"imitation": imitation.__version__, "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gym.__version__, "torch": torch.__version__}


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _prepare(data: str | Path, out: str | Path, config: TrainConfig) -> tuple:
    """What both sub-commands start from: torch threads set, the subset drawn and flattened."""
    torch.set_num_threads(config.threads)
    train, val, manifest, train_ids = load_subset(data, config)
    obs, acts = _flat(train)
    val_obs, val_acts = _flat(val)
    return Path(out), train, val, manifest, train_ids, obs, acts, val_obs, val_acts


# ---------------------------------------------------------------------------
# BC
# ---------------------------------------------------------------------------
def train_imitation_bc(data: str | Path, out: str | Path, config: TrainConfig = TrainConfig(),
                       command: str | None = None, progress: bool = True, name: str | None = None) -> dict:
    """``bc`` sub-command: train imitation's BC on the dataset subset and export it; returns the metadata."""
    start = time.perf_counter()
    out, train, val, manifest, train_ids, obs, acts, val_obs, val_acts = _prepare(data, out, config)
    obs_space, act_space = _spaces()
    policy = make_policy(obs_space, act_space, obs, config)
    with tempfile.TemporaryDirectory(prefix="imitation-bc-") as log_dir:
        logger = imit_logger.configure(log_dir, ["csv"])
        trainer, meter = make_bc(policy, obs, acts, config, logger)
        history = [{"epoch": 0, "phase": "start", "loss": math.nan,
                    **dict(zip(("val_mae_u1", "val_mae_u2"), action_mae(policy, val_obs, val_acts))),
                    "seconds": 0.0}]
        epoch_start = [time.perf_counter()]

        def on_epoch_end(phase: str = "constant lr") -> None:
            mae = action_mae(trainer.policy, val_obs, val_acts)
            now = time.perf_counter()
            history.append({"epoch": len(history), "phase": phase, "loss": meter.take(), "val_mae_u1": mae[0],
                            "val_mae_u2": mae[1], "seconds": now - epoch_start[0]})
            epoch_start[0] = now

        trainer.train(n_epochs=config.epochs, on_epoch_end=on_epoch_end, log_rollouts_venv=None,
                      progress_bar=progress, log_interval=500)
        if config.final_batches:
            anneal(trainer, config, progress)
            on_epoch_end(f"anneal ({config.final_batches} batches)")
        logger.dump()
        progress_csv = Path(log_dir) / "progress.csv"
        wall = time.perf_counter() - start
        final = history[-1]
        metadata = {
            "name": name or f"BC-imitation(eps={manifest.get('eps'):g})", "algorithm": "imitation.algorithms.bc.BC",
            "eps": manifest.get("eps"), "dataset": str(data), "dataset_seed": manifest.get("seed"),
            "trajectories": int(len(train_ids)), "samples": int(len(obs)), "val_trajectories": len(val),
            "val_mae_u1": final["val_mae_u1"], "val_mae_u2": final["val_mae_u2"], "epochs": config.epochs,
            "batches": config.epochs * (len(obs) // config.batch_size) + config.final_batches, "seed": config.seed,
            "train": {**asdict(config), "hidden": list(config.hidden)}, "expert_queries": 0,
            "wall_s": round(wall, 1), "date": _now(), "versions": _versions(),
            "command": command or f"train_imitation_bc({str(data)!r}, {str(out)!r})",
        }
        export_policy(trainer.policy, out, metadata)
        pd.DataFrame(history).to_csv(out.with_name(out.name + ".history.csv"), index=False)
        if progress_csv.is_file():
            shutil.copyfile(progress_csv, out.with_name(out.name + ".progress.csv"))
    return metadata


# ---------------------------------------------------------------------------
# DAgger
# ---------------------------------------------------------------------------
class ExpertLabeler:
    """Our CasADi expert as DAgger's labeller: ``ExpertPolicy.label`` with bookkeeping.

    ``labeler(states (n, 6)) -> (n, 2)`` float32, NaN rows where the expert accepted
    no solution; :attr:`queries`, :attr:`failures` and :attr:`seconds` count every call.
    """

    def __init__(self, expert: Any) -> None:
        self.expert = expert
        self.queries = 0
        self.failures = 0
        self.seconds = 0.0

    def __call__(self, states: np.ndarray) -> np.ndarray:
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        start = time.perf_counter()
        labels = np.asarray(self.expert.label(states), dtype=np.float64).reshape(len(states), 2)
        self.seconds += time.perf_counter() - start
        self.queries += len(states)
        self.failures += int((~np.isfinite(labels).all(axis=1)).sum())
        return labels.astype(np.float32)


class AggregatingDAggerTrainer(DAggerTrainer):
    """imitation's ``DAggerTrainer`` with the demonstrations handed over in memory.

    The stock trainer reads each round's demonstrations back from one HuggingFace
    dataset directory per trajectory and feeds BC through a per-sample collating
    ``DataLoader``; with 10^5-10^6 pairs per round that dominates the run. Here
    :meth:`add_demonstrations` stores the current round's trajectories, and the
    aggregate of all rounds (``rollout.flatten_trajectories``) reaches ``bc.BC`` as
    :class:`ShuffledBatches`. Rounds, the beta schedule and ``extend_and_update``
    (train the BC on the aggregate, advance the round) are imitation's.
    """

    def __init__(self, *, shuffle_seed: int = 0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._round_demos: dict[int, list[types.Trajectory]] = {}
        self._obs_parts: list[np.ndarray] = []
        self._act_parts: list[np.ndarray] = []
        self._shuffle_seed = int(shuffle_seed)

    def aggregate_parts(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The labelled (obs, acts) arrays of every round loaded into BC so far, one pair per round."""
        return list(self._obs_parts), list(self._act_parts)

    def restore(self, round_num: int, obs_parts: Sequence[np.ndarray], act_parts: Sequence[np.ndarray]) -> None:
        """Continue a run whose rounds ``0 .. round_num - 1`` hold the aggregate ``obs_parts``/``act_parts``.

        The BC policy's weights and optimiser are restored by the caller; the
        trajectories of those rounds are not kept (training needs only the pairs).
        """
        if len(obs_parts) != round_num or len(act_parts) != round_num:
            raise ValueError(f"restoring round {round_num} needs {round_num} aggregate parts, "
                             f"got {len(obs_parts)} and {len(act_parts)}")
        self.round_num = int(round_num)
        self._last_loaded_round = self.round_num - 1
        self._obs_parts = [np.asarray(o, dtype=np.float32) for o in obs_parts]
        self._act_parts = [np.asarray(a, dtype=np.float32) for a in act_parts]
        self._round_demos = {}

    def add_demonstrations(self, trajectories: Sequence[types.Trajectory]) -> None:
        """Add expert-labelled trajectories to the current round."""
        self._round_demos.setdefault(self.round_num, []).extend(trajectories)

    @property
    def total_samples(self) -> int:
        """Labelled pairs loaded into BC so far."""
        return int(sum(len(p) for p in self._obs_parts))

    def _try_load_demos(self) -> None:
        if self._last_loaded_round < self.round_num:
            for r in range(self._last_loaded_round + 1, self.round_num + 1):
                obs, acts = _flat(self._round_demos.pop(r, []))
                self._obs_parts.append(obs)
                self._act_parts.append(acts)
            if not self.total_samples:
                raise NeedsDemosException(f"no demonstrations up to round {self.round_num}")
            self.bc_trainer.set_demonstrations(ShuffledBatches(
                np.concatenate(self._obs_parts), np.concatenate(self._act_parts), self.batch_size,
                seed=self._shuffle_seed + self.round_num))
            self._last_loaded_round = self.round_num


@dataclass
class RoundData:
    """One round's rollouts: the labelled fragments and what they cost."""

    trajectories: list[types.Trajectory] = field(default_factory=list)
    samples: int = 0
    queries: int = 0
    failed: list[dict] = field(default_factory=list)
    env_steps: int = 0
    episodes: int = 0
    arrived: int = 0
    expert_steps: int = 0
    """Steps whose flown action was the expert's (beta mixing)."""


def _fragments(records: list[tuple[np.ndarray, np.ndarray | None]], last_obs: np.ndarray,
               terminal: bool) -> list[types.Trajectory]:
    """Trajectories from one episode's labelled states ``(obs, label or None)``, in order.

    A failed label (None) closes the current fragment: its state becomes the
    fragment's last observation and carries no action. The last fragment closes
    with the episode's final state; it is ``terminal`` if the episode ended by
    arrival or failure (not by the time limit).
    """
    out, obs, acts = [], [], []
    for o, label in records:
        if label is None:
            if acts:
                out.append(types.Trajectory(obs=np.stack([*obs, o]), acts=np.stack(acts), infos=None,
                                            terminal=False))
            obs, acts = [], []
        else:
            obs.append(o)
            acts.append(label)
    if acts:
        out.append(types.Trajectory(obs=np.stack([*obs, last_obs]).astype(np.float32), acts=np.stack(acts),
                                    infos=None, terminal=terminal))
    return out


def collect_round(policy: ActorCriticPolicy, venv: DummyVecEnv, labeler: ExpertLabeler, config: DAggerConfig,
                  beta: float, rng: np.random.Generator, seed: int, round_num: int = 0) -> RoundData:
    """Fly one episode in each of ``venv``'s environments and label every ``label_every``-th state.

    With probability ``beta`` per step (drawn per environment, as imitation's
    ``InteractiveTrajectoryCollector`` does) the state is labelled too and the
    expert's label is flown instead of the policy's action; where that label
    failed, the policy's action is flown. Environments are seeded with ``seed``.
    With ``config.delay_aware`` the expert is asked about each state carried
    through its env's delay line; the pair stored is (visited state, that label).
    """
    n = venv.num_envs
    venv.seed(seed)
    obs = venv.reset()
    envs = [e.unwrapped for e in venv.envs]
    live = np.ones(n, dtype=bool)
    step = np.zeros(n, dtype=np.int64)
    records: list[list[tuple[np.ndarray, np.ndarray | None]]] = [[] for _ in range(n)]
    data = RoundData(episodes=n)
    while live.any():
        action, _ = policy.predict(obs, deterministic=True)
        action = np.asarray(action, dtype=np.float32)
        mix = live & (rng.uniform(size=n) < beta)
        ask = live & ((step % config.label_every == 0) | mix)
        labels = np.full((n, 2), np.nan, dtype=np.float32)
        queried = obs
        if ask.any():
            if config.delay_aware:
                queried = _landing_states(envs, obs, ask)
            labels[ask] = labeler(queried[ask])
            data.queries += int(ask.sum())
        ok = np.isfinite(labels).all(axis=1)
        fly_expert = mix & ok
        action[fly_expert] = labels[fly_expert]
        data.expert_steps += int(fly_expert.sum())
        for i in np.flatnonzero(ask):
            if ok[i]:
                records[i].append((obs[i].copy(), labels[i].copy()))
                data.samples += 1
            else:
                records[i].append((obs[i].copy(), None))
                data.failed.append({"round": round_num, "episode": int(i), "step": int(step[i]),
                                    **{f"{name}": float(v) for name, v in zip(STATE_NAMES, queried[i])}})
        data.env_steps += int(live.sum())
        next_obs, _, dones, infos = venv.step(action)
        for i in np.flatnonzero(live & dones):
            live[i] = False
            truncated = bool(infos[i].get("TimeLimit.truncated", False))
            data.arrived += int(bool(infos[i].get("arrived", False)))
            last = np.asarray(infos[i]["terminal_observation"], dtype=np.float32)
            data.trajectories.extend(_fragments(records[i], last, terminal=not truncated))
        step += 1
        obs = next_obs
    return data


def _landing_states(envs: Sequence[Any], obs: np.ndarray, ask: np.ndarray) -> np.ndarray:
    """``obs`` with the rows ``ask`` carried forward through each env's delay line (nominal physics)."""
    from quad2d_env.simulator import carry_forward

    out = np.array(obs, dtype=np.float64)
    asked = np.flatnonzero(ask)
    by_config: dict[tuple, list[int]] = {}
    for i in asked:  # envs with the same delay line and physics share one batched prediction
        c = envs[i].config
        by_config.setdefault((c.delay_steps, c.physics_dt, c.throttle_limits, c.params), []).append(int(i))
    for rows in by_config.values():
        pending = np.stack([envs[i].pending_commands() for i in rows])
        out[rows] = carry_forward(envs[rows[0]].config, out[rows], pending)
    return out.astype(np.float32)


def _labels_frame(obs_parts: Sequence[np.ndarray], act_parts: Sequence[np.ndarray]) -> pd.DataFrame:
    """The expert's labels of the learner's states (rounds 1..), one row per pair: what DAgger paid for.

    Round 0 (the dataset subset) is left out: it is already on disk.
    """
    frames = [pd.DataFrame({"round": np.full(len(o), r, dtype=np.int32),
                            **{name: o[:, k] for k, name in enumerate(STATE_NAMES)},
                            **{name: a[:, k] for k, name in enumerate(CONTROL_NAMES)}})
              for r, (o, a) in enumerate(zip(obs_parts, act_parts)) if r > 0]
    columns = ["round", *STATE_NAMES, *CONTROL_NAMES]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)


def _round_seed(seed: int, round_num: int) -> int:
    return int(np.random.SeedSequence(int(seed), spawn_key=(10, int(round_num))).generate_state(1)[0])


def _checkpoint_settings(data: str | Path, config: TrainConfig, dagger: DAggerConfig) -> dict:
    return {"data": str(data), "train": asdict(config), "dagger": asdict(dagger)}


def _read_progress(path: Path) -> pd.DataFrame | None:
    try:
        return pd.read_csv(path) if path.is_file() and path.stat().st_size else None
    except pd.errors.EmptyDataError:
        return None


def train_dagger(data: str | Path, out: str | Path, config: TrainConfig = TrainConfig(),
                 dagger: DAggerConfig = DAggerConfig(), command: str | None = None, progress: bool = True,
                 name: str | None = None, expert: Any = None, on_round: Callable[[dict], None] | None = None) -> dict:
    """``dagger`` sub-command: DAgger from the dataset subset with our expert; returns the metadata.

    ``expert`` defaults to ``ExpertPolicy(eps, K)`` of the dataset, warm-started by
    its ``library.npz`` when present. After every round the run is checkpointed to
    ``OUT.checkpoint.pt`` (policy, optimiser, the aggregate, the per-round table, the
    random state); the same call after a crash resumes at the next round and ends
    with the model an uninterrupted run gives. The checkpoint is removed once the
    model is exported. ``on_round``: called with each round's table row, after the
    checkpoint.
    """
    start = time.perf_counter()
    out, train, val, manifest, train_ids, obs, acts, val_obs, val_acts = _prepare(data, out, config)
    out.parent.mkdir(parents=True, exist_ok=True)
    if expert is None:
        from expert.policy import ExpertPolicy
        from expert.warmstart import SolutionLibrary

        lib_path = Path(data) / "library.npz"
        library = SolutionLibrary.load(lib_path) if lib_path.is_file() else None
        expert = ExpertPolicy(eps=float(manifest["eps"]), K=int(manifest.get("K", 81)), library=library)
    labeler = ExpertLabeler(expert)
    overrides = dagger.rollout_envs
    venv = DummyVecEnv([functools.partial(_make_env, dagger.max_episode_time, overrides[i % len(overrides)])
                        for i in range(dagger.episodes)])
    policy = make_policy(venv.observation_space, venv.action_space, obs, config)
    checkpoint = out.with_name(out.name + ".checkpoint.pt")
    settings = _checkpoint_settings(data, config, dagger)
    rows: list[dict] = []
    failed: list[dict] = []
    progress_parts: list[pd.DataFrame] = []
    first, resumes = 0, 0
    with tempfile.TemporaryDirectory(prefix="imitation-dagger-") as log_dir:
        logger = imit_logger.configure(log_dir, ["csv"])
        progress_csv = Path(log_dir) / "progress.csv"
        bc_trainer, meter = make_bc(policy, obs, acts, config, logger)
        trainer = AggregatingDAggerTrainer(
            venv=venv, scratch_dir=Path(log_dir) / "scratch", rng=np.random.default_rng(config.seed),
            beta_schedule=LinearBetaSchedule(dagger.beta_rampdown), bc_trainer=bc_trainer,
            custom_logger=logger, shuffle_seed=config.seed)
        mix_rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(11,)))
        if checkpoint.is_file():
            ck = torch.load(checkpoint, map_location="cpu", weights_only=False)
            if ck.get("settings") != settings:
                raise ValueError(f"{checkpoint} was written by a run with other settings {ck.get('settings')}; "
                                 "delete it to start afresh")
            first, rows, failed = ck["round"], ck["rows"], ck["failed"]
            trainer.policy.load_state_dict(ck["policy"])
            bc_trainer.optimizer.load_state_dict(ck["optimizer"])
            trainer.restore(first, ck["obs_parts"], ck["act_parts"])
            mix_rng.bit_generator.state = ck["mix_rng"]
            labeler.queries, labeler.failures, labeler.seconds = ck["labeler"]
            progress_parts = [pd.DataFrame(p) for p in ck["progress"]]
            resumes = ck["resumes"] + 1
            start -= ck["elapsed_s"]
        bar = tqdm(range(first, dagger.rounds + 1), desc="DAgger", unit="round", disable=not progress,
                   initial=first, total=dagger.rounds + 1)
        for r in bar:
            round_start = time.perf_counter()
            beta = float(trainer.beta_schedule(trainer.round_num))
            if r == 0:
                # Round 0: the expert's own demonstrations, the dataset subset (beta = 1 by construction).
                trainer.add_demonstrations(train)
                round_data = RoundData(samples=len(obs))
                kwargs = {"n_epochs": config.epochs}
            else:
                round_data = collect_round(trainer.policy, venv, labeler, dagger, beta, mix_rng,
                                           _round_seed(config.seed, r), r)
                trainer.add_demonstrations(round_data.trajectories)
                kwargs = {"n_batches": dagger.round_batches}
            meter.take()
            trainer.extend_and_update({**kwargs, "log_rollouts_venv": None, "progress_bar": progress and r == 0})
            if r == dagger.rounds:  # the last round: settle the weights on the whole aggregate
                anneal(bc_trainer, config)
            loss = meter.take()
            mae = action_mae(trainer.policy, val_obs, val_acts)
            failed.extend(round_data.failed)
            rows.append({
                "round": r, "beta": beta, "episodes": round_data.episodes, "arrived": round_data.arrived,
                "env_steps": round_data.env_steps, "expert_queries": round_data.queries,
                "new_samples": round_data.samples, "failed_labels": len(round_data.failed),
                "expert_steps": round_data.expert_steps, "total_samples": trainer.total_samples,
                "loss": loss, "val_mae_u1": mae[0], "val_mae_u2": mae[1],
                "wall_s": round(time.perf_counter() - round_start, 2),
                "elapsed_s": round(time.perf_counter() - start, 2),
            })
            bar.set_postfix(samples=trainer.total_samples, failed=len(failed), loss=f"{loss:.3g}",
                            val_mae=f"{np.mean(mae):.4f}")
            obs_parts, act_parts = trainer.aggregate_parts()
            this_run = _read_progress(progress_csv)
            tmp = checkpoint.with_name(checkpoint.name + ".tmp")
            torch.save({"settings": settings, "round": r + 1, "rows": rows, "failed": failed,
                        "policy": trainer.policy.state_dict(), "optimizer": bc_trainer.optimizer.state_dict(),
                        "obs_parts": obs_parts, "act_parts": act_parts, "mix_rng": mix_rng.bit_generator.state,
                        "labeler": (labeler.queries, labeler.failures, labeler.seconds),
                        "progress": [p.to_dict("list") for p in progress_parts]
                        + ([] if this_run is None else [this_run.to_dict("list")]),
                        "resumes": resumes, "elapsed_s": time.perf_counter() - start}, tmp)
            tmp.replace(checkpoint)  # a run killed while saving resumes from the previous round
            if on_round is not None:
                on_round(rows[-1])
        logger.dump()
        rounds = pd.DataFrame(rows)
        wall = time.perf_counter() - start
        metadata = {
            "name": name or f"DAgger(eps={manifest.get('eps'):g})",
            "algorithm": "imitation.algorithms.dagger.DAggerTrainer (in-memory aggregation) + bc.BC",
            "eps": manifest.get("eps"), "dataset": str(data), "dataset_seed": manifest.get("seed"),
            "trajectories": int(len(train_ids)), "dataset_samples": int(len(obs)),
            "dagger_samples": int(rounds["new_samples"][1:].sum()), "samples": trainer.total_samples,
            "expert_queries": labeler.queries, "failed_labels": labeler.failures,
            "expert_seconds": round(labeler.seconds, 1), "env_steps": int(rounds["env_steps"].sum()),
            "val_trajectories": len(val), "val_mae_u1": rows[-1]["val_mae_u1"], "val_mae_u2": rows[-1]["val_mae_u2"],
            "seed": config.seed, "train": {**asdict(config), "hidden": list(config.hidden)},
            "dagger": asdict(dagger), "wall_s": round(wall, 1), "resumes": resumes, "date": _now(),
            "versions": _versions(), "command": command or f"train_dagger({str(data)!r}, {str(out)!r})",
        }
        export_policy(trainer.policy, out, metadata)
        rounds.to_csv(out.with_name(out.name + ".rounds.csv"), index=False)
        pd.DataFrame(failed, columns=["round", "episode", "step", *STATE_NAMES]).to_csv(
            out.with_name(out.name + ".failed_labels.csv"), index=False)
        _labels_frame(*trainer.aggregate_parts()).to_parquet(out.with_name(out.name + ".labels.parquet"),
                                                            index=False)
        this_run = _read_progress(progress_csv)
        parts = progress_parts + ([] if this_run is None else [this_run])
        if parts:
            pd.concat(parts, ignore_index=True).to_csv(out.with_name(out.name + ".progress.csv"), index=False)
    venv.close()
    checkpoint.unlink(missing_ok=True)
    return metadata


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------
def _add_common(p: argparse.ArgumentParser) -> None:
    d = TrainConfig()
    p.add_argument("--data", type=Path, required=True, help="dataset folder written by python -m expert.dataset")
    p.add_argument("--out", type=Path, required=True, help="model path prefix (.safetensors and .json are written)")
    p.add_argument("--trajectories", type=int, default=d.trajectories,
                   help="expert trajectories from the training split (80 pairs each)")
    p.add_argument("--val-trajectories", type=int, default=d.val_trajectories,
                   help="validation-split trajectories for the reported action MAE")
    p.add_argument("--epochs", type=int, default=d.epochs, help="BC passes over the expert pairs")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--ent-weight", type=float, default=d.ent_weight)
    p.add_argument("--l2-weight", type=float, default=d.l2_weight)
    p.add_argument("--hidden", type=int, nargs="+", default=list(d.hidden))
    p.add_argument("--seed", type=int, default=d.seed, help="subset, weights, shuffling and rollouts")
    p.add_argument("--threads", type=int, default=d.threads, help="torch CPU threads")
    p.add_argument("--final-batches", type=int, default=d.final_batches,
                   help="batches after the last epoch (bc) or round (dagger) with the lr annealed to 0 (cosine)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    p.add_argument("--name", default=None,
                   help="the model's display name, stored with it (default: BC-imitation(eps=E) / DAgger(eps=E))")


def _train_config(a: argparse.Namespace) -> TrainConfig:
    return TrainConfig(trajectories=a.trajectories, val_trajectories=a.val_trajectories, epochs=a.epochs,
                       batch_size=a.batch_size, lr=a.lr, ent_weight=a.ent_weight, l2_weight=a.l2_weight,
                       hidden=tuple(a.hidden), seed=a.seed, threads=a.threads, final_batches=a.final_batches)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m train.imitation_il", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p_bc = sub.add_parser("bc", help="imitation's behaviour cloning on the expert dataset")
    _add_common(p_bc)
    p_dg = sub.add_parser("dagger", help="imitation's DAgger with the CasADi expert labelling visited states")
    _add_common(p_dg)
    d = DAggerConfig()
    p_dg.add_argument("--rounds", type=int, default=d.rounds, help="rounds after round 0 (the dataset)")
    p_dg.add_argument("--episodes", type=int, default=d.episodes, help="episodes flown per round")
    p_dg.add_argument("--label-every", type=int, default=d.label_every, help="label every k-th visited state")
    p_dg.add_argument("--round-batches", type=int, default=d.round_batches,
                      help="BC batches on the aggregate after each round")
    p_dg.add_argument("--beta-rampdown", type=int, default=d.beta_rampdown,
                      help="imitation LinearBetaSchedule rounds (1: learner only after round 0)")
    p_dg.add_argument("--max-episode-time", type=float, default=d.max_episode_time,
                      help="cap on a DAgger episode, s (default: the environment's)")
    p_dg.add_argument("--rollout-env", type=json.loads, default={},
                      help='gym.make overrides for the learner\'s rollouts as JSON, e.g. \'{"delay": 0.036}\', '
                           'or a JSON list of them (episode i flies in entry i mod length)')
    p_dg.add_argument("--delay-aware", action="store_true",
                      help="label the state each command will act on: the visited state carried forward "
                           "through the rollout env's delay line")
    return parser


def _train_dagger_args(argv: Sequence[str]) -> tuple:
    """``train_dagger``'s positional arguments for a ``dagger`` command line (without the program name)."""
    a = _parser().parse_args(argv)
    dagger = DAggerConfig(rounds=a.rounds, episodes=a.episodes, label_every=a.label_every,
                          round_batches=a.round_batches, beta_rampdown=a.beta_rampdown,
                          max_episode_time=a.max_episode_time, rollout_env=a.rollout_env,
                          delay_aware=a.delay_aware)
    return a.data, a.out, _train_config(a), dagger, _command("dagger", argv), not a.no_progress, a.name


def main(argv: Sequence[str] | None = None) -> dict:
    parser = _parser()
    args = parser.parse_args(argv)
    argv = list(argv) if argv is not None else sys.argv[1:]
    try:
        if args.command == "bc":
            meta = train_imitation_bc(args.data, args.out, _train_config(args), _command("bc", argv),
                            progress=not args.no_progress, name=args.name)
        else:
            meta = train_dagger(*_train_dagger_args(argv))
    except (FileNotFoundError, ValueError) as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    summary = {k: meta[k] for k in ("name", "trajectories", "samples", "expert_queries", "val_mae_u1", "val_mae_u2",
                                     "wall_s") if k in meta}
    summary.update({k: meta[k] for k in ("failed_labels", "env_steps", "resumes") if k in meta})
    print(json.dumps({"model": str(args.out), **summary}))
    return meta


if __name__ == "__main__":
    main()
