"""On-board export of the project's networks: plain C99 and ONNX, with the same contract.

    python -m policies.export MODEL --c OUT_DIR [--name NAME] [--real float|double]
    python -m policies.export MODEL --onnx OUT.onnx [--real float|double]

``MODEL`` is a model prefix (``policies/models/gcnet_eps0.2``, with or without
``.json``/``.safetensors``) in the network format of :mod:`policies.mlp`: a G&CNet
or an imitation policy. Both are an MLP from their inputs to the two throttles:
the relative state ``(x - x_t, z - z_t, v_x, v_z, theta, q)`` (SI units), and for
a goal-conditioned G&CNet then the velocity to arrive with, ``(vx_f, vz_f)``
(:func:`policies.gcnet.input_names`: 6 or 8 inputs, as its description says).
The G&CNet may see asinh features of its inputs too, and ends in a sigmoid, the
imitation policy in a clip to the action space. The export reproduces all of it.

* ``--c`` writes ``NAME.h`` and ``NAME.c`` (NAME defaults to the model's file
  name made an identifier): ``void NAME_forward(const float input[N], float u[2])``
  with ``#define NAME_INPUTS N`` and the inputs named in order in a comment,
  weights as ``static const float`` arrays, the input features and normalisation
  included. A network of the 6 state inputs keeps the interface it always had,
  ``void NAME_forward(const float state[6], float u[2])`` and ``NAME_STATE_DIM``,
  so its files are byte for byte what they were. It allocates nothing (two stack
  buffers of the widest layer), has no global state and needs only ``<math.h>``
  and ``<string.h>``.
* ``--onnx`` writes one ONNX graph (opset :data:`ONNX_OPSET`): input ``input``
  float ``(batch, N)`` (``state`` for the 6 state inputs), output ``u`` float
  ``(batch, 2)``; the doc string names the inputs in order, and so does the
  metadata property ``inputs`` (comma-separated) but for the 6 state inputs,
  whose file is unchanged. Needs the ``export`` extra (``onnx``).

The arithmetic (``--real``) is float by default, what a single-precision FPU
(the Crazyflie's Cortex-M4F) runs; it rounds the network's sums as its float32
training did, so it differs from the float64 NumPy path by a few 1e-5 for a
sensitive network (the 3 x 100 asinh G&CNet: 4e-5, as torch in float32 does).
``double`` gives the NumPy path's numbers within 1e-7; the C can be switched at
compile time too (``-DNAME_DOUBLE=1``). The weights are float32 either way: the
networks are trained in float32, so storing them as float loses nothing.

The same model gives the same bytes on every export (no dates or absolute paths
in the output; only the model's file name and weights sha256). Errors are
``FileNotFoundError``/``ValueError`` naming the model file and what is wrong.
:class:`CPolicy` compiles an export on this machine and runs it through ctypes,
for the parity tests and the benchmark.
"""

from __future__ import annotations

import argparse
import ctypes
import re
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quad2d_env.dynamics import STATE_NAMES

from .base import Policy, check_observation
from .mlp import parse_header
from .model_files import HASH_KEY, model_files, read_description

__all__ = [
    "ONNX_OPSET",
    "C_FLAGS",
    "REALS",
    "Network",
    "load_network",
    "c_name",
    "c_sources",
    "write_c",
    "onnx_model",
    "write_onnx",
    "compile_c",
    "CPolicy",
]

ONNX_OPSET = 17
"""The ONNX opset of ``--onnx`` (every operator used exists there; onnxruntime >= 1.13 runs it)."""
ONNX_IR_VERSION = 8  # the IR of opset 17, so that older runtimes load the file too
C_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
"""The flags the generated C is checked with (tests): plain C99, no warning."""
STATE_DIM, OUTPUT_DIM = len(STATE_NAMES), 2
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

