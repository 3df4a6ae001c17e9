"""The one file format of the project's networks, and the NumPy evaluator that flies them.

Every network (the G&CNet, the policies trained with ``imitation``) is an MLP
from the relative state to the throttles::

    u = output_map(L_n(act(... act(L_1((features(obs) - input_mean) / input_scale)))))

``features`` is the state, followed by ``asinh(state / asinh_scales)`` when the
network has asinh scales. ``output_map`` is ``"sigmoid"`` (into [0, 1], the
G&CNet) or ``"clip"`` to ``[action_low, action_high]`` (the imitation policies:
SB3's ``predict(deterministic=True)`` clips the Gaussian's mean to the action space).

Files (written and checked by :mod:`policies.model_files`: sha256, finiteness):

* ``NAME.safetensors``: ``input_mean``, ``input_scale`` (features,),
  ``layers.{i}.weight`` (out, in) and ``layers.{i}.bias`` (out,) for every linear
  layer in order, optionally ``log_std`` (an imitation policy's Gaussian, not used
  to act);
* ``NAME.json``: ``{"format": "quad2d-mlp", "version": 1, "config": {"inputs",
  "outputs", "hidden", "activation", "asinh_scales", "output", "action_low",
  "action_high"}, "metadata": {...}, "weights_sha256": ...}``; ``metadata`` is the
  provenance (command, seeds, data, metrics).

The reader also takes the two descriptions the shipped files were written in:
``quad2d-gcnet`` v1 (the config holds the metadata; the layers are named as the
torch module's ``state_dict``, ``mlp.{2i}.*``; sigmoid output) and
``quad2d-imitation-mlp`` v1 (no asinh scales; clip output).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .base import Policy, check_observation
from .model_files import read_model, write_model

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "LEGACY_FORMATS",
    "OUTPUT_MAPS",
    "ACTIVATION_NAMES",
    "np_activation",
    "MLPConfig",
    "MLPNetwork",
    "parse_header",
    "canonical_tensors",
    "from_state_dict",
    "expand_inputs",
    "check_tensors",
    "mlp_tensors",
    "read_network",
    "write_network",
    "MLPPolicy",
]

FORMAT = "quad2d-mlp"
FORMAT_VERSION = 1
GCNET_V1 = "quad2d-gcnet"
IMITATION_V1 = "quad2d-imitation-mlp"
LEGACY_FORMATS = (GCNET_V1, IMITATION_V1)
"""Descriptions read for the shipped files, never written."""
OUTPUT_MAPS = ("sigmoid", "clip")
ACTIVATION_NAMES = ("softplus", "relu", "tanh", "elu", "silu")


def np_activation(name: str) -> Callable[[np.ndarray], np.ndarray]:
    """The hidden activation ``name`` on float64 arrays, as torch computes it.

    softplus is log(1 + e^x) without overflow; torch's linear branch above x = 20
    differs from it by < 1e-8.
    """
    activations: dict[str, Callable[[np.ndarray], np.ndarray]] = {
        "softplus": lambda x: np.logaddexp(0.0, x),
        "relu": lambda x: np.maximum(x, 0.0),
        "tanh": np.tanh,
        "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
        "silu": lambda x: x / (1.0 + np.exp(-x)),
    }
    return activations[name]


@dataclass(frozen=True)
class MLPConfig:
    """What a network's description says: architecture, input features, output map, provenance."""

    inputs: int
    outputs: int
    hidden: tuple[int, ...]
    activation: str
    output: str
    """"sigmoid" or "clip" (to ``[action_low, action_high]``)."""
    asinh_scales: tuple[float, ...] = ()
    action_low: tuple[float, ...] = ()
    action_high: tuple[float, ...] = ()
    """The clip bounds, one per output (empty for a sigmoid output)."""
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATION_NAMES:
            raise ValueError(f"unknown activation {self.activation!r}, expected one of {sorted(ACTIVATION_NAMES)}")
        if self.output not in OUTPUT_MAPS:
            raise ValueError(f"unknown output map {self.output!r}, expected one of {list(OUTPUT_MAPS)}")
        if any(int(h) < 1 for h in self.hidden):  # none at all: one linear layer
            raise ValueError(f"hidden must be positive layer widths, got {self.hidden!r}")
        scales = tuple(float(c) for c in self.asinh_scales)
        if scales and (len(scales) != self.inputs or not all(c > 0 and math.isfinite(c) for c in scales)):
            raise ValueError(f"asinh_scales must be empty or {self.inputs} positive numbers, got {scales!r}")
        low, high = tuple(float(v) for v in self.action_low), tuple(float(v) for v in self.action_high)
        if self.output == "clip" and (
            len(low) != self.outputs or len(high) != self.outputs or not all(a <= b for a, b in zip(low, high))
        ):
            raise ValueError("action_low/action_high must be `outputs` numbers with low <= high")
        for name, value in (
            ("hidden", tuple(int(h) for h in self.hidden)),
            ("asinh_scales", scales),
            ("action_low", low),
            ("action_high", high),
        ):
            object.__setattr__(self, name, value)

    @property
    def features(self) -> int:
        """Width of the first layer: the inputs, doubled by the asinh features."""
        return self.inputs * (2 if self.asinh_scales else 1)

    def description(self) -> dict[str, Any]:
        """The JSON description of this config (the weights' sha256 is added on writing)."""
        config = {
            "inputs": self.inputs,
            "outputs": self.outputs,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "asinh_scales": list(self.asinh_scales),
            "output": self.output,
            "action_low": list(self.action_low),
            "action_high": list(self.action_high),
        }
        return {"format": FORMAT, "version": FORMAT_VERSION, "config": config, "metadata": dict(self.metadata)}


