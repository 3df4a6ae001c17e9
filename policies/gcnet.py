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
:class:`GCNetPolicy` runs the network in NumPy, and this module does not import
torch: flying a network needs only NumPy. The torch module that trains it,
:class:`~policies.gcnet_torch.GCNet`, with :func:`save_gcnet` and :func:`load_gcnet`,
is in :mod:`policies.gcnet_torch`; its names are importable from here too, and
import torch only when first used.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .base import Policy, check_observation
from .model_files import model_files, read_model

__all__ = ["GCNetConfig", "GCNet", "GCNetPolicy", "save_gcnet", "load_gcnet", "model_files", "ACTIVATIONS",
           "ACTIVATION_NAMES", "expand_inputs", "add_asinh_features", "widen_gcnet", "parse_description"]

ACTIVATION_NAMES = ("softplus", "relu", "tanh", "elu", "silu")
FORMAT_VERSION = 1
DESCRIPTION_FORMAT = "quad2d-gcnet"
_TORCH_NAMES = ("GCNet", "ACTIVATIONS", "save_gcnet", "load_gcnet", "add_asinh_features", "widen_gcnet")


def __getattr__(name: str) -> Any:
    # The training side, imported (with torch) only when asked for.
    if name in _TORCH_NAMES:
        from . import gcnet_torch

        return getattr(gcnet_torch, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
        if self.activation not in ACTIVATION_NAMES:
            raise ValueError(f"GCNetConfig.activation must be one of {sorted(ACTIVATION_NAMES)}, "
                             f"got {self.activation!r}")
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


def expand_inputs(obs: np.ndarray, asinh_scales: tuple[float, ...]) -> np.ndarray:
    """The network's raw features of ``obs`` (``(..., inputs)``): the state, then its asinh features if any."""
    if not asinh_scales:
        return obs
    return np.concatenate([obs, np.arcsinh(obs / np.asarray(asinh_scales))], axis=-1)


def parse_description(header: dict) -> GCNetConfig:
    """The architecture recorded in a G&CNet's JSON description."""
    if header.get("format") != DESCRIPTION_FORMAT:
        raise ValueError("not a quad2d G&CNet description")
    cfg = dict(header["config"])
    cfg["hidden"] = tuple(cfg["hidden"])
    cfg["asinh_scales"] = tuple(cfg.get("asinh_scales", ()))  # absent in models saved before the option
    return GCNetConfig(**cfg)


def _layers(tensors: dict[str, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W as in x @ W, b) of each linear layer of a G&CNet ``state_dict``, in order."""
    index = sorted(int(k.split(".")[1]) for k in tensors if k.startswith("mlp.") and k.endswith(".weight"))
    return [(np.asarray(tensors[f"mlp.{i}.weight"], np.float64).T.copy(),
             np.asarray(tensors[f"mlp.{i}.bias"], np.float64).copy()) for i in index]


class GCNetPolicy(Policy):
    """A G&CNet as a policy, evaluated in NumPy (float64) for single states and batches.

    Built from a trained torch :class:`~policies.gcnet_torch.GCNet`, or by :meth:`load`
    from its files without torch.
    """

    def __init__(self, model: Any, name: str | None = None) -> None:
        state = {k: v.detach().cpu().double().numpy() for k, v in model.state_dict().items()}
        self._setup(model.config, state, name)
        self._model = model

    @classmethod
    def from_tensors(cls, config: GCNetConfig, tensors: dict[str, np.ndarray], name: str | None = None
                     ) -> "GCNetPolicy":
        """The policy of the network with architecture ``config`` and ``state_dict`` ``tensors`` (NumPy)."""
        policy = cls.__new__(cls)
        policy._setup(config, tensors, name)
        policy._model = None
        return policy

    def _setup(self, config: GCNetConfig, tensors: dict[str, np.ndarray], name: str | None) -> None:
        self.config = config
        """The architecture and provenance (``metadata``) of the network."""
        eps = config.metadata.get("eps")
        self.eps: float | None = eps
        """The cost weight of the expert it imitates (from the model's metadata)."""
        self.name = name or (f"G&CNet(eps={eps:g})" if eps is not None else "G&CNet")
        self._mean = np.asarray(tensors["input_mean"], np.float64)
        self._scale = np.asarray(tensors["input_scale"], np.float64)
        self._layers = _layers(tensors)
        self._act = _np_activation(config.activation)
        self._asinh = config.asinh_scales
        # The single-state path (a controller's call) makes as few NumPy calls as it can, each costing
        # about a microsecond whatever its size: the normalisation folded into the first layer
        # (the same function, rounded differently by about 1e-16), asinh by a multiplication.
        W0, b0 = self._layers[0]
        self._first = (W0 / self._scale[:, None], b0 - (self._mean / self._scale) @ W0)
        self._inv_asinh = 1.0 / np.asarray(self._asinh) if self._asinh else None
        self._one_shape = (config.inputs,)

    @property
    def model(self) -> Any:
        """The torch :class:`~policies.gcnet_torch.GCNet` of this policy (built, with torch, when first asked for)."""
        if self._model is None:
            import torch

            from .gcnet_torch import GCNet

            model = GCNet(self.config)
            linear = [m for m in model.mlp if isinstance(m, torch.nn.Linear)]
            with torch.no_grad():
                model.input_mean.copy_(torch.from_numpy(self._mean))
                model.input_scale.copy_(torch.from_numpy(self._scale))
                for lin, (W, b) in zip(linear, self._layers):
                    lin.weight.copy_(torch.from_numpy(W.T))
                    lin.bias.copy_(torch.from_numpy(b))
            self._model = model.eval()
        return self._model

    @classmethod
    def load(cls, path: str | Path, name: str | None = None) -> "GCNetPolicy":
        """The network saved at ``path`` (with or without suffix), read with NumPy alone.

        Raises ``FileNotFoundError`` naming a missing file and ``ValueError`` for a corrupt
        or mismatched one, as :func:`~policies.gcnet_torch.load_gcnet` does.
        """
        from safetensors.numpy import load_file

        config, _, tensors, weights, meta = read_model(path, "G&CNet", parse_description, load_file)
        _check_shapes(config, tensors, weights, meta)
        return cls.from_tensors(config, tensors, name)

    def act(self, obs: np.ndarray) -> np.ndarray:
        if (type(obs) is np.ndarray and obs.shape == self._one_shape and obs.dtype == np.float64
                and math.isfinite(obs @ obs)):  # one finite state, checked in one call (else: the full check)
            return self._act_one(obs)
        obs = check_observation(obs, self.config.inputs)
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


def _check_shapes(config: GCNetConfig, tensors: dict[str, np.ndarray], weights: Path, meta: Path) -> None:
    """Refuse weights whose names or shapes are not those of ``config``'s network (as torch's strict load does)."""
    widths = (config.features, *config.hidden, config.outputs)
    expected = {"input_mean": (config.features,), "input_scale": (config.features,)}
    for layer, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        expected[f"mlp.{2 * layer}.weight"] = (b, a)
        expected[f"mlp.{2 * layer}.bias"] = (b,)
    found = {k: tuple(np.shape(v)) for k, v in tensors.items()}
    if found != expected:
        wrong = sorted(set(found) ^ set(expected)) or sorted(k for k in found if found[k] != expected[k])
        raise ValueError(f"G&CNet weights {weights} do not match the architecture in {meta}: "
                         f"{', '.join(wrong)} differ")
