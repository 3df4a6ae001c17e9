"""Policies trained with the `imitation` library (BC, DAgger), loaded without imitation or pickle.

imitation trains a Stable-Baselines3 ``ActorCriticPolicy``; pickling that object
ties the file to the SB3/gymnasium versions of the imitation install
(imitation 1.0.1 pins SB3 2.2.1 and gymnasium 0.29), while the leaderboard runs
in the modern one. So ``train.imitation_il`` exports only the deterministic
mean-action network (input standardisation, ``mlp_extractor.policy_net``,
``action_net``) as:

* ``NAME.safetensors``: ``input_mean``, ``input_scale`` (6,), ``layers.{i}.weight``
  (out, in) and ``layers.{i}.bias`` (out,) for every linear layer in order, and
  optionally ``log_std`` (the Gaussian's learned log standard deviation, not used
  to act);
* ``NAME.json``: ``{"format": "quad2d-imitation-mlp", "version": 1, "config": {...}, "weights_sha256": ...,
  "metadata": {...}}`` with the activation and layer widths, and the provenance
  (algorithm, command, seeds, samples, expert queries).

:class:`ImitationPolicy` evaluates that network in NumPy (float64) and clips the
action to the action space [0, 1], as SB3's ``predict(deterministic=True)`` does.
This module needs only NumPy and safetensors.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .base import Policy, check_observation
from .model_files import model_files, read_model, write_model

__all__ = ["FORMAT", "FORMAT_VERSION", "ACTIVATIONS", "ImitationPolicy", "save_mlp_policy", "load_mlp_policy",
           "model_files"]

FORMAT = "quad2d-imitation-mlp"
FORMAT_VERSION = 1

ACTIVATIONS = {
    # log(1 + e^x) without overflow: torch.nn.Softplus (beta 1; its linear branch above 20
    # differs from this by < 1e-8).
    "softplus": lambda x: np.logaddexp(0.0, x),
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
}


def _check_network(layers: Sequence[tuple[np.ndarray, np.ndarray]], mean: np.ndarray, scale: np.ndarray,
                   inputs: int, outputs: int, hidden: Sequence[int] | None, source: str) -> None:
    widths = [inputs, *(hidden if hidden is not None else [w.shape[0] for w, _ in layers[:-1]]), outputs]
    if len(layers) != len(widths) - 1:
        raise ValueError(f"{source}: {len(layers)} linear layers, but the widths {widths} need {len(widths) - 1}")
    for i, ((w, b), a, o) in enumerate(zip(layers, widths[:-1], widths[1:])):
        if w.shape != (o, a) or b.shape != (o,):
            raise ValueError(f"{source}: layer {i} has weight {w.shape} and bias {b.shape}, expected ({o}, {a}) "
                             f"and ({o},)")
    if mean.shape != (inputs,) or scale.shape != (inputs,):
        raise ValueError(f"{source}: input_mean {mean.shape} and input_scale {scale.shape} must be ({inputs},)")
    arrays = [mean, scale, *(a for layer in layers for a in layer)]
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise ValueError(f"{source}: non-finite weights")
    if not np.all(scale > 0):
        raise ValueError(f"{source}: input_scale must be positive")


def save_mlp_policy(path: str | Path, layers: Sequence[tuple[np.ndarray, np.ndarray]], input_mean: np.ndarray,
                    input_scale: np.ndarray, activation: str = "softplus", metadata: Mapping[str, Any] | None = None,
                    log_std: np.ndarray | None = None) -> tuple[Path, Path]:
    """Write ``path.safetensors`` and ``path.json`` (see the module docstring); returns both paths.

    ``layers`` are ``(weight (out, in), bias (out,))`` pairs, the last one the action
    layer; hidden layers are followed by ``activation``, the last one by nothing.
    """
    from safetensors.numpy import save_file

    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    layers = [(np.asarray(w, dtype=np.float32), np.asarray(b, dtype=np.float32)) for w, b in layers]
    mean, scale = np.asarray(input_mean, dtype=np.float32), np.asarray(input_scale, dtype=np.float32)
    if not layers:
        raise ValueError("a policy needs at least one linear layer")
    inputs, outputs = layers[0][0].shape[1], layers[-1][0].shape[0]
    _check_network(layers, mean, scale, inputs, outputs, None, "save_mlp_policy")
    tensors = {"input_mean": mean, "input_scale": scale}
    for i, (w, b) in enumerate(layers):
        tensors[f"layers.{i}.weight"], tensors[f"layers.{i}.bias"] = np.ascontiguousarray(w), b
    if log_std is not None:
        tensors["log_std"] = np.asarray(log_std, dtype=np.float32).reshape(outputs)
    config = {"inputs": int(inputs), "outputs": int(outputs), "hidden": [int(w.shape[0]) for w, _ in layers[:-1]],
              "activation": activation, "action_low": [0.0] * outputs, "action_high": [1.0] * outputs}
    header = {"format": FORMAT, "version": FORMAT_VERSION, "config": config, "metadata": dict(metadata or {})}
    return write_model(path, lambda f: save_file(tensors, f), header, default=_json_default)


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} to the model description")


def load_mlp_policy(path: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The description (parsed JSON) and the tensors of the model at ``path``, validated.

    Raises ``FileNotFoundError`` naming a missing file and ``ValueError`` for a
    corrupt file or tensors that do not match the description.
    """
    from safetensors.numpy import load_file

    def parse(header: dict) -> tuple[int, int, list[int]]:
        if header.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} description")
        if header.get("version") != FORMAT_VERSION:
            raise ValueError(f"version {header.get('version')!r}, this loader reads {FORMAT_VERSION}")
        config = header["config"]
        inputs, outputs = int(config["inputs"]), int(config["outputs"])
        hidden = [int(h) for h in config["hidden"]]
        if config["activation"] not in ACTIVATIONS:
            raise ValueError(f"unknown activation {config['activation']!r}")
        low = np.asarray(config["action_low"], dtype=float)
        high = np.asarray(config["action_high"], dtype=float)
        if low.shape != (outputs,) or high.shape != (outputs,) or not np.all(low <= high):
            raise ValueError("action_low/action_high must be `outputs` numbers with low <= high")
        return inputs, outputs, hidden

    (inputs, outputs, hidden), header, tensors, weights, meta = read_model(path, "imitation policy", parse,
                                                                           load_file)
    expected = {"input_mean", "input_scale", *(f"layers.{i}.{p}" for i in range(len(hidden) + 1)
                                             for p in ("weight", "bias"))}
    found = set(tensors) - {"log_std"}
    if found != expected:
        raise ValueError(f"imitation policy weights {weights} hold {sorted(found)}, expected {sorted(expected)} "
                         f"for the architecture in {meta}")
    layers = [(tensors[f"layers.{i}.weight"], tensors[f"layers.{i}.bias"]) for i in range(len(hidden) + 1)]
    _check_network(layers, tensors["input_mean"], tensors["input_scale"], inputs, outputs, hidden, str(weights))
    return header, tensors