def parse_header(header: Mapping[str, Any]) -> MLPConfig:
    """The config of a description in the current format or one of :data:`LEGACY_FORMATS`.

    Raises ``KeyError``/``TypeError``/``ValueError`` for one it cannot read.
    """
    fmt, version = header.get("format"), header.get("version")
    if fmt not in (FORMAT, *LEGACY_FORMATS):
        raise ValueError(f"format {fmt!r} is none of {[FORMAT, *LEGACY_FORMATS]}")
    if version != FORMAT_VERSION:
        raise ValueError(f"version {version!r}, this loader reads {FORMAT_VERSION}")
    cfg = dict(header["config"])
    if fmt == GCNET_V1:
        metadata = cfg.pop("metadata", {})
        cfg.update(output="sigmoid", asinh_scales=cfg.get("asinh_scales", ()))  # absent before the option
    else:
        metadata = header.get("metadata", {})
        cfg.setdefault("output", "clip")  # quad2d-imitation-mlp
    return MLPConfig(**cfg, metadata=dict(metadata))


def canonical_tensors(header: Mapping[str, Any], tensors: Mapping[str, Any]) -> dict[str, Any]:
    """``tensors`` with the current format's names (a ``quad2d-gcnet`` file names layer i ``mlp.{2i}``)."""
    return from_state_dict(tensors) if header.get("format") == GCNET_V1 else dict(tensors)


def from_state_dict(state: Mapping[str, Any]) -> dict[str, Any]:
    """A G&CNet ``state_dict``'s tensors with the current format's names: ``mlp.{2i}.*`` is ``layers.{i}.*``."""
    out = {}
    for key, value in state.items():
        parts = key.split(".")
        out[f"layers.{int(parts[1]) // 2}.{parts[2]}" if parts[0] == "mlp" else key] = value
    return out


def expand_inputs(obs: np.ndarray, asinh_scales: tuple[float, ...]) -> np.ndarray:
    """The network's raw features of ``obs`` (``(..., inputs)``): the state, then its asinh features if any."""
    if not asinh_scales:
        return obs
    return np.concatenate([obs, np.arcsinh(obs / np.asarray(asinh_scales))], axis=-1)


def _expected_shapes(config: MLPConfig) -> dict[str, tuple[int, ...]]:
    widths = (config.features, *config.hidden, config.outputs)
    expected: dict[str, tuple[int, ...]] = {"input_mean": (config.features,), "input_scale": (config.features,)}
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        expected[f"layers.{i}.weight"], expected[f"layers.{i}.bias"] = (b, a), (b,)
    return expected


def check_tensors(config: MLPConfig, tensors: Mapping[str, Any], source: str) -> None:
    """Refuse tensors (current names) whose names or shapes are not those of ``config``'s network."""
    expected = _expected_shapes(config)
    found = {k: tuple(np.shape(v)) for k, v in tensors.items() if k != "log_std"}
    if found != expected:
        wrong = sorted(set(found) ^ set(expected)) or sorted(k for k in found if found[k] != expected[k])
        raise ValueError(
            f"{source}: the weights do not match the architecture in the description: {', '.join(wrong)} differ"
        )
    bad = sorted(k for k, v in tensors.items() if not np.all(np.isfinite(np.asarray(v))))
    if bad:
        raise ValueError(f"{source}: non-finite weights in {bad}")
    if not np.all(np.asarray(tensors["input_scale"]) > 0):
        raise ValueError(f"{source}: input_scale must be positive")


@dataclass(frozen=True)
class MLPNetwork:
    """A network ready to evaluate: its config and float64 arrays."""

    config: MLPConfig
    mean: np.ndarray
    scale: np.ndarray
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    """(weight (in, out), bias (out,)) per linear layer, for row-vector products ``x @ W + b``."""

    @classmethod
    def from_tensors(cls, config: MLPConfig, tensors: Mapping[str, Any]) -> MLPNetwork:
        """The network of ``tensors`` (current names, NumPy arrays of any float dtype)."""
        n = len(config.hidden) + 1
        # Transposed once, and copied so that BLAS sees the same contiguous layout on every load.
        layers = tuple(
            (
                np.asarray(tensors[f"layers.{i}.weight"], np.float64).T.copy(),
                np.asarray(tensors[f"layers.{i}.bias"], np.float64),
            )
            for i in range(n)
        )
        return cls(
            config,
            np.asarray(tensors["input_mean"], np.float64),
            np.asarray(tensors["input_scale"], np.float64),
            layers,
        )


