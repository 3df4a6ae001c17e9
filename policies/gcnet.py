"""The G&CNet: an MLP from the relative state to the optimal throttles (paper, section II.C).

Default architecture as in the paper: 3 hidden layers of 100 units, softplus
activations, sigmoid outputs so that u1, u2 lie in [0, 1]. The input
normalisation (mean and scale of the training states) is part of the model and
saved with it. Optionally (``asinh_scales``) the network also sees each state
variable through ``asinh(s / c)``: linear within about ``c`` of the target and
logarithmic beyond, so the last centimetres of a flight, where the optimal
control changes fastest, get as much input range as the first metres.

Files: ``NAME.safetensors`` holds the tensors, ``NAME.json`` the architecture
and provenance. Loading reads only tensors and JSON, never a pickle.
:class:`GCNetPolicy` runs the same network in NumPy for fast single-state
control (no torch call per step).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .base import Policy, check_observation
from .model_files import model_files, read_model, write_model

__all__ = ["GCNetConfig", "GCNet", "GCNetPolicy", "save_gcnet", "load_gcnet", "model_files", "ACTIVATIONS",
           "expand_inputs", "add_asinh_features", "widen_gcnet"]

ACTIVATIONS = {"softplus": nn.Softplus, "relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "silu": nn.SiLU}
FORMAT_VERSION = 1


def _np_activation(name: str):
    return {
        "softplus": lambda x: np.logaddexp(0.0, x),
        "relu": lambda x: np.maximum(x, 0.0),
        "tanh": np.tanh,
        "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
        "silu": lambda x: x / (1.0 + np.exp(-x)),
    }[name]


@dataclass(frozen=True)
class GCNetConfig:
    """Architecture of a G&CNet (the paper's by default)."""

    hidden: tuple[int, ...] = (100, 100, 100)
    activation: str = "softplus"
    inputs: int = 6
    outputs: int = 2
    asinh_scales: tuple[float, ...] = ()
    """Empty (the paper), or one positive scale per input: the features are then the
    state and ``asinh(state / asinh_scales)``, 2 * inputs of them."""
    metadata: dict[str, Any] = field(default_factory=dict)
    """Provenance: eps, dataset, command, seed, metrics. Saved in the JSON file."""

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"GCNetConfig.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"GCNetConfig.hidden must be positive layer widths, got {self.hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        scales = tuple(float(c) for c in self.asinh_scales)
        if scales and (len(scales) != self.inputs or not all(c > 0 and np.isfinite(c) for c in scales)):
            raise ValueError(f"GCNetConfig.asinh_scales must be empty or {self.inputs} positive numbers, "
                             f"got {self.asinh_scales!r}")
        object.__setattr__(self, "asinh_scales", scales)

    @property
    def features(self) -> int:
        """Width of the network's first layer: the inputs, doubled by the asinh features."""
        return self.inputs * (2 if self.asinh_scales else 1)


def expand_inputs(obs, asinh_scales: tuple[float, ...]):
    """The network's raw features of ``obs`` (NumPy array or torch tensor, ``(..., inputs)``)."""
    if not asinh_scales:
        return obs
    if isinstance(obs, torch.Tensor):
        return torch.cat([obs, torch.asinh(obs / obs.new_tensor(asinh_scales))], dim=-1)
    return np.concatenate([obs, np.arcsinh(obs / np.asarray(asinh_scales))], axis=-1)


class GCNet(nn.Module):
    """``u = sigmoid(MLP((features(obs) - mean) / scale))``."""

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
        return (expand_inputs(obs.to(torch.float64), self.config.asinh_scales) - self.input_mean) / self.input_scale

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.normalise(obs).to(self.mlp[0].weight.dtype))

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
    new.load_state_dict({k: v for k, v in old_state.items() if k not in ("input_mean", "input_scale", "mlp.0.weight")},
                        strict=False)
    new.set_normalisation(states)
    new.input_mean[:n], new.input_scale[:n] = old_state["input_mean"], old_state["input_scale"]
    new.mlp[0].weight.zero_()
    new.mlp[0].weight[:, :n] = old_state["mlp.0.weight"]
    return new.to(old_state["mlp.0.weight"].device)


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
    from safetensors.torch import save_file

    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    cfg = asdict(model.config)
    cfg["hidden"] = list(cfg["hidden"])
    cfg["asinh_scales"] = list(cfg["asinh_scales"])
    return write_model(path, lambda f: save_file(tensors, f),
                       {"format": "quad2d-gcnet", "version": FORMAT_VERSION, "config": cfg})


def load_gcnet(path: str | Path) -> GCNet:
    """Load a G&CNet saved by :func:`save_gcnet` (``path`` with or without suffix).

    Raises ``FileNotFoundError`` naming the missing file and ``ValueError`` for a
    corrupt or mismatched one.
    """
    from safetensors.torch import load_file

    def parse(header: dict) -> GCNetConfig:
        if header.get("format") != "quad2d-gcnet":
            raise ValueError("not a quad2d G&CNet description")
        cfg = dict(header["config"])
        cfg["hidden"] = tuple(cfg["hidden"])
        cfg["asinh_scales"] = tuple(cfg.get("asinh_scales", ()))  # absent in models saved before the option
        return GCNetConfig(**cfg)

    config, _, tensors, weights, meta = read_model(path, "G&CNet", parse, load_file)
    model = GCNet(config)
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as exc:
        raise ValueError(f"G&CNet weights {weights} do not match the architecture in {meta}: {exc}") from exc
    model.eval()
    return model


class GCNetPolicy(Policy):
    """A G&CNet as a policy, evaluated in NumPy (float64) for single states and batches."""

    def __init__(self, model: GCNet, name: str | None = None) -> None:
        self.model = model
        eps = model.config.metadata.get("eps")
        self.eps: float | None = eps
        """The cost weight of the expert it imitates (from the model's metadata)."""
        self.name = name or (f"G&CNet(eps={eps:g})" if eps is not None else "G&CNet")
        sd = {k: v.detach().cpu().double().numpy() for k, v in model.state_dict().items()}
        self._mean, self._scale = sd["input_mean"], sd["input_scale"]
        linear = [m for m in model.mlp if isinstance(m, nn.Linear)]
        self._layers = [(lin.weight.detach().double().numpy().T.copy(), lin.bias.detach().double().numpy().copy())
                        for lin in linear]
        self._act = _np_activation(model.config.activation)
        self._asinh = model.config.asinh_scales
        # The single-state path (a controller's call) makes as few NumPy calls as it can, each costing
        # about a microsecond whatever its size: the normalisation folded into the first layer
        # (the same function, rounded differently by about 1e-16), asinh by a multiplication.
        W0, b0 = self._layers[0]
        self._first = (W0 / self._scale[:, None], b0 - (self._mean / self._scale) @ W0)
        self._inv_asinh = 1.0 / np.asarray(self._asinh) if self._asinh else None
        self._one_shape = (model.config.inputs,)

    @classmethod
    def load(cls, path: str | Path, name: str | None = None) -> "GCNetPolicy":
        return cls(load_gcnet(path), name)

    def act(self, obs: np.ndarray) -> np.ndarray:
        if (type(obs) is np.ndarray and obs.shape == self._one_shape and obs.dtype == np.float64
                and math.isfinite(obs @ obs)):  # one finite state, checked in one call (else: the full check)
            return self._act_one(obs)
        obs = check_observation(obs, self.model.config.inputs)
        if obs.ndim == 1:
            return self._act_one(obs)
        h = (expand_inputs(obs, self._asinh) - self._mean) / self._scale
        for W, b in self._layers[:-1]:
            h = self._act(h @ W + b)
        W, b = self._layers[-1]
        z = h @ W + b
        return 0.5 * (1.0 + np.tanh(0.5 * z))  # sigmoid, overflow-free (float64)

    def _act_one(self, x: np.ndarray) -> np.ndarray:
        """``act`` of one checked float64 state."""
        if self._inv_asinh is not None:
            x = np.concatenate((x, np.arcsinh(x * self._inv_asinh)))
        W, b = self._first
        h = self._act(x @ W + b)
        for W, b in self._layers[1:-1]:
            h = self._act(h @ W + b)
        W, b = self._layers[-1]
        # sigmoid, overflow-free, on Python floats: two outputs cost less than four NumPy calls
        return np.array([0.5 * (1.0 + math.tanh(0.5 * z)) for z in (h @ W + b).tolist()])