class ImitationPolicy(Policy):
    """An exported imitation (BC/DAgger) policy: ``act((6,)) -> (2,)``, ``act((n, 6)) -> (n, 2)``.

    Deterministic (the Gaussian's mean), evaluated in NumPy float64, clipped to the
    action space. Build it with :meth:`load`.
    """

    def __init__(self, header: Mapping[str, Any], tensors: Mapping[str, np.ndarray], name: str | None = None) -> None:
        config, self.metadata = dict(header["config"]), dict(header.get("metadata", {}))
        self.config = config
        self.eps: float | None = self.metadata.get("eps")
        """The cost weight of the expert it imitates (from the metadata), or None."""
        self.name = name or self.metadata.get("name") or "imitation"
        self._mean = np.asarray(tensors["input_mean"], dtype=np.float64)
        self._scale = np.asarray(tensors["input_scale"], dtype=np.float64)
        n = len(config["hidden"]) + 1
        # Stored (out, in) like torch.nn.Linear; transposed once for row-vector products.
        self._layers = [(np.asarray(tensors[f"layers.{i}.weight"], dtype=np.float64).T.copy(),
                         np.asarray(tensors[f"layers.{i}.bias"], dtype=np.float64)) for i in range(n)]
        self._act = ACTIVATIONS[config["activation"]]
        self._low = np.asarray(config["action_low"], dtype=np.float64)
        self._high = np.asarray(config["action_high"], dtype=np.float64)
        self._inputs = int(config["inputs"])

    @classmethod
    def load(cls, path: str | Path, name: str | None = None) -> "ImitationPolicy":
        """The policy at prefix ``path`` (``.json`` + ``.safetensors``); see :func:`load_mlp_policy`."""
        header, tensors = load_mlp_policy(path)
        return cls(header, tensors, name)

    def act(self, obs: np.ndarray) -> np.ndarray:
        h = (check_observation(obs, self._inputs) - self._mean) / self._scale
        for W, b in self._layers[:-1]:
            h = self._act(h @ W + b)
        W, b = self._layers[-1]
        return np.clip(h @ W + b, self._low, self._high)