# C expressions of the hidden activations in `real` (float or double), through MATH(f): f or ff; softplus written overflow-free
# (log1pf(expf(x)) would be inf above x = 88), as torch and the NumPy path compute it.
C_ACTIVATIONS = {
    "softplus": "x > 0 ? x + MATH(log1p)(MATH(exp)(-x)) : MATH(log1p)(MATH(exp)(x))",
    "relu": "x > 0 ? x : (real)0",
    "tanh": "MATH(tanh)(x)",
    "elu": "x > 0 ? x : MATH(expm1)(x)",
    "silu": "x / ((real)1 + MATH(exp)(-x))",
}
REALS = ("float", "double")
# softplus in float without a libm call, so that the loop over a layer's units vectorises (libm's
# expf and log1pf cost about 20 ns a unit, most of a 3 x 100 forward). Within 3 ulp (relative
# 2.6e-7) of the exact value over [-200, 200] and right at the float extremes (tests/test_export.py).
FAST_SOFTPLUS = """
        /* softplus(x) = max(x, 0) + log1p(t), t = exp(-|x|), without libm: exp by Cody-Waite reduction,
         * exp(-c) = 2^-k exp(r) with |r| <= ln(2) / 2, and Cephes' expf polynomial; log1p(t) = 2 atanh(s),
         * s = t / (2 + t) <= 1/3, by its series to s^13 (the next term is below 2e-8 of the sum). */
        const float x = h[i];
        const float a = fabsf(x);
        unsigned int ua, uc, bits;
        float c, kf, r, p, scale, t, s, z;
        int k;
        /* c = min(a, 87) (exp(-87) is near the smallest normal float; t ~ 0 past it), on the bits:
         * non-negative floats order as their bits do, and a float select would stop vectorisation. */
        memcpy(&ua, &a, sizeof ua);
        uc = ua < 0x42ae0000u ? ua : 0x42ae0000u;
        memcpy(&c, &uc, sizeof c);
        k = (int)(c * 1.44269504f + 0.5f);
        kf = (float)k;
        r = (kf * 0.693359375f - c) + kf * -2.12194440e-4f;
        p = ((((1.9875691500e-4f * r + 1.3981999507e-3f) * r + 8.3334519073e-3f) * r
              + 4.1665795894e-2f) * r + 1.6666665459e-1f) * r + 5.0000001201e-1f;
        bits = (unsigned int)(127 - k) << 23;
        memcpy(&scale, &bits, sizeof scale); /* 2^-k */
        t = (p * r * r + r + 1.0f) * scale;
        s = t / (2.0f + t);
        z = s * s;
        h[i] = x * 0.5f + a * 0.5f /* max(x, 0), exactly (and without overflow) */
               + 2.0f * s * (1.0f + z * (0.333333333f + z * (0.2f + z * (0.142857143f + z * (0.111111111f
                            + z * (0.0909090909f + z * 0.0769230769f))))));
"""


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
    if network.activation not in C_ACTIVATIONS:
        raise _refuse(meta, f"activation {network.activation!r} is none of {sorted(C_ACTIVATIONS)}")
    return network


def c_name(path: str | Path) -> str:
    """The default C prefix of a model: its file name, lower case, every other character an underscore."""
    stem = model_files(path)[1].name[: -len(".json")]
    name = re.sub(r"[^0-9a-z_]", "_", stem.lower())
    return name if re.match(r"[a-z_]", name) else "m_" + name


def _float(value: float) -> str:
    """A C float literal that reads back as exactly ``float32(value)``."""
    f = np.float32(value)
    text = str(f)  # numpy's shortest round-trip digits: "0.1", "1.0", "1e-05"
    if np.float32(float(text)) != f:  # never seen; hex is exact by construction
        text = float(f).hex()
    return text + "f"


def _double(value: float) -> str:
    """A C double literal that reads back as exactly ``value`` (in a float array: as float32(value))."""
    text = repr(float(value))  # shortest round-trip digits of the double
    return text if ("." in text or "e" in text) else text + ".0"


