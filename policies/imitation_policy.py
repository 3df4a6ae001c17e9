"""Policies trained with the `imitation` library (BC, DAgger), loaded without imitation or pickle.

imitation trains a Stable-Baselines3 ``ActorCriticPolicy``; pickling that object
ties the file to the SB3/gymnasium versions of the imitation install
(imitation 1.0.1 pins SB3 2.2.1 and gymnasium 0.29), while the leaderboard runs
in the modern one. So ``train.imitation_il`` exports only the deterministic
mean-action network (input standardisation, ``mlp_extractor.policy_net``,
``action_net``) in the shared network format of :mod:`policies.mlp`, with the
output map ``"clip"`` to the action space [0, 1], as SB3's
``predict(deterministic=True)`` clips the Gaussian's mean, and the Gaussian's
learned ``log_std`` stored beside it (not used to act). The JSON's ``metadata``
holds the provenance (algorithm, command, seeds, samples, expert queries).

:class:`ImitationPolicy` evaluates that network with the shared NumPy evaluator
(float64). This module needs only NumPy and safetensors.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .mlp import (
    FORMAT,
    FORMAT_VERSION,
    MLPConfig,
    MLPNetwork,
    MLPPolicy,
    canonical_tensors,
    mlp_tensors,
    np_activation,
    parse_header,
    read_network,
    write_network,
)
from .model_files import model_files

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "ACTIVATIONS",
    "ImitationPolicy",
    "save_mlp_policy",
    "load_mlp_policy",
    "model_files",
]

ACTIVATIONS = {name: np_activation(name) for name in ("softplus", "relu", "tanh")}
"""The hidden activations an exported SB3 policy may have (those ``train.imitation_il`` can export)."""


def save_mlp_policy(
    path: str | Path,
    layers: Sequence[tuple[np.ndarray, np.ndarray]],
    input_mean: np.ndarray,
    input_scale: np.ndarray,
    activation: str = "softplus",
    metadata: Mapping[str, Any] | None = None,
    log_std: np.ndarray | None = None,
) -> tuple[Path, Path]:
    """Write ``path.safetensors`` and ``path.json`` (see the module docstring); returns both paths.

    ``layers`` are ``(weight (out, in), bias (out,))`` pairs, the last one the action
    layer; hidden layers are followed by ``activation``, the last one by nothing.
    Everything is stored in float32, the precision it was trained in.
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    if not layers:
        raise ValueError("a policy needs at least one linear layer")
    f32 = [(np.asarray(w, dtype=np.float32), np.asarray(b, dtype=np.float32)) for w, b in layers]
    tensors = mlp_tensors(f32, np.asarray(input_mean, dtype=np.float32), np.asarray(input_scale, dtype=np.float32))
    inputs, outputs = f32[0][0].shape[1], f32[-1][0].shape[0]
    if log_std is not None:
        tensors["log_std"] = np.asarray(log_std, dtype=np.float32).reshape(outputs)
    config = MLPConfig(
        int(inputs),
        int(outputs),
        tuple(int(w.shape[0]) for w, _ in f32[:-1]),
        activation,
        "clip",
        action_low=(0.0,) * outputs,
        action_high=(1.0,) * outputs,
        metadata=dict(metadata or {}),
    )
    return write_network(path, config, tensors, default=_json_default)


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} to the model description")


def load_mlp_policy(path: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The description (parsed JSON) and the tensors (the current format's names) of the policy at ``path``.

    Raises ``FileNotFoundError`` naming a missing file and ``ValueError`` for a
    corrupt file, tensors that do not match the description, or a network whose
    output map is not a clip (a G&CNet).
    """
    network, header, tensors = read_network(path, "imitation policy")
    _require_clip(network.config, path)
    return header, tensors


def _require_clip(config: MLPConfig, path: Any) -> None:
    if config.output != "clip":
        raise ValueError(f"{path}: not an imitation policy, its output map is {config.output!r}, not 'clip'")


class ImitationPolicy(MLPPolicy):
    """An exported imitation (BC/DAgger) policy: ``act((6,)) -> (2,)``, ``act((n, 6)) -> (n, 2)``.

    Deterministic (the Gaussian's mean), evaluated in NumPy float64, clipped to the
    action space; a single state is evaluated as a batch is. Build it with :meth:`load`.
    """

    def __init__(self, header: Mapping[str, Any], tensors: Mapping[str, np.ndarray], name: str | None = None) -> None:
        mlp = parse_header(header)
        _require_clip(mlp, "ImitationPolicy")
        self.config = dict(header["config"])
        self.metadata = mlp.metadata
        self.eps: float | None = self.metadata.get("eps")
        """The cost weight of the expert it imitates (from the metadata), or None."""
        network = MLPNetwork.from_tensors(mlp, canonical_tensors(header, tensors))
        super().__init__(network, name or self.metadata.get("name") or "imitation")

    @classmethod
    def load(cls, path: str | Path, name: str | None = None) -> ImitationPolicy:
        """The policy at prefix ``path`` (``.json`` + ``.safetensors``); see :func:`load_mlp_policy`."""
        header, tensors = load_mlp_policy(path)
        return cls(header, tensors, name)
