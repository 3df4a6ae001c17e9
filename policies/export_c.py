"""The C99 export of :mod:`policies.export`: ``NAME.h`` and ``NAME.c`` of a network, and compiling them here.

:func:`c_sources` writes the text, :func:`write_c` the files; :func:`compile_c` runs gcc with
:data:`C_FLAGS`, and :class:`CPolicy` compiles an export and calls it through ctypes, for the
parity tests and the benchmark. The contract of the generated code is in :mod:`policies.export`.
"""

from __future__ import annotations

import ctypes
import re
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .base import Policy, check_observation
from .export_network import ACTIVATIONS, INPUT_MEANINGS, OUTPUT_DIM, REALS, Network, c_name

__all__ = ["C_FLAGS", "C_ACTIVATIONS", "FAST_SOFTPLUS", "c_sources", "write_c", "compile_c", "CPolicy"]

C_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
"""The flags the generated C is checked with (tests): plain C99, no warning."""
# C expressions of the hidden activations in `real` (float or double), through MATH(f): f or ff; softplus written overflow-free
# (log1pf(expf(x)) would be inf above x = 88), as torch and the NumPy path compute it.
C_ACTIVATIONS = {
    "softplus": "x > 0 ? x + MATH(log1p)(MATH(exp)(-x)) : MATH(log1p)(MATH(exp)(x))",
    "relu": "x > 0 ? x : (real)0",
    "tanh": "MATH(tanh)(x)",
    "elu": "x > 0 ? x : MATH(expm1)(x)",
    "silu": "x / ((real)1 + MATH(exp)(-x))",
}
assert set(C_ACTIVATIONS) == set(ACTIVATIONS)  # load_network admits exactly the activations written here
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

    A network of the 6 state inputs keeps the interface it always had (``state``, ``NAME_STATE_DIM``);
    any other input list is ``input``, ``NAME_INPUTS`` and one line per input. Both end in what any
    input gives (:func:`_c_any_input`).
    """
    macro, n, any_input = name.upper(), network.inputs, _c_any_input(network)
    if network.reads_state:
        return "state", (
            f"#define {macro}_STATE_DIM {n}\n#define {macro}_OUTPUT_DIM {OUTPUT_DIM}\n\n"
            "/* state: the state relative to the target, (x - x_t, z - z_t, v_x, v_z, theta, q) in m, m/s, rad,\n"
            " * rad/s; u: the throttles (u1, u2), in [0, 1]. Allocates nothing, keeps no state, reentrant.\n"
            f"{any_input} */\n"
        )
    width = max(len(f"input[{i}] {v}") for i, v in enumerate(network.input_names))
    rows = "".join(
        f" *   {f'input[{i}] {v}':<{width}}  {INPUT_MEANINGS.get(v, v)}\n" for i, v in enumerate(network.input_names)
    )
    return "input", (
        f"#define {macro}_INPUTS {n}\n#define {macro}_OUTPUT_DIM {OUTPUT_DIM}\n\n"
        f"/* input: the network's {n} inputs ({macro}_INPUTS), in this order; t is the target (of a goal-conditioned\n"
        f" * network: the waypoint), the state is relative to it:\n{rows}"
        " * u: the throttles (u1, u2), in [0, 1]. Allocates nothing, keeps no state, reentrant.\n"
        f"{any_input} */\n"
    )


def _c_any_input(network: Network) -> str:
    """The header's promise for every input, the non-finite and the absurd included (a state estimator
    can emit any float): finite throttles in [0, 1], and what a huge, an inf and a NaN input give."""
    limit = network.input_limit
    return (
        f" * Any input gives finite throttles in [0, 1]: an input past +-2^{int(np.log2(limit))} ({limit:.1e}; inf too)"
        " is read as\n * that limit, so that no float sum can overflow, and a NaN input (a broken state estimate)"
        " gives\n * u = (0, 0), motors off. Compile without -ffast-math, which would drop the NaN check.\n"
    )


def _array(name: str, values: np.ndarray, ctype: str = "float", per_line: int = 8) -> str:
    flat = np.asarray(values, dtype=np.float64).ravel()
    literal = _float if ctype == "float" else _double
    lines = [", ".join(literal(v) for v in flat[i : i + per_line]) for i in range(0, len(flat), per_line)]
    body = ",\n    ".join(lines)
    return f"static const {ctype} {name}[{len(flat)}] = {{\n    {body}\n}};\n"


def _c_about(network: Network) -> str:
    """The lines both files open with: where the network is from, its shape and its cost."""
    arch = " -> ".join(str(w) for w in network.widths)
    return (
        f" * From {network.source.name} ({network.kind}, weights sha256 {network.weights_sha256 or 'none'}).\n"
        f" * Layers {arch}, {network.activation} hidden activations, "
        f"{'sigmoid outputs' if network.output == 'sigmoid' else 'outputs clipped to the action space'}"
        f"{', asinh input features' if network.asinh_scales else ''}.\n"
        f" * {network.macs} multiply-accumulates, {network.constants * 4} bytes of constants, "
        f"{network.work_floats * 4} bytes of stack per call in float ({network.work_floats * 8} in double).\n"
    )


def _c_header(network: Network, name: str) -> str:
    """The text of ``NAME.h``: the interface and the forward's prototype."""
    guard = name.upper() + "_H"
    arg, interface = _c_interface(network, name)
    return (
        f"/* {name}.h: generated by `python -m policies.export`; do not edit.\n{_c_about(network)} */\n"
        f'#ifndef {guard}\n#define {guard}\n\n#ifdef __cplusplus\nextern "C" {{\n#endif\n\n'
        f"{interface}"
        f"void {name}_forward(const float {arg}[{network.inputs}], float u[{OUTPUT_DIM}]);\n\n"
        "#ifdef __cplusplus\n}\n#endif\n\n"
        f"#endif /* {guard} */\n"
    )


