"""What an on-board export reads of a model (:mod:`policies.export`): the network, its inputs and its output map.

:func:`load_network` loads a model through its own loader (so every check of the model files
applies) and keeps what the C (:mod:`policies.export_c`) and the ONNX graph
(:mod:`policies.export`) are written from: the MLP, the input features and normalisation,
the names of the inputs and the output map.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quad2d_env.dynamics import STATE_NAMES

from .base import Policy
from .mlp import parse_header
from .model_files import HASH_KEY, model_files, read_description

__all__ = ["REALS", "ACTIVATIONS", "INPUT_MEANINGS", "Network", "load_network", "c_name"]

STATE_DIM, OUTPUT_DIM = len(STATE_NAMES), 2
REALS = ("float", "double")
"""The arithmetic an export computes in (``--real``)."""
ACTIVATIONS = ("softplus", "relu", "tanh", "elu", "silu")
"""The hidden activations both exports write."""
MIN_INPUT_LIMIT = 2.0**20
"""The smallest :attr:`Network.input_limit` the export accepts (about 1e6, far past any state): below it the
clamp would change the throttles of real states, so such a network (weights near 1e30) is refused."""
# What each input the network format names is, for the generated comments (SI units; t: the target, or the
# waypoint of a goal-conditioned network). A name missing here is written as it is.
INPUT_MEANINGS = {
    "x": "x - x_t, m",
    "z": "z - z_t, m",
    "vx": "v_x, m/s",
    "vz": "v_z, m/s",
    "theta": "pitch theta, rad",
    "q": "pitch rate q, rad/s",
    "vx_f": "v_x to arrive with at the target, m/s",
    "vz_f": "v_z to arrive with at the target, m/s",
}


@dataclass(frozen=True)
class Network:
    """What an export needs of a model: the MLP, its input features and normalisation, its output map."""

    source: Path
    """The model's description (``.json``); errors and generated comments name it."""
    kind: str
    """"G&CNet" or "imitation policy"."""
    input_names: tuple[str, ...]
    """The network's inputs in order, as its description names them (:func:`policies.gcnet.input_names`)."""
    weights_sha256: str
    activation: str
    asinh_scales: tuple[float, ...]
    """Empty, or one scale per input: the features are then the inputs and asinh(input / scale)."""
    mean: np.ndarray
    scale: np.ndarray
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    """(weight (out, in), bias (out,)) per linear layer; hidden layers are followed by ``activation``."""
    output: str
    """"sigmoid" (G&CNet) or "clip" to [low, high] (imitation policy)."""
    low: tuple[float, ...]
    high: tuple[float, ...]
    policy: Policy
    """The model's NumPy (float64) path, the reference every export is checked against."""

    @property
    def inputs(self) -> int:
        """How many numbers one forward reads."""
        return len(self.input_names)

    @property
    def reads_state(self) -> bool:
        """Whether the inputs are the relative state alone (the interface of every network before goal inputs)."""
        return self.input_names == STATE_NAMES

    @property
    def features(self) -> int:
        return len(self.mean)

    @property
    def widths(self) -> list[int]:
        return [self.features, *(w.shape[0] for w, _ in self.layers)]

    @property
    def macs(self) -> int:
        """Multiply-accumulates of one forward (the linear layers; the normalisation is 2 per feature more)."""
        return int(sum(w.size for w, _ in self.layers))

    @property
    def parameters(self) -> int:
        return int(sum(w.size + b.size for w, b in self.layers))

    @property
    def constants(self) -> int:
        """Floats the C source stores: weights, biases, normalisation and asinh scales."""
        return self.parameters + 2 * self.features + len(self.asinh_scales)

    @property
    def work_floats(self) -> int:
        """Floats of the C forward's working memory: two buffers of the widest layer."""
        return 2 * max(self.widths)

    @property
    def transcendentals(self) -> int:
        """Calls into libm per forward: asinh features, hidden activations (but relu), sigmoid outputs."""
        hidden = 0 if self.activation == "relu" else sum(w.shape[0] for w, _ in self.layers[:-1])
        return len(self.asinh_scales) + hidden + (OUTPUT_DIM if self.output == "sigmoid" else 0)

    def magnitude_bound(self, limit: float) -> float:
        """An upper bound on |every number| the forward computes when no input is past ``limit`` in magnitude.

        Interval arithmetic on magnitudes, in float64: a feature is at most ``limit`` (or its asinh
        feature, asinh(limit / scale)); normalised, (|feature| + |mean|) / scale; every partial sum of
        a layer at most sum |w| |input| + |b|; every hidden activation at most |z| + 1 (softplus: |z| +
        log 2, elu and tanh: at least -1, relu and silu: at most |z|).
        """
        features = np.full(self.inputs, limit)
        if self.asinh_scales:
            features = np.concatenate([features, np.arcsinh(limit / np.abs(np.asarray(self.asinh_scales)))])
        h = (features + np.abs(self.mean)) / np.abs(self.scale)
        worst = float(h.max())
        for w, b in self.layers:
            z = np.abs(w) @ h + np.abs(b)
            worst = max(worst, float(z.max()))
            h = z + 1.0
        return worst

    @property
    def input_limit(self) -> float:
        """The magnitude past which the exports read an input as this limit (inf included), a power of two.

        The largest one with :meth:`magnitude_bound` at most 2^100, so that no float sum of the
        forward can overflow (FLT_MAX is near 2^128: a margin of 2^28 for the rounding of the sums):
        a float input of 1e37 used to overflow a layer's sum to inf, then inf - inf gave NaN
        throttles. For the shipped networks it is 2^79 to 2^85 (6e23 to 4e25), far past any state.
        """
        limit = 2.0**127  # the largest power of two below FLT_MAX
        while limit >= MIN_INPUT_LIMIT and self.magnitude_bound(limit) > 2.0**100:
            limit /= 2.0
        return limit


