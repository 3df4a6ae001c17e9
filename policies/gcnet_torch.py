"""The G&CNet as a torch module, for training; :mod:`policies.gcnet` flies it without torch.

Saved in the shared network format of :mod:`policies.mlp`: the ``state_dict``'s
``mlp.{2i}.*`` (linear layer i of the ``Sequential``) is stored as ``layers.{i}.*``,
in its own dtypes (float64 normalisation, the training precision's weights).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import cast

import numpy as np
import torch
from torch import nn

from .gcnet import GCNetConfig, expand_inputs, parse_description
from .mlp import canonical_tensors, from_state_dict, write_network
from .model_files import read_model

__all__ = [
    "GCNet",
    "ACTIVATIONS",
    "save_gcnet",
    "load_gcnet",
    "add_asinh_features",
    "add_goal_inputs",
    "widen_gcnet",
    "torch_features",
]

ACTIVATIONS = {"softplus": nn.Softplus, "relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "silu": nn.SiLU}


def torch_features(obs: torch.Tensor, asinh_scales: tuple[float, ...]) -> torch.Tensor:
    """:func:`policies.gcnet.expand_inputs` of a tensor."""
    if not asinh_scales:
        return obs
    return torch.cat([obs, torch.asinh(obs / obs.new_tensor(asinh_scales))], dim=-1)


class GCNet(nn.Module):
    """``u = sigmoid(MLP((features(obs) - mean) / scale))``."""

    # buffers (register_buffer), which nn.Module's __getattr__ types as Tensor | Module
    input_mean: torch.Tensor
    input_scale: torch.Tensor

    def __init__(self, config: GCNetConfig = GCNetConfig()) -> None:
        super().__init__()
        self.config = config
        widths = (config.features, *config.hidden)
        layers: list[nn.Module] = []
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(a, b), ACTIVATIONS[config.activation]()]
        layers.append(nn.Linear(widths[-1], config.outputs))
        self.mlp = nn.Sequential(*layers)
        self.register_buffer("input_mean", torch.zeros(config.features, dtype=torch.float64))
        self.register_buffer("input_scale", torch.ones(config.features, dtype=torch.float64))

    def set_normalisation(self, states: np.ndarray) -> None:
        """Standardise the features with their mean and standard deviation over training states."""
        feats = expand_inputs(np.asarray(states, dtype=np.float64), self.config.asinh_scales)
        scale = feats.std(axis=0)
        self.input_mean.copy_(torch.from_numpy(feats.mean(axis=0)))
        self.input_scale.copy_(torch.from_numpy(np.where(scale > 1e-12, scale, 1.0)))

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        """The standardised features of ``obs``, float64."""
        return (torch_features(obs.to(torch.float64), self.config.asinh_scales) - self.input_mean) / self.input_scale

    def _first_linear(self) -> nn.Linear:
        """The first linear layer of :attr:`mlp` (``mlp[0]``)."""
        return cast(nn.Linear, self.mlp[0])

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.normalise(obs).to(self._first_linear().weight.dtype))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(obs))


@torch.no_grad()
def add_asinh_features(model: GCNet, asinh_scales: tuple[float, ...], states: np.ndarray) -> GCNet:
    """``model`` with asinh input features added, computing exactly the same function.

    The new features get zero weights (so fine-tuning starts from ``model`` itself) and
    are standardised over ``states``; the state features keep their normalisation.
    """
    if model.config.asinh_scales:
        raise ValueError("this G&CNet already has asinh features")
    new = GCNet(dataclasses.replace(model.config, asinh_scales=tuple(asinh_scales)))
    old_state, n = model.state_dict(), model.config.inputs
    new.load_state_dict(
        {k: v for k, v in old_state.items() if k not in ("input_mean", "input_scale", "mlp.0.weight")}, strict=False
    )
    new.set_normalisation(states)
    new.input_mean[:n], new.input_scale[:n] = old_state["input_mean"], old_state["input_scale"]
    new._first_linear().weight.zero_()
    new._first_linear().weight[:, :n] = old_state["mlp.0.weight"]
    return new.to(old_state["mlp.0.weight"].device)


@torch.no_grad()
def add_goal_inputs(model: GCNet, goals: np.ndarray, asinh_scale: float = 1000.0) -> GCNet:
    """``model`` with the desired final velocity ``(vx_f, vz_f)`` as two more inputs, computing the same function.

    The goal-conditioned G&CNet of :data:`policies.gcnet.GOAL_NAMES`: the new inputs get zero
    weights, so fine-tuning starts from ``model`` itself (which flies to rest), and are
    standardised over ``goals`` (``(n, 2)``). A network with asinh features gets the goal's
    too, with ``asinh_scale`` (so large that ``asinh(v / scale)`` is nearly linear in v).
    """
    cfg = model.config
    if cfg.inputs != 6:
        raise ValueError(f"add_goal_inputs: this G&CNet already has {cfg.inputs} inputs, not the state's 6")
    goals = np.asarray(goals, dtype=np.float64)
    if goals.ndim != 2 or goals.shape[1] != 2 or not np.isfinite(goals).all():
        raise ValueError(f"add_goal_inputs: goals must be a finite (n, 2) array, got shape {goals.shape}")
    scales = (*cfg.asinh_scales, asinh_scale, asinh_scale) if cfg.asinh_scales else ()
    new = GCNet(dataclasses.replace(cfg, inputs=8, asinh_scales=scales))
    old_state = model.state_dict()
    old_first, new_first = model._first_linear(), new._first_linear()
    new.load_state_dict(
        {k: v for k, v in old_state.items() if k not in ("input_mean", "input_scale", "mlp.0.weight", "mlp.0.bias")},
        strict=False,
    )
    # Feature columns: [state 6, goal 2] then, with asinh features, [asinh state 6, asinh goal 2].
    old_cols = [0, 1, 2, 3, 4, 5] + ([8, 9, 10, 11, 12, 13] if scales else [])
    goal_cols = [6, 7] + ([14, 15] if scales else [])
    goal_feats = np.concatenate([goals, np.arcsinh(goals / asinh_scale)], axis=1) if scales else goals
    std = goal_feats.std(axis=0)
    new.input_mean[old_cols], new.input_scale[old_cols] = old_state["input_mean"], old_state["input_scale"]
    new.input_mean[goal_cols] = torch.from_numpy(goal_feats.mean(axis=0))
    new.input_scale[goal_cols] = torch.from_numpy(np.where(std > 1e-12, std, 1.0))
    new_first.weight.zero_()
    new_first.weight[:, old_cols] = old_first.weight
    new_first.bias.copy_(old_first.bias)
    return new.to(old_first.weight.device)


@torch.no_grad()
def widen_gcnet(model: GCNet, hidden: tuple[int, ...], seed: int = 0) -> GCNet:
    """``model`` with wider hidden layers (same depth), computing exactly the same function.

    Each new unit gets fresh incoming weights (PyTorch's default initialisation,
    seeded by ``seed``) and zero weights into every old unit and the output, so
    fine-tuning starts from ``model`` itself with room to fit what it could not.
    """
    old = model.config.hidden
    hidden = tuple(int(h) for h in hidden)
    if len(hidden) != len(old) or any(h < o for h, o in zip(hidden, old)):
        raise ValueError(f"widen_gcnet: the new widths {hidden} must keep the depth of {old} and be no narrower")
    with torch.random.fork_rng(devices=[]):  # seeded, without touching the caller's generator
        torch.manual_seed(seed)
        new = GCNet(dataclasses.replace(model.config, hidden=hidden)).to(model.input_mean.device)
    new.input_mean.copy_(model.input_mean)
    new.input_scale.copy_(model.input_scale)
    olds = [m for m in model.mlp if isinstance(m, nn.Linear)]
    news = [m for m in new.mlp if isinstance(m, nn.Linear)]
    for a, b in zip(olds, news):
        out_old, in_old = a.weight.shape
        b.weight[:out_old, :] = 0.0  # old units (and the outputs) ignore the new units below them
        b.weight[:out_old, :in_old] = a.weight
        b.bias[:out_old] = a.bias
    return new


def save_gcnet(model: GCNet, path: str | Path) -> tuple[Path, Path]:
    """Write ``path.safetensors`` and ``path.json`` (with the weights' sha256); returns both paths."""
    state = {k: v.detach().cpu().contiguous().numpy() for k, v in model.state_dict().items()}
    return write_network(path, model.config.mlp_config(), from_state_dict(state))


def load_gcnet(path: str | Path) -> GCNet:
    """Load a G&CNet saved by :func:`save_gcnet` (``path`` with or without suffix), or a shipped one.

    Raises ``FileNotFoundError`` naming the missing file and ``ValueError`` for a
    corrupt or mismatched one.
    """
    from safetensors.torch import load_file

    config, header, tensors, weights, meta = read_model(path, "G&CNet", parse_description, load_file)
    state = {_state_name(k): v for k, v in canonical_tensors(header, tensors).items()}
    model = GCNet(config)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise ValueError(f"G&CNet weights {weights} do not match the architecture in {meta}: {exc}") from exc
    model.eval()
    return model


def _state_name(key: str) -> str:
    """The ``state_dict`` name of a tensor of the shared format (``layers.{i}.*`` is ``mlp.{2i}.*``)."""
    parts = key.split(".")
    return f"mlp.{2 * int(parts[1])}.{parts[2]}" if parts[0] == "layers" else key