def _c_constants(network: Network, name: str, real: str) -> str:
    """The top of ``NAME.c``: includes, the arithmetic switch, and every constant array."""
    macro, limit = name.upper() + "_DOUBLE", network.input_limit
    parts = [
        f"/* {name}.c: generated by `python -m policies.export`; do not edit.\n{_c_about(network)} */\n",
        f'#include "{name}.h"\n\n#include <math.h>\n#include <string.h>\n\n',
        f"/* The arithmetic: float for a single-precision FPU (a Cortex-M4F: double would be software), or\n"
        f" * double (-D{macro}=1) for the float64 reference's numbers; float rounds the network's sums\n"
        f" * as its float32 training did. */\n"
        f"#ifndef {macro}\n#define {macro} {int(real == 'double')}\n#endif\n"
        f"#if {macro}\ntypedef double real;\n#define MATH(name) name\n#else\ntypedef float real;\n"
        f"#define MATH(name) name##f\n#endif\n\n#define MAX_WIDTH {max(network.widths)}\n"
        "/* An input past it is read as it (see the header): then no float sum of the network can overflow. */\n"
        f"#define INPUT_LIMIT ((real){_double(limit)}) /* 2^{int(np.log2(limit))} */\n\n",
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
    return "".join(parts)


def _c_kernels(network: Network, name: str) -> str:
    """The two loops every layer runs: the hidden activation in place, and the dense layer."""
    body = f"        const real x = h[i];\n        h[i] = {C_ACTIVATIONS[network.activation]};\n"
    if network.activation == "softplus":  # float: the vectorisable one; double: libm's, for the reference
        body = f"#if {name.upper()}_DOUBLE\n{body}#else{FAST_SOFTPLUS}#endif\n"
    return f"""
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
"""


def _c_forward(network: Network, name: str) -> str:
    """``NAME_forward``: the input features and normalisation, the layers, the output map."""
    n_in, arg = network.inputs, _c_interface(network, name)[0]
    parts = [
        f"\nvoid {name}_forward(const float {arg}[{n_in}], float u[{OUTPUT_DIM}])\n{{\n"
        f"    real a[MAX_WIDTH], b[MAX_WIDTH];\n    int i;\n"
        f"    for (i = 0; i < {n_in}; ++i) {{\n"
        f"        const real v = {arg}[i];\n"
        "        if (isnan(v)) { /* a broken state estimate: motors off, rather than NaN throttles */\n"
        "            u[0] = u[1] = 0.0f;\n"
        "            return;\n"
        "        }\n"
        "        a[i] = v < -INPUT_LIMIT ? -INPUT_LIMIT : (v > INPUT_LIMIT ? INPUT_LIMIT : v); /* inf: the limit */\n"
        "    }\n"
    ]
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
            f"    for (i = 0; i < {OUTPUT_DIM}; ++i) {{\n",
            f"        const real v = (real)0.5 * ((real)1 + MATH(tanh)((real)0.5 * {out}[i]));\n",
            "        u[i] = (float)(v > 0 ? (v < 1 ? v : (real)1) : (real)0); /* [0, 1] whatever a libm's tanh rounds to */\n",
            "    }\n",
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
    return "".join(parts)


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
    source = _c_constants(network, name, real) + _c_kernels(network, name) + _c_forward(network, name)
    return _c_header(network, name), source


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
        u = self.forward(np.atleast_2d(obs)).astype(np.float64)
        return u[0] if obs.ndim == 1 else u

    def forward(self, inputs: np.ndarray) -> np.ndarray:
        """The C forward of ``(n, inputs)`` inputs taken as float32, as they come: NaN and inf reach it, as an
        estimator's output would on board (``act`` refuses them, as every policy does). Float32 ``(n, 2)``."""
        batch = np.ascontiguousarray(inputs, dtype=np.float32)
        if batch.ndim != 2 or batch.shape[1] != self.inputs:
            raise ValueError(f"inputs must have shape (n, {self.inputs}), got {batch.shape}")
        u = np.empty((len(batch), OUTPUT_DIM), dtype=np.float32)
        self._batch(batch.ctypes.data, u.ctypes.data, len(batch))
        return u