def _c_interface(network: Network, name: str) -> tuple[str, str]:
    """(the forward's input parameter, the header's text above the prototype) of ``network``'s inputs.

    A network of the 6 state inputs keeps the text it always had (``state``, ``NAME_STATE_DIM``), so
    its export is unchanged; any other input list is ``input``, ``NAME_INPUTS`` and one line per input.
    """
    macro, n = name.upper(), network.inputs
    if network.reads_state:
        return "state", (
            f"#define {macro}_STATE_DIM {n}\n#define {macro}_OUTPUT_DIM {OUTPUT_DIM}\n\n"
            "/* state: the state relative to the target, (x - x_t, z - z_t, v_x, v_z, theta, q) in m, m/s, rad,\n"
            " * rad/s; u: the throttles (u1, u2), in [0, 1]. Allocates nothing, keeps no state, reentrant. */\n"
        )
    width = max(len(f"input[{i}] {v}") for i, v in enumerate(network.input_names))
    rows = "".join(
        f" *   {f'input[{i}] {v}':<{width}}  {INPUT_MEANINGS.get(v, v)}\n" for i, v in enumerate(network.input_names)
    )
    return "input", (
        f"#define {macro}_INPUTS {n}\n#define {macro}_OUTPUT_DIM {OUTPUT_DIM}\n\n"
        f"/* input: the network's {n} inputs ({macro}_INPUTS), in this order; t is the target (of a goal-conditioned\n"
        f" * network: the waypoint), the state is relative to it:\n{rows}"
        " * u: the throttles (u1, u2), in [0, 1]. Allocates nothing, keeps no state, reentrant. */\n"
    )


def _array(name: str, values: np.ndarray, ctype: str = "float", per_line: int = 8) -> str:
    flat = np.asarray(values, dtype=np.float64).ravel()
    literal = _float if ctype == "float" else _double
    lines = [", ".join(literal(v) for v in flat[i : i + per_line]) for i in range(0, len(flat), per_line)]
    body = ",\n    ".join(lines)
    return f"static const {ctype} {name}[{len(flat)}] = {{\n    {body}\n}};\n"


