"""The network the ``imitation`` runs train, imitation's BC trainer on it, and its export.

An SB3 ``ActorCriticPolicy`` with the G&CNet's architecture (:func:`make_policy`):
inputs standardised by fixed statistics (:class:`StandardizeExtractor`), a Softplus
MLP, a linear mean-action layer and a state-independent Gaussian log std.
:func:`make_bc` wraps it in ``bc.BC`` fed by :class:`ShuffledBatches`;
:func:`export_policy` writes its deterministic mean action as safetensors + JSON.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from gymnasium import spaces
from imitation.algorithms import bc
from imitation.data import types
from imitation.util import logger as imit_logger
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from policies.imitation_policy import save_mlp_policy

from .imitation_config import TrainConfig

__all__ = [
    "StandardizeExtractor",
    "make_policy",
    "ShuffledBatches",
    "LossMeter",
    "make_bc",
    "anneal",
    "export_policy",
    "action_mae",
]

# imitation 1.0.1 logs float(loss) of a tensor that still requires grad at every logged batch;
# harmless, and repeated on every log line.
warnings.filterwarnings(
    "ignore", message="Converting a tensor with requires_grad=True to a scalar", category=UserWarning
)


class StandardizeExtractor(BaseFeaturesExtractor):
    """``(obs - mean) / scale`` with fixed statistics: the G&CNet's input normalisation.

    The raw observation spans +-10 m and +-5 m/s next to radians; unscaled, the Softplus
    MLP trains far more slowly. The statistics are buffers, so they are exported with the
    weights and never trained.
    """

    mean: torch.Tensor  # buffers (register_buffer), typed for nn.Module.__getattr__
    scale: torch.Tensor

    def __init__(
        self,
        observation_space: spaces.Box,
        mean: Sequence[float] | np.ndarray = (0.0,) * 6,
        scale: Sequence[float] | np.ndarray = (1.0,) * 6,
    ) -> None:
        super().__init__(observation_space, features_dim=int(np.prod(observation_space.shape)))
        mean, scale = np.asarray(mean, dtype=np.float32), np.asarray(scale, dtype=np.float32)
        if mean.shape != (self.features_dim,) or scale.shape != (self.features_dim,) or not np.all(scale > 0):
            raise ValueError(f"mean and scale must be {self.features_dim} numbers, scale > 0")
        self.register_buffer("mean", torch.from_numpy(mean))
        self.register_buffer("scale", torch.from_numpy(scale))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return (observations.flatten(1) - self.mean) / self.scale


def make_policy(
    observation_space: spaces.Space, action_space: spaces.Space, states: np.ndarray, config: TrainConfig = TrainConfig()
) -> ActorCriticPolicy:
    """The G&CNet-shaped ``ActorCriticPolicy``, its input normalisation from ``states`` (n, 6)."""
    states = np.asarray(states, dtype=np.float64)
    scale = states.std(axis=0)
    torch.manual_seed(config.seed)  # the initial weights
    return ActorCriticPolicy(
        observation_space,
        action_space,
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

    def __iter__(self) -> Iterator[types.TransitionMapping]:
        perm = torch.randperm(len(self.obs), generator=self.generator)
        for k in range(len(self)):
            idx = perm[k * self.batch_size : (k + 1) * self.batch_size]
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


def make_bc(
    policy: ActorCriticPolicy,
    obs: np.ndarray,
    acts: np.ndarray,
    config: TrainConfig,
    logger: imit_logger.HierarchicalLogger | None = None,
) -> tuple[bc.BC, LossMeter]:
    """imitation's ``bc.BC`` on (obs, acts) with ``policy``; returns it and its :class:`LossMeter`."""
    trainer = bc.BC(
        observation_space=policy.observation_space,
        action_space=policy.action_space,
        rng=np.random.default_rng(config.seed),
        policy=policy,
        demonstrations=ShuffledBatches(obs, acts, config.batch_size, config.seed),
        batch_size=config.batch_size,
        optimizer_kwargs={"lr": config.lr},
        ent_weight=config.ent_weight,
        l2_weight=config.l2_weight,
        device="cpu",
        custom_logger=logger,
    )
    meter = LossMeter(trainer.loss_calculator)
    # imitation types the attribute as its BehaviorCloningLossCalculator; any such callable works
    trainer.loss_calculator = meter  # type: ignore[assignment, unused-ignore]
    return trainer, meter


def anneal(trainer: bc.BC, config: TrainConfig, progress: bool = False) -> None:
    """``config.final_batches`` more batches of ``trainer`` on its current pairs, the learning rate
    falling from ``config.lr`` to 0 along a cosine; the optimiser is left at ``config.lr``."""
    n = int(config.final_batches)
    if n == 0:
        return
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(trainer.optimizer, T_max=n)
    trainer.train(
        n_batches=n, on_batch_end=schedule.step, log_rollouts_venv=None, progress_bar=progress, log_interval=500
    )
    for g in trainer.optimizer.param_groups:
        g["lr"] = config.lr


_ACTIVATION_NAMES = {nn.Softplus: "softplus", nn.ReLU: "relu", nn.Tanh: "tanh"}


def export_policy(
    policy: ActorCriticPolicy, path: str | Path, metadata: Mapping[str, Any] | None = None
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
    linears: list[nn.Linear] = []
    activations: set[str] = set()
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
    linears.append(cast(nn.Linear, policy.action_net))  # SB3 types it nn.Module; a Linear for DiagGaussian
    layers = [(m.weight.detach().cpu().numpy(), m.bias.detach().cpu().numpy()) for m in linears]
    activation = activations.pop() if activations else "softplus"
    return save_mlp_policy(
        path,
        layers,
        fe.mean.cpu().numpy(),
        fe.scale.cpu().numpy(),
        activation,
        metadata,
        log_std=policy.log_std.detach().cpu().numpy(),
    )


@torch.no_grad()
def action_mae(policy: ActorCriticPolicy, obs: np.ndarray, acts: np.ndarray) -> tuple[float, float]:
    """Mean absolute error of the deterministic (clipped) action against the expert's, per throttle."""
    if len(obs) == 0:
        return math.nan, math.nan
    pred = np.concatenate(
        [policy.predict(obs[i : i + 65536], deterministic=True)[0] for i in range(0, len(obs), 65536)]
    )
    err = np.abs(pred - acts).mean(axis=0)
    return float(err[0]), float(err[1])
