"""The G&CNet: an MLP from the relative state to the optimal throttles (paper, section II.C).

Default architecture as in the paper: 3 hidden layers of 100 units, softplus
activations, sigmoid outputs so that u1, u2 lie in [0, 1]. The input
normalisation (mean and scale of the training states) is part of the model and
saved with it. Optionally (``asinh_scales``) the network also sees each state
variable through ``asinh(s / c)``: linear within about ``c`` of the target and
logarithmic beyond, so the last centimetres of a flight, where the optimal
control changes fastest, get as much input range as the first metres.

Files: the shared network format of :mod:`policies.mlp` (``NAME.safetensors``
and ``NAME.json``, with a sigmoid output map); loading reads only tensors and
JSON, never a pickle. :class:`GCNetPolicy` runs the network with the shared
NumPy evaluator (:class:`~policies.mlp.MLPPolicy`), and this module does not import
torch: flying a network needs only NumPy. The torch module that trains it,
:class:`~policies.gcnet_torch.GCNet`, with :func:`save_gcnet` and :func:`load_gcnet`,
is in :mod:`policies.gcnet_torch`; its names are importable from here too, and
import torch only when first used.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quad2d_env.dynamics import STATE_NAMES

from .mlp import (
    ACTIVATION_NAMES,
    MLPConfig,
    MLPNetwork,
    MLPPolicy,
    expand_inputs,
    from_state_dict,
    parse_header,
    read_network,
)
from .model_files import model_files

__all__ = [
    "GCNetConfig",
    "GCNet",
    "GCNetPolicy",
    "save_gcnet",
    "load_gcnet",
    "model_files",
    "ACTIVATIONS",
    "ACTIVATION_NAMES",
    "expand_inputs",
    "add_asinh_features",
    "widen_gcnet",
    "parse_description",
    "GOAL_NAMES",
    "input_names",
]

_TORCH_NAMES = (
    "GCNet",
    "ACTIVATIONS",
    "save_gcnet",
    "load_gcnet",
    "add_asinh_features",
    "add_goal_inputs",
    "widen_gcnet",
)

GOAL_NAMES = ("vx_f", "vz_f")
"""The goal-conditioned G&CNet's two extra inputs: the velocity to arrive with (the dataset's columns)."""


def input_names(config: GCNetConfig) -> tuple[str, ...]:
    """The columns a network with ``config`` reads: the relative state, then :data:`GOAL_NAMES` if it has 8 inputs."""
    if config.inputs == len(STATE_NAMES):
        return tuple(STATE_NAMES)
    if config.inputs == len(STATE_NAMES) + len(GOAL_NAMES):
        return (*STATE_NAMES, *GOAL_NAMES)
    raise ValueError(f"a G&CNet reads the 6 state inputs, or 8 with the goal velocity; this one has {config.inputs}")


def __getattr__(name: str) -> Any:
    # The training side, imported (with torch) only when asked for.
    if name in _TORCH_NAMES:
        from . import gcnet_torch

        return getattr(gcnet_torch, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
        if not self.hidden:
            raise ValueError("GCNetConfig: hidden must be positive layer widths, got ()")
        try:
            mlp = self.mlp_config()  # validates, and gives the normalised widths and scales
        except ValueError as exc:
            raise ValueError(f"GCNetConfig: {exc}") from None
        object.__setattr__(self, "hidden", mlp.hidden)
        object.__setattr__(self, "asinh_scales", mlp.asinh_scales)

    def mlp_config(self) -> MLPConfig:
        """This architecture in the shared network description (:mod:`policies.mlp`): sigmoid output."""
        return MLPConfig(
            self.inputs,
            self.outputs,
            self.hidden,
            self.activation,
            "sigmoid",
            self.asinh_scales,
            metadata=self.metadata,
        )

    @property
    def features(self) -> int:
        """Width of the network's first layer: the inputs, doubled by the asinh features."""
        return self.inputs * (2 if self.asinh_scales else 1)


def parse_description(header: dict) -> GCNetConfig:
    """The architecture recorded in a G&CNet's JSON description (:mod:`policies.mlp`, sigmoid output)."""
    mlp = parse_header(header)  # the shared format, or a shipped quad2d-gcnet v1 file
    if mlp.output != "sigmoid":
        raise ValueError(f"not a quad2d G&CNet description: its output map is {mlp.output!r}, not 'sigmoid'")
    return GCNetConfig(mlp.hidden, mlp.activation, mlp.inputs, mlp.outputs, mlp.asinh_scales, mlp.metadata)


class GCNetPolicy(MLPPolicy):
    """A G&CNet as a policy, evaluated in NumPy (float64) for single states and batches.

    Built from a trained torch :class:`~policies.gcnet_torch.GCNet`, or by :meth:`load`
    from its files without torch. A single state is evaluated folded (see
    :class:`~policies.mlp.MLPPolicy`).
    """

    def __init__(self, model: Any, name: str | None = None) -> None:
        state = {k: v.detach().cpu().double().numpy() for k, v in model.state_dict().items()}
        self._setup(model.config, _state_network(model.config, state), name, model)

    @classmethod
    def from_tensors(cls, config: GCNetConfig, tensors: dict[str, np.ndarray], name: str | None = None) -> GCNetPolicy:
        """The policy of the network with architecture ``config`` and ``state_dict`` ``tensors`` (NumPy)."""
        policy = cls.__new__(cls)
        policy._setup(config, _state_network(config, tensors), name, None)
        return policy

    def _setup(self, config: GCNetConfig, network: MLPNetwork, name: str | None, model: Any) -> None:
        self.config = config
        """The architecture and provenance (``metadata``) of the network."""
        eps = config.metadata.get("eps")
        self.eps: float | None = eps
        """The cost weight of the expert it imitates (from the model's metadata)."""
        self._model = model
        super().__init__(
            network, name or (f"G&CNet(eps={eps:g})" if eps is not None else "G&CNet"), fold_one_state=True
        )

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
    def load(cls, path: str | Path, name: str | None = None) -> GCNetPolicy:
        """The network saved at ``path`` (with or without suffix), read with NumPy alone.

        Raises ``FileNotFoundError`` naming a missing file and ``ValueError`` for a corrupt
        or mismatched one, as :func:`~policies.gcnet_torch.load_gcnet` does.
        """
        network, header, _ = read_network(path, "G&CNet")
        policy = cls.__new__(cls)
        policy._setup(parse_description(header), network, name, None)
        return policy


def _state_network(config: GCNetConfig, state: dict[str, np.ndarray]) -> MLPNetwork:
    """The network of a torch :class:`~policies.gcnet_torch.GCNet`'s ``state_dict`` (NumPy)."""
    return MLPNetwork.from_tensors(config.mlp_config(), from_state_dict(state))