def c_sources(network: Network, name: str, real: str = "float") -> tuple[str, str]:
    """The text of ``NAME.h`` and ``NAME.c`` for ``network``.

    ``real`` is the arithmetic the source computes in unless compiled with
    ``-DNAME_DOUBLE=0/1``: "float" (single-precision FPUs, the on-board case) or
    "double" (the NumPy path's numbers within 1e-5). The weights are ``float``
    either way: the networks are trained in float32, so that loses nothing.
    """
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise ValueError(f"C name {name!r} is not an identifier")
    if real not in REALS:
        raise ValueError(f"real must be one of {REALS}, got {real!r}")
    widths, guard, macro = network.widths, name.upper() + "_H", name.upper() + "_DOUBLE"
    n_in, (arg, interface) = network.inputs, _c_interface(network, name)
    arch = " -> ".join(str(w) for w in widths)
    about = (
        f" * From {network.source.name} ({network.kind}, weights sha256 {network.weights_sha256 or 'none'}).\n"
        f" * Layers {arch}, {network.activation} hidden activations, "
        f"{'sigmoid outputs' if network.output == 'sigmoid' else 'outputs clipped to the action space'}"
        f"{', asinh input features' if network.asinh_scales else ''}.\n"
        f" * {network.macs} multiply-accumulates, {network.constants * 4} bytes of constants, "
        f"{network.work_floats * 4} bytes of stack per call in float ({network.work_floats * 8} in double).\n"
    )
    header = (
        f"/* {name}.h: generated by `python -m policies.export`; do not edit.\n{about} */\n"
        f'#ifndef {guard}\n#define {guard}\n\n#ifdef __cplusplus\nextern "C" {{\n#endif\n\n'
        f"{interface}"
        f"void {name}_forward(const float {arg}[{n_in}], float u[{OUTPUT_DIM}]);\n\n"
        "#ifdef __cplusplus\n}\n#endif\n\n"
        f"#endif /* {guard} */\n"
    )
    parts = [
        f"/* {name}.c: generated by `python -m policies.export`; do not edit.\n{about} */\n",
        f'#include "{name}.h"\n\n#include <math.h>\n#include <string.h>\n\n',
        f"/* The arithmetic: float for a single-precision FPU (a Cortex-M4F: double would be software), or\n"
        f" * double (-D{macro}=1) for the float64 reference's numbers; float rounds the network's sums\n"
        f" * as its float32 training did. */\n"
        f"#ifndef {macro}\n#define {macro} {int(real == 'double')}\n#endif\n"
        f"#if {macro}\ntypedef double real;\n#define MATH(name) name\n#else\ntypedef float real;\n"
        f"#define MATH(name) name##f\n#endif\n\n#define MAX_WIDTH {max(widths)}\n\n",
    ]
    if network.asinh_scales:
        parts.append(_array(f"{name}_asinh_scale", np.asarray(network.asinh_scales), "real"))
    parts += [
        _array(f"{name}_input_mean", network.mean, "real"),
        _array(f"{name}_input_scale", network.scale, "real"),
        "\n",
        "/* Weights transposed, w[i * n_out + j] from input i to unit j: the inner loop then runs over\n"
        " * independent units and vectorises without reordering any sum. */\n",
    ]
    for k, (w, b) in enumerate(network.layers):
        parts += [_array(f"{name}_w{k}", w.T), _array(f"{name}_b{k}", b)]
    body = f"        const real x = h[i];\n        h[i] = {C_ACTIVATIONS[network.activation]};\n"
    if network.activation == "softplus":  # float: the vectorisable one; double: libm's, for the reference
        body = f"#if {macro}\n{body}#else{FAST_SOFTPLUS}#endif\n"
    parts.append(f"""
/* The hidden activation over a layer, in place; one loop with no call in it, so that it vectorises. */
static inline void activate(real *h, int n)
{{
    int i;
    for (i = 0; i < n; ++i) {{
{body}    }}
}}

static inline void dense(const float *restrict w, const float *restrict b, const real *restrict in,
                  real *restrict out, int n_in, int n_out)
{{
    int i, j;
    for (j = 0; j < n_out; ++j)
        out[j] = b[j];
    for (i = 0; i < n_in; ++i) {{
        const real x = in[i];
        const float *restrict row = w + i * n_out;
        for (j = 0; j < n_out; ++j)
            out[j] += row[j] * x;
    }}
}}

void {name}_forward(const float {arg}[{n_in}], float u[{OUTPUT_DIM}])
{{
    real a[MAX_WIDTH], b[MAX_WIDTH];
    int i;
    for (i = 0; i < {n_in}; ++i)
        a[i] = {arg}[i];
""")
    if network.asinh_scales:
        parts.append(
            f"    for (i = 0; i < {n_in}; ++i)\n        a[{n_in} + i] = MATH(asinh)(a[i] / {name}_asinh_scale[i]);\n"
        )
    parts.append(
        f"    for (i = 0; i < {network.features}; ++i)\n"
        f"        a[i] = (a[i] - {name}_input_mean[i]) / {name}_input_scale[i];\n"
    )
    bufs = ("a", "b")
    for k, (w, _) in enumerate(network.layers):
        src, dst = bufs[k % 2], bufs[(k + 1) % 2]
        parts.append(f"    dense({name}_w{k}, {name}_b{k}, {src}, {dst}, {w.shape[1]}, {w.shape[0]});\n")
        if k < len(network.layers) - 1:
            parts.append(f"    activate({dst}, {w.shape[0]});\n")
    out = bufs[len(network.layers) % 2]
    if network.output == "sigmoid":  # the NumPy path's overflow-free form
        parts += [
            f"    for (i = 0; i < {OUTPUT_DIM}; ++i)\n",
            f"        u[i] = (float)((real)0.5 * ((real)1 + MATH(tanh)((real)0.5 * {out}[i])));\n",
        ]
    else:
        parts.append(
            f"    {{\n        static const real low[{OUTPUT_DIM}] = {{{', '.join(map(_double, network.low))}}};\n"
            f"        static const real high[{OUTPUT_DIM}] = {{{', '.join(map(_double, network.high))}}};\n"
            f"        for (i = 0; i < {OUTPUT_DIM}; ++i)\n"
            f"            u[i] = (float)({out}[i] < low[i] ? low[i] : ({out}[i] > high[i] ? high[i] : {out}[i]));\n"
            "    }\n"
        )
    parts.append("}\n")
    return header, "".join(parts)


