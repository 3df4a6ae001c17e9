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
  ``void NAME_forward(const float state[6], float u[2])`` and ``NAME_STATE_DIM``.
  It allocates nothing (two stack buffers of the widest layer), has no global
  state and needs only ``<math.h>`` and ``<string.h>``.
* ``--onnx`` writes one ONNX graph (opset :data:`ONNX_OPSET`): input ``input``
  float ``(batch, N)`` (``state`` for the 6 state inputs), output ``u`` float
  ``(batch, 2)``; the doc string names the inputs in order, and so does the
  metadata property ``inputs`` (comma-separated) but for the 6 state inputs,
  which keep the graph interface they always had. Needs the ``export`` extra (``onnx``).

Both give finite throttles in [0, 1] for any input (a state estimator can emit
any float), as the C header says: an input past +-:attr:`Network.input_limit`
(a power of two, 2^79 to 2^85 for the shipped networks; inf too) is read as that
limit, which no float sum of the network can overflow at (an input of 1e37 used
to overflow a layer's float sum, and inf - inf gave NaN throttles); a NaN input
(a broken estimate) gives u = (0, 0), motors off; and the throttles are clamped
to [0, 1] last. Inputs within the limit are computed as before.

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
The command line checks every output before it writes any, and refuses (exit
code 2, naming the option, nothing written) an output that is one of the model's
own files (paths resolved: symlinks, ``..``), a ``--c`` that is a file, an
``--onnx`` that is a directory or one of the files ``--c`` writes, and an output
whose parent is a file.
:class:`CPolicy` compiles an export on this machine and runs it through ctypes,
for the parity tests and the benchmark. The C is written by :mod:`policies.export_c`
and the network read by :mod:`policies.export_network`; this module, the ONNX graph
and the command line, names all of it.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .export_c import C_ACTIVATIONS, C_FLAGS, FAST_SOFTPLUS, CPolicy, c_sources, compile_c, write_c
from .export_network import INPUT_MEANINGS, OUTPUT_DIM, REALS, Network, c_name, load_network
from .model_files import model_files

__all__ = [
    "ONNX_OPSET",
    "C_FLAGS",
    "C_ACTIVATIONS",
    "FAST_SOFTPLUS",
    "INPUT_MEANINGS",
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
    "main",
]

ONNX_OPSET = 17
"""The ONNX opset of ``--onnx`` (every operator used exists there; onnxruntime >= 1.13 runs it)."""
ONNX_IR_VERSION = 8  # the IR of opset 17, so that older runtimes load the file too


def _onnx():
    try:
        import onnx
    except ImportError as exc:  # an optional dependency: say which extra brings it
        raise ImportError("ONNX export needs the onnx package: pip install 'quad2d[export]'") from exc
    return onnx


class _Graph:
    """The nodes and initializers of an ONNX graph being built, in the order they are made (so the bytes are fixed)."""

    def __init__(self, dtype: type) -> None:
        from onnx import helper, numpy_helper

        self.dtype, self._helper, self._numpy_helper = dtype, helper, numpy_helper
        self.inits: list = []
        self.nodes: list = []

    def const(self, name: str, value, dtype: type | None = None) -> str:
        """An initializer of the graph's arithmetic (or ``dtype``) holding ``value``; returns its name."""
        self.inits.append(self._numpy_helper.from_array(np.asarray(value, dtype=dtype or self.dtype), name))
        return name

    def node(self, op: str, inputs: Sequence[str], out: str, **attrs) -> str:
        self.nodes.append(self._helper.make_node(op, list(inputs), [out], name=out, **attrs))
        return out


def _onnx_asinh(g: _Graph, y: str, out: str, double: bool) -> str:
    """asinh(y): onnxruntime's Asinh in float; from elementary operators in double (its kernel is float only)."""
    if not double:
        return g.node("Asinh", [y], out)
    # sign(y) log(|y| + sqrt(y^2 + 1)): in double, its rounding near 0 is far below 1e-10
    a = g.node("Abs", [y], f"{out}_abs")
    root = g.node(
        "Sqrt",
        [g.node("Add", [g.node("Mul", [a, a], f"{out}_sq"), g.const(f"{out}_one", 1.0)], f"{out}_sq1")],
        f"{out}_root",
    )
    return g.node(
        "Mul",
        [g.node("Sign", [y], f"{out}_sign"), g.node("Log", [g.node("Add", [a, root], f"{out}_sum")], f"{out}_log")],
        out,
    )


def _onnx_activation(g: _Graph, act: str, x: str, out: str, double: bool) -> str:
    """The hidden activation ``act`` of ``x``; in double, softplus and elu from elementary operators."""
    if act == "relu" or act == "tanh" or not double and act in ("softplus", "elu"):
        return g.node({"softplus": "Softplus", "relu": "Relu", "tanh": "Tanh", "elu": "Elu"}[act], [x], out)
    if act == "silu":  # x sigmoid(x)
        return g.node("Mul", [x, g.node("Sigmoid", [x], f"{out}_sigmoid")], out)
    if act == "softplus":  # relu(x) + log(1 + exp(-|x|)), overflow-free
        neg = g.node("Neg", [g.node("Abs", [x], f"{out}_abs")], f"{out}_neg")
        tail = g.node(
            "Log",
            [g.node("Add", [g.node("Exp", [neg], f"{out}_exp"), g.const(f"{out}_one", 1.0)], f"{out}_1p")],
            f"{out}_log",
        )
        return g.node("Add", [g.node("Relu", [x], f"{out}_relu"), tail], out)
    # elu: x > 0 ? x : exp(min(x, 0)) - 1
    neg = g.node(
        "Sub",
        [
            g.node("Exp", [g.node("Min", [x, g.const(f"{out}_zero", 0.0)], f"{out}_min")], f"{out}_exp"),
            g.const(f"{out}_one", 1.0),
        ],
        f"{out}_neg",
    )
    return g.node("Where", [g.node("Greater", [x, f"{out}_zero"], f"{out}_pos"), x, neg], out)


def _onnx_network(g: _Graph, network: Network, arg: str, double: bool) -> str:
    """The nodes from the input ``arg`` (float) to the throttles ``u`` (float); returns "u".

    As the C: every input clamped to +-``network.input_limit`` first (inf too; no float sum can then
    overflow), the throttles clamped to [0, 1] last, and a row with a NaN input gives u = (0, 0).
    """
    from onnx import TensorProto

    x = g.node("Cast", [arg], f"{arg}_double", to=TensorProto.DOUBLE) if double else arg
    limit = network.input_limit
    x = g.node("Clip", [x, g.const("input_low", -limit), g.const("input_high", limit)], "clamped")
    if network.asinh_scales:
        scaled = g.node("Div", [x, g.const("asinh_scale", network.asinh_scales)], "asinh_arg")
        x = g.node("Concat", [x, _onnx_asinh(g, scaled, "asinh_features", double)], "features", axis=1)
    x = g.node("Sub", [x, g.const("input_mean", network.mean)], "centred")
    x = g.node("Div", [x, g.const("input_scale", network.scale)], "normalised")
    last = len(network.layers) - 1
    for k, (w, b) in enumerate(network.layers):
        x = g.node("Gemm", [x, g.const(f"w{k}", w), g.const(f"b{k}", b)], f"z{k}", transB=1)
        if k < last:
            x = _onnx_activation(g, network.activation, x, f"h{k}", double)
    if network.output == "sigmoid":  # [0, 1] whatever the runtime's sigmoid rounds to
        sigmoid = g.node("Sigmoid", [x], "sigmoid")
        u = g.node("Clip", [sigmoid, g.const("u_low", 0.0), g.const("u_high", 1.0)], "throttles")
    else:
        low, high = np.asarray(network.low), np.asarray(network.high)
        if np.all(low == low[0]) and np.all(high == high[0]):  # Clip's bounds are scalars
            u = g.node("Clip", [x, g.const("low", low[0]), g.const("high", high[0])], "throttles")
        else:
            u = g.node(
                "Min", [g.node("Max", [x, g.const("low", low)], "above_low"), g.const("high", high)], "throttles"
            )
    if double:
        u = g.node("Cast", [u], "throttles_float", to=TensorProto.FLOAT)
    # a row with a NaN input: u = (0, 0), motors off (its NaN never reaches the other rows: Gemm is row by row)
    nan = g.node("Cast", [g.node("IsNaN", [arg], "input_nan")], "input_nan_float", to=TensorProto.FLOAT)
    row_nan = g.node("ReduceMax", [nan], "row_nan_float", axes=[1], keepdims=1)
    row_nan = g.node("Cast", [row_nan], "row_nan", to=TensorProto.BOOL)
    return g.node("Where", [row_nan, g.const("u_nan", 0.0, np.float32), u], "u")


def _onnx_doc(network: Network, real: str) -> str:
    """The graph's doc string: what the input's columns and the output are."""
    inputs = (
        "state: the state relative to the target (x - x_t, z - z_t, v_x, v_z, theta, q)"
        if network.reads_state
        else f"input: the network's {network.inputs} inputs in order, "
        + ", ".join(f"{v} ({INPUT_MEANINGS.get(v, v)})" for v in network.input_names)
        + " (t: the target, of a goal-conditioned network the waypoint)"
    )
    return inputs + (
        f"; u: the throttles (u1, u2) in [0, 1], finite for any input: an input past +-{network.input_limit:.6g}"
        f" (2^{int(np.log2(network.input_limit))}; inf too) is read as that limit, a row with a NaN input"
        f" gives u = (0, 0); computed in {real}"
    )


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
    from onnx import TensorProto, helper

    if real not in REALS:
        raise ValueError(f"real must be one of {REALS}, got {real!r}")
    double = real == "double"
    g = _Graph(np.float64 if double else np.float32)
    arg = "state" if network.reads_state else "input"
    u = _onnx_network(g, network, arg, double)
    graph = helper.make_graph(
        g.nodes,
        c_name(network.source),
        [helper.make_tensor_value_info(arg, TensorProto.FLOAT, ["batch", network.inputs])],
        [helper.make_tensor_value_info(u, TensorProto.FLOAT, ["batch", OUTPUT_DIM])],
        g.inits,
        doc_string=_onnx_doc(network, real),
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
            "input_limit": repr(network.input_limit),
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


def _first_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (what a mkdir of ``path`` would have to create under)."""
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(".")  # a relative path's chain ends at the working directory


def _output_problem(path: Path, want: str, model: tuple[Path, Path]) -> str | None:
    """Why ``path`` cannot be written as a ``want`` ("file" or "directory"), or None if it can.

    Checked before anything is written, so that a refused command changes nothing on disk. Paths are
    resolved (symlinks, ``..``): an output that is one of the model's own files would leave no model.
    """
    resolved = path.resolve()
    own = [p for p in model if p.resolve() == resolved]
    if own:
        return f"is the model's own file {own[0].name}; writing it would leave a model that no longer loads"
    if want == "directory" and path.exists() and not path.is_dir():
        return "is a file; it takes the directory to write the .h and .c in"
    if want == "file" and path.is_dir():
        return "is a directory; it takes the file to write"
    base = _first_existing(path.parent if want == "file" else path)
    if not base.is_dir():
        return f"cannot be made: {base} is a file, not a directory"
    return None


def _output_errors(args: argparse.Namespace, network: Network) -> list[str]:
    """The refusals of ``--c`` and ``--onnx`` (each naming its option), empty when every output can be written."""
    model = model_files(network.source)
    errors, c_files = [], []
    if args.c is not None:
        name = args.name or c_name(network.source)
        c_files = [args.c / f"{name}.h", args.c / f"{name}.c"]
        for path, want in ((args.c, "directory"), *((p, "file") for p in c_files)):
            why = _output_problem(path, want, model)
            if why:
                errors.append(f"--c {path}: {why}")
                break  # the directory's problem is its files' too
    if args.onnx is not None:
        why = _output_problem(args.onnx, "file", model)
        if why is None and args.onnx.resolve() in {p.resolve() for p in c_files}:
            why = "is also a file --c writes"
        if why:
            errors.append(f"--onnx {args.onnx}: {why}")
    return errors


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m policies.export", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("model", help="model prefix (NAME.json + NAME.safetensors)")
    parser.add_argument("--c", metavar="OUT_DIR", type=Path, help="write NAME.h and NAME.c there (a directory)")
    parser.add_argument("--onnx", metavar="OUT.onnx", type=Path, help="write the ONNX model there (a file)")
    parser.add_argument("--name", help="the C prefix (default: the model's file name as an identifier)")
    parser.add_argument(
        "--real",
        choices=REALS,
        default="float",
        help="arithmetic: float (default; single-precision FPUs) or double (the NumPy path's "
        "numbers within 1e-5); the C can also be switched with -DNAME_DOUBLE=0/1",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """The command line (see the module's doc); every refusal exits 2 with a message and writes nothing."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.c is None and args.onnx is None:
        parser.error("say what to write: --c OUT_DIR and/or --onnx OUT.onnx")
    if args.name is not None and not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", args.name):
        parser.error(f"--name {args.name!r} is not a C identifier")
    try:
        network = load_network(args.model)
        if args.onnx is not None:
            _onnx()  # before anything is written: without the onnx package, the whole command is refused
    except (FileNotFoundError, ValueError, ImportError) as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    errors = _output_errors(args, network)
    if errors:
        parser.error("; ".join(errors))
    written: list[Path] = []
    try:
        if args.c is not None:
            written += write_c(network, args.c, args.name, args.real)
        if args.onnx is not None:
            written.append(write_onnx(network, args.onnx, args.real))
    except OSError as exc:  # what the checks cannot see ahead: permissions, a full disk
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