def _refuse(source: Path, what: str) -> ValueError:
    return ValueError(f"cannot export {source}: {what}")


def load_network(path: str | Path) -> Network:
    """The network of the model at prefix ``path``, loaded and checked by its own loader.

    Raises ``FileNotFoundError`` naming a missing file, ``ValueError`` naming the
    file for a corrupt or mismatched one (through the loaders: sha256, shapes,
    finiteness) and for a model the export cannot express (inputs its kind does
    not name, not 2 outputs, an unknown format or activation).
    """
    from .gcnet import GCNetPolicy, input_names
    from .imitation_policy import ImitationPolicy

    _, meta, header = read_description(path, "model")
    try:
        output = parse_header(header).output
    except (KeyError, TypeError, ValueError) as exc:
        raise _refuse(meta, str(exc)) from exc
    policy: GCNetPolicy | ImitationPolicy = (GCNetPolicy if output == "sigmoid" else ImitationPolicy).load(path)
    net, cfg = policy.network, policy.network.config
    try:  # what the inputs are, as the network's kind names them
        if isinstance(policy, GCNetPolicy):
            names = input_names(policy.config)
        elif cfg.inputs == STATE_DIM:
            names = STATE_NAMES
        else:
            raise ValueError(f"an imitation policy reads the {STATE_DIM} state inputs; this one has {cfg.inputs}")
    except ValueError as exc:
        raise _refuse(meta, f"its inputs are not ones the export can name: {exc}") from exc
    if cfg.outputs != OUTPUT_DIM:
        raise _refuse(meta, f"{cfg.outputs} outputs, the export writes the {OUTPUT_DIM} throttles (u1, u2)")
    network = Network(
        source=meta,
        kind="G&CNet" if output == "sigmoid" else "imitation policy",
        input_names=tuple(names),
        weights_sha256=header.get(HASH_KEY, ""),
        activation=cfg.activation,
        asinh_scales=cfg.asinh_scales,
        mean=net.mean,
        scale=net.scale,
        layers=tuple((np.ascontiguousarray(W.T), b) for W, b in net.layers),
        output=output,
        low=cfg.action_low or (0.0,) * OUTPUT_DIM,
        high=cfg.action_high or (1.0,) * OUTPUT_DIM,
        policy=policy,
    )
    if network.activation not in ACTIVATIONS:
        raise _refuse(meta, f"activation {network.activation!r} is none of {sorted(ACTIVATIONS)}")
    if network.input_limit < MIN_INPUT_LIMIT:
        raise _refuse(meta, "its weights are so large that float sums could overflow for inputs below 1e6")
    return network


def c_name(path: str | Path) -> str:
    """The default C prefix of a model: its file name, lower case, every other character an underscore."""
    stem = model_files(path)[1].name[: -len(".json")]
    name = re.sub(r"[^0-9a-z_]", "_", stem.lower())
    return name if re.match(r"[a-z_]", name) else "m_" + name