def write_c(network: Network, out_dir: str | Path, name: str | None = None, real: str = "float") -> tuple[Path, Path]:
    """Write ``NAME.h`` and ``NAME.c`` (see :func:`c_sources`) into ``out_dir``; returns both paths."""
    name = name or c_name(network.source)
    header, source = c_sources(network, name, real)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    h, c = out_dir / f"{name}.h", out_dir / f"{name}.c"
    h.write_text(header)
    c.write_text(source)
    return h, c


def _onnx():
    try:
        import onnx
    except ImportError as exc:  # an optional dependency: say which extra brings it
        raise ImportError("ONNX export needs the onnx package: pip install 'quad2d[export]'") from exc
    return onnx


def onnx_model(network: Network, real: str = "float"):
    """The network as an ``onnx.ModelProto``: ``input`` float (batch, N) -> ``u`` float (batch, 2).

    N is the network's input count; the input is named ``state`` for the 6 state inputs (the
    graph of every network before goal inputs, unchanged), ``input`` otherwise, and the doc
    string and the metadata property ``inputs`` name its columns in order.

    ``real`` is the arithmetic inside, as for the C (:func:`c_sources`): "double"
    casts the state in and the throttles out, and writes softplus, asinh and elu
    from elementary operators, which onnxruntime has for double (its Softplus,
    Asinh and Elu kernels are float only).
    """
    onnx = _onnx()
    from onnx import TensorProto, helper, numpy_helper

    if real not in REALS:
        raise ValueError(f"real must be one of {REALS}, got {real!r}")
    double = real == "double"
    dtype = np.float64 if double else np.float32
    inits, nodes = [], []

    def const(name: str, value) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def node(op: str, inputs: Sequence[str], out: str, **attrs) -> str:
        nodes.append(helper.make_node(op, list(inputs), [out], name=out, **attrs))
        return out

    def asinh(y: str, out: str) -> str:
        if not double:
            return node("Asinh", [y], out)
        # sign(y) log(|y| + sqrt(y^2 + 1)): in double, its rounding near 0 is far below 1e-10
        a = node("Abs", [y], f"{out}_abs")
        root = node(
            "Sqrt",
            [node("Add", [node("Mul", [a, a], f"{out}_sq"), const(f"{out}_one", 1.0)], f"{out}_sq1")],
            f"{out}_root",
        )
        return node(
            "Mul",
            [node("Sign", [y], f"{out}_sign"), node("Log", [node("Add", [a, root], f"{out}_sum")], f"{out}_log")],
            out,
        )

    def activation(x: str, out: str) -> str:
        act = network.activation
        if act == "relu" or act == "tanh" or not double and act in ("softplus", "elu"):
            return node({"softplus": "Softplus", "relu": "Relu", "tanh": "Tanh", "elu": "Elu"}[act], [x], out)
        if act == "silu":  # x sigmoid(x)
            return node("Mul", [x, node("Sigmoid", [x], f"{out}_sigmoid")], out)
        if act == "softplus":  # relu(x) + log(1 + exp(-|x|)), overflow-free
            tail = node(
                "Log",
                [
                    node(
                        "Add",
                        [
                            node("Exp", [node("Neg", [node("Abs", [x], f"{out}_abs")], f"{out}_neg")], f"{out}_exp"),
                            const(f"{out}_one", 1.0),
                        ],
                        f"{out}_1p",
                    )
                ],
                f"{out}_log",
            )
            return node("Add", [node("Relu", [x], f"{out}_relu"), tail], out)
        # elu: x > 0 ? x : exp(min(x, 0)) - 1
        neg = node(
            "Sub",
            [
                node("Exp", [node("Min", [x, const(f"{out}_zero", 0.0)], f"{out}_min")], f"{out}_exp"),
                const(f"{out}_one", 1.0),
            ],
            f"{out}_neg",
        )
        return node("Where", [node("Greater", [x, f"{out}_zero"], f"{out}_pos"), x, neg], out)

    arg = "state" if network.reads_state else "input"
    x = node("Cast", [arg], f"{arg}_double", to=TensorProto.DOUBLE) if double else arg
    if network.asinh_scales:
        scaled = node("Div", [x, const("asinh_scale", network.asinh_scales)], "asinh_arg")
        x = node("Concat", [x, asinh(scaled, "asinh_features")], "features", axis=1)
    x = node("Sub", [x, const("input_mean", network.mean)], "centred")
    x = node("Div", [x, const("input_scale", network.scale)], "normalised")
    last = len(network.layers) - 1
    for k, (w, b) in enumerate(network.layers):
        x = node("Gemm", [x, const(f"w{k}", w), const(f"b{k}", b)], f"z{k}", transB=1)
        if k < last:
            x = activation(x, f"h{k}")
    u = "u_double" if double else "u"
    if network.output == "sigmoid":
        node("Sigmoid", [x], u)
    else:
        low, high = np.asarray(network.low), np.asarray(network.high)
        if np.all(low == low[0]) and np.all(high == high[0]):  # Clip's bounds are scalars
            node("Clip", [x, const("low", low[0]), const("high", high[0])], u)
        else:
            node("Min", [node("Max", [x, const("low", low)], "above_low"), const("high", high)], u)
    if double:
        node("Cast", [u], "u", to=TensorProto.FLOAT)
    graph = helper.make_graph(
        nodes,
        c_name(network.source),
        [helper.make_tensor_value_info(arg, TensorProto.FLOAT, ["batch", network.inputs])],
        [helper.make_tensor_value_info("u", TensorProto.FLOAT, ["batch", OUTPUT_DIM])],
        inits,
        doc_string=(
            "state: the state relative to the target (x - x_t, z - z_t, v_x, v_z, theta, q)"
            if network.reads_state
            else f"input: the network's {network.inputs} inputs in order, "
            + ", ".join(f"{v} ({INPUT_MEANINGS.get(v, v)})" for v in network.input_names)
            + " (t: the target, of a goal-conditioned network the waypoint)"
        )
        + f"; u: the throttles (u1, u2) in [0, 1]; computed in {real}",
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
        producer_name="quad2d policies.export",
        producer_version="1",
        doc_string=f"{network.kind} from {network.source.name}",
    )
    model.ir_version = ONNX_IR_VERSION
    helper.set_model_props(
        model,
        {
            "source": network.source.name,
            "weights_sha256": network.weights_sha256,
            "kind": network.kind,
            "arithmetic": real,
            **({} if network.reads_state else {"inputs": ",".join(network.input_names)}),
        },
    )
    onnx.checker.check_model(model)
    return model


