"""What ``python -m train.ppo_batched`` ships: its deterministic actor in the project's network format.

The actor is an MLP from the relative state to the two throttles' logits; its deterministic
action is ``sigmoid(mean)`` and its input normalisation the run's running observation
statistics, so it is exactly a :mod:`policies.mlp` network with the ``"sigmoid"`` output
(``NAME.json`` + ``NAME.safetensors``, read with NumPy and safetensors only, no torch).
The description's ``metadata`` says ``"algo": "ppo_batched"``, the ``eps`` of the cost it was
trained on (the env's ``power_weight``: the expert the leaderboard measures its gap against)
and the run's provenance; the Gaussian's ``log_std`` is stored beside the layers, not used to act.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .mlp import MLPConfig, MLPNetwork, MLPPolicy, mlp_tensors, read_network, write_network

__all__ = ["ALGO", "POLICY_NAME", "BatchedPPOPolicy", "save_batched_policy", "load_batched_policy"]

ALGO = "ppo_batched"
"""The ``algo`` of the description's metadata (and of a run's ``summary.json``)."""
POLICY_NAME = "policy"
"""The model prefix inside a run folder: ``OUT/policy.json`` and ``OUT/policy.safetensors``."""


class BatchedPPOPolicy(MLPPolicy):
    """A batched PPO actor flown deterministically: ``act((6,))`` or ``act((n, 6))`` -> throttles in [0, 1].

    ``eps``: the power weight of the cost it was trained on, read by the leaderboard for its
    optimality gap (the expert of that eps), as a G&CNet's is.
    """

    def __init__(self, network: MLPNetwork, name: str) -> None:
        super().__init__(network, name)
        eps = network.config.metadata.get("eps")
        self.eps = None if eps is None else float(eps)
        self.log_std: np.ndarray | None = None

    @classmethod
    def from_arrays(
        cls,
        layers: Sequence[tuple[np.ndarray, np.ndarray]],
        obs_mean: np.ndarray,
        obs_std: np.ndarray,
        activation: str,
        metadata: Mapping[str, Any],
        name: str = "PPO-batched",
    ) -> BatchedPPOPolicy:
        """The policy of ``layers`` ((weight (out, in), bias) pairs, the last the logits) in float32, as saved."""
        tensors = _tensors(layers, obs_mean, obs_std)
        return cls(MLPNetwork.from_tensors(_config(tensors, activation, metadata), tensors), name)


def _tensors(
    layers: Sequence[tuple[np.ndarray, np.ndarray]], obs_mean: np.ndarray, obs_std: np.ndarray
) -> dict[str, np.ndarray]:
    f32 = [(np.asarray(w, np.float32), np.asarray(b, np.float32)) for w, b in layers]
    return mlp_tensors(f32, np.asarray(obs_mean, np.float32), np.asarray(obs_std, np.float32))


def _config(tensors: Mapping[str, np.ndarray], activation: str, metadata: Mapping[str, Any]) -> MLPConfig:
    n = sum(1 for k in tensors if k.endswith(".weight"))
    hidden = tuple(int(tensors[f"layers.{i}.weight"].shape[0]) for i in range(n - 1))
    return MLPConfig(6, 2, hidden, activation, "sigmoid", metadata={"algo": ALGO, **dict(metadata)})


def save_batched_policy(
    path: str | Path,
    layers: Sequence[tuple[np.ndarray, np.ndarray]],
    obs_mean: np.ndarray,
    obs_std: np.ndarray,
    activation: str,
    metadata: Mapping[str, Any],
    log_std: np.ndarray | None = None,
) -> tuple[Path, Path]:
    """Write ``path.safetensors`` and ``path.json`` (float32, as trained); returns both paths."""
    tensors = _tensors(layers, obs_mean, obs_std)
    if log_std is not None:
        tensors["log_std"] = np.asarray(log_std, np.float32).reshape(2)
    return write_network(path, _config(tensors, activation, metadata), tensors)


def load_batched_policy(path: str | Path, name: str = "PPO-batched") -> BatchedPPOPolicy:
    """The policy at model prefix ``path`` (a run folder is read at ``path/policy``).

    Raises ``FileNotFoundError`` for missing files and ``ValueError`` for a network that is not
    a batched PPO actor (another ``algo`` in its metadata, or not a sigmoid output of 6 inputs).
    """
    path = Path(path)
    if path.is_dir():
        path = path / POLICY_NAME
    network, _, tensors = read_network(path, "batched PPO policy")
    config = network.config
    if config.metadata.get("algo") != ALGO or config.output != "sigmoid" or (config.inputs, config.outputs) != (6, 2):
        raise ValueError(f"{path}: not a batched PPO actor (metadata algo {config.metadata.get('algo')!r})")
    policy = BatchedPPOPolicy(network, name)
    if "log_std" in tensors:
        policy.log_std = np.asarray(tensors["log_std"], np.float64)
    return policy