def read_network(path: str | Path, kind: str = "network") -> tuple[MLPNetwork, dict, dict[str, np.ndarray]]:
    """(network, raw description, tensors with current names) of the model at prefix ``path``, checked.

    Raises ``FileNotFoundError`` naming a missing file and ``ValueError`` naming a
    corrupt one (``kind`` says what it is): unreadable, not matching its sha256,
    non-finite, or not matching its description.
    """
    from safetensors.numpy import load_file

    config, header, raw, weights, meta = read_model(path, kind, parse_header, load_file)
    tensors = canonical_tensors(header, raw)
    check_tensors(config, tensors, f"{kind} weights {weights} (described in {meta})")
    return MLPNetwork.from_tensors(config, tensors), header, tensors


def write_network(
    path: str | Path, config: MLPConfig, tensors: Mapping[str, np.ndarray], default: Callable[[Any], Any] | None = None
) -> tuple[Path, Path]:
    """Write ``tensors`` (current names, NumPy, stored in their own dtypes) and ``config``'s description."""
    from safetensors.numpy import save_file

    check_tensors(config, tensors, f"write_network({path})")
    arrays = {k: np.ascontiguousarray(v) for k, v in tensors.items()}
    return write_model(path, lambda f: save_file(arrays, f), config.description(), default=default)


class MLPPolicy(Policy):
    """A network as a policy, evaluated in NumPy float64: ``act((inputs,))``, ``act((n, inputs))``.

    ``fold_one_state`` evaluates a single state with the normalisation folded into
    the first layer and the output map on Python floats: the same function in
    fewer NumPy calls (each costs about a microsecond whatever its size), rounded
    differently by about 1e-16. Without it a single state goes the batch's way.
    """

    def __init__(self, network: MLPNetwork, name: str, fold_one_state: bool = False) -> None:
        config = network.config
        self.network = network
        self.name = name
        self._mean, self._scale, self._layers = network.mean, network.scale, list(network.layers)
        self._act = np_activation(config.activation)
        self._asinh = config.asinh_scales
        self._sigmoid = config.output == "sigmoid"
        self._low, self._high = np.asarray(config.action_low), np.asarray(config.action_high)
        self._one_shape = (config.inputs,)
        self._fold = fold_one_state
        W0, b0 = self._layers[0]
        self._first = (W0 / self._scale[:, None], b0 - (self._mean / self._scale) @ W0)
        self._inv_asinh = 1.0 / np.asarray(self._asinh) if self._asinh else None

    def act(self, obs: np.ndarray) -> np.ndarray:
        if (
            type(obs) is np.ndarray
            and obs.shape == self._one_shape
            and obs.dtype == np.float64
            and math.isfinite(obs @ obs)
        ):  # one finite state, checked in one call (else: the full check)
            return self._act_one(obs) if self._fold else self._forward(obs)
        obs = check_observation(obs, self.network.config.inputs)
        return self._act_one(obs) if self._fold and obs.ndim == 1 else self._forward(obs)

    def _forward(self, obs: np.ndarray) -> np.ndarray:
        h = (expand_inputs(obs, self._asinh) - self._mean) / self._scale
        for W, b in self._layers[:-1]:
            h = self._act(h @ W + b)
        W, b = self._layers[-1]
        z = h @ W + b
        if self._sigmoid:
            return 0.5 * (1.0 + np.tanh(0.5 * z))  # overflow-free in float64
        return np.clip(z, self._low, self._high)

    def _act_one(self, x: np.ndarray) -> np.ndarray:
        """``act`` of one checked float64 state, folded (see the class docstring)."""
        if self._inv_asinh is not None:
            x = np.concatenate((x, np.arcsinh(x * self._inv_asinh)))
        W, b = self._first
        h = self._act(x @ W + b)
        for W, b in self._layers[1:-1]:
            h = self._act(h @ W + b)
        W, b = self._layers[-1]
        z = (h @ W + b).tolist()
        if self._sigmoid:  # two outputs on Python floats cost less than four NumPy calls
            return np.array([0.5 * (1.0 + math.tanh(0.5 * v)) for v in z])
        return np.array([min(max(v, lo), hi) for v, lo, hi in zip(z, self._low.tolist(), self._high.tolist())])


def mlp_tensors(
    layers: Sequence[tuple[np.ndarray, np.ndarray]], mean: np.ndarray, scale: np.ndarray
) -> dict[str, np.ndarray]:
    """The current format's tensors of ``layers`` ((weight (out, in), bias) pairs) and the normalisation."""
    tensors = {"input_mean": np.asarray(mean), "input_scale": np.asarray(scale)}
    for i, (w, b) in enumerate(layers):
        tensors[f"layers.{i}.weight"], tensors[f"layers.{i}.bias"] = np.asarray(w), np.asarray(b)
    return tensors