def write_onnx(network: Network, path: str | Path, real: str = "float") -> Path:
    """Write the ONNX model (see :func:`onnx_model`) to ``path``; returns it."""
    path = Path(path)
    model = onnx_model(network, real)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(model.SerializeToString(deterministic=True))
    return path


def compile_c(
    sources: Sequence[str | Path],
    out: str | Path,
    flags: Sequence[str] = ("-O2",),
    shared: bool = True,
    compiler: str = "gcc",
) -> Path:
    """Compile ``sources`` with :data:`C_FLAGS` and ``flags`` into ``out`` (a shared library by default).

    Raises ``RuntimeError`` with the compiler's messages when it fails.
    """
    cmd = [
        compiler,
        *C_FLAGS,
        *flags,
        *(["-shared", "-fPIC"] if shared else []),
        *map(str, sources),
        "-o",
        str(out),
        "-lm",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr}")
    return Path(out)


class CPolicy(Policy):
    """An exported C forward, compiled here and called through ctypes, as a policy (``act`` as the others).

    A batch runs in one call, through a loop over ``NAME_forward`` compiled beside it; the
    inputs (``(inputs,)`` or ``(n, inputs)``) go in as float32, as the on-board code gets
    them. ``real`` is the arithmetic it is compiled for (``-DNAME_DOUBLE``).
    """

    def __init__(
        self,
        network: Network,
        flags: Sequence[str] = ("-O2",),
        real: str = "float",
        build_dir: str | Path | None = None,
        name: str | None = None,
    ) -> None:
        if real not in REALS:
            raise ValueError(f"real must be one of {REALS}, got {real!r}")
        self.c_name = name or c_name(network.source)
        self.name = f"C {self.c_name} ({real})"
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        if build_dir:
            build = Path(build_dir)
        else:
            self._tmp = tempfile.TemporaryDirectory(prefix="quad2d-export-")
            build = Path(self._tmp.name)
        _, c = write_c(network, build, self.c_name)
        loop = build / f"{self.c_name}_batch.c"
        self.inputs = network.inputs
        loop.write_text(
            f'#include "{self.c_name}.h"\n\n'
            f"void {self.c_name}_forward_batch(const float *input, float *u, long n)\n{{\n"
            f"    long k;\n    for (k = 0; k < n; ++k)\n"
            f"        {self.c_name}_forward(input + {self.inputs} * k, u + {OUTPUT_DIM} * k);\n}}\n"
        )
        define = f"-D{self.c_name.upper()}_DOUBLE={int(real == 'double')}"
        self.library = compile_c([c, loop], build / f"lib{self.c_name}_{real}.so", [*flags, define])
        lib = ctypes.CDLL(str(self.library))
        self._batch = getattr(lib, f"{self.c_name}_forward_batch")
        self._batch.restype = None
        self._batch.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long]
        self._lib = lib  # keeps the library loaded as long as the policy lives

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = check_observation(obs, self.inputs)
        states = np.ascontiguousarray(np.atleast_2d(obs), dtype=np.float32)
        u = np.empty((len(states), OUTPUT_DIM), dtype=np.float32)
        self._batch(states.ctypes.data, u.ctypes.data, len(states))
        u = u.astype(np.float64)
        return u[0] if obs.ndim == 1 else u


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m policies.export", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("model", help="model prefix (NAME.json + NAME.safetensors)")
    parser.add_argument("--c", metavar="OUT_DIR", type=Path, help="write NAME.h and NAME.c there")
    parser.add_argument("--onnx", metavar="OUT.onnx", type=Path, help="write the ONNX model there")
    parser.add_argument("--name", help="the C prefix (default: the model's file name as an identifier)")
    parser.add_argument(
        "--real",
        choices=REALS,
        default="float",
        help="arithmetic: float (default; single-precision FPUs) or double (the NumPy path's "
        "numbers within 1e-5); the C can also be switched with -DNAME_DOUBLE=0/1",
    )
    args = parser.parse_args(argv)
    if args.c is None and args.onnx is None:
        parser.error("say what to write: --c OUT_DIR and/or --onnx OUT.onnx")
    if args.name is not None and not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", args.name):
        parser.error(f"--name {args.name!r} is not a C identifier")
    try:
        network = load_network(args.model)
        written: list[Path] = []
        if args.c is not None:
            written += write_c(network, args.c, args.name, args.real)
        if args.onnx is not None:
            written.append(write_onnx(network, args.onnx, args.real))
    except (FileNotFoundError, ValueError, ImportError) as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
