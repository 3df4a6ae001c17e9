"""On-board export: per-call latency of one single-state forward, footprint, and the STM32F405 arithmetic.

    python benchmarks/bench_export.py [MODEL] [--calls 100000] [--write]

MODEL (default ``policies/models/gcnet_eps0.2``; any network the export takes,
6 state inputs or 8 with a goal velocity) is exported with
``policies.export`` and one input at a time is run through: the C (float, as on
board) at -O2 and at -O3 -march=native, timed inside a small C harness compiled
here (so that no Python call is in the figure; the harness's two
``clock_gettime`` calls are, about 20-40 ns); onnxruntime (one thread); the
NumPy path (``policy.act`` of one float64 state); torch (one thread, no grad).
The inputs are drawn (fixed seed) from :data:`INPUT_RANGES` for the network's
input names. Each row is the median and p99 over ``--calls`` calls after a warm-up. The
footprint is counted from the exported network; whether it fits a Crazyflie-class
microcontroller is arithmetic from it with the stated cycle costs.
``--write`` replaces the export section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sections import cpu_model, publish, utc_stamp  # noqa: E402

from policies.export import C_FLAGS, Network, c_name, compile_c, load_network, onnx_model, write_c  # noqa: E402

BEGIN, END = "<!-- bench_export:begin -->", "<!-- bench_export:end -->"

# STM32F405 (Crazyflie 2.x): Cortex-M4F at 168 MHz, single-precision FPU, 1 MB flash, 192 KB RAM.
MCU: dict[str, Any] = {
    "name": "STM32F405 (Cortex-M4F, 168 MHz)",
    "hz": 168e6,
    "flash": 1024 * 1024,
    "ram": 192 * 1024,
    "loop_hz": 500.0,
}
# Assumed cycle costs there (no SIMD for float): the exported loop's multiply-accumulate is a load of
# the weight, a load and a store of the accumulator and a VFMA; softplus is the export's polynomial
# (about 25 flops and a 14-cycle VDIV); asinhf and tanhf are newlib's.
CYCLES = {"mac": 5, "softplus": 45, "other activation": 120, "asinhf": 200, "tanhf": 120}
CODE_BYTES = 4096  # a generous bound on the forward's code in Thumb-2 (the host object's is below it)
INPUT_RANGES = {"x": 10.0, "z": 10.0, "vx": 5.0, "vz": 5.0, "theta": np.pi / 3, "q": 0.01, "vx_f": 3.0, "vz_f": 3.0}
"""Half-width of the uniform range each input is drawn from, by the network's input names (SI units)."""

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "NAME.h"

static int cmp(const void *a, const void *b)
{
    const long x = *(const long *)a, y = *(const long *)b;
    return (x > y) - (x < y);
}

/* Times NAME_forward one input at a time over inputs drawn (fixed seed) from +-half. */
int main(int argc, char **argv)
{
    const long n = argc > 1 ? atol(argv[1]) : 100000, warm = 10000;
    static const float half[N_INPUTS] = {HALF_RANGES};
    static float s[4096][N_INPUTS];
    long *t = malloc(sizeof(long) * (size_t)n), k;
    unsigned long lcg = 12345u;
    float u[2], sum = 0.0f;
    struct timespec a, b;
    int i;
    if (!t)
        return 1;
    for (k = 0; k < 4096; ++k)
        for (i = 0; i < N_INPUTS; ++i) {
            lcg = lcg * 6364136223846793005ul + 1442695040888963407ul;
            s[k][i] = half[i] * (2.0f * (float)((lcg >> 40) & 0xFFFFFF) / 16777216.0f - 1.0f);
        }
    for (k = 0; k < warm; ++k) {
        NAME_forward(s[k & 4095], u);
        sum += u[0];
    }
    for (k = 0; k < n; ++k) {
        clock_gettime(CLOCK_MONOTONIC, &a);
        NAME_forward(s[k & 4095], u);
        clock_gettime(CLOCK_MONOTONIC, &b);
        sum += u[0] + u[1];
        t[k] = (b.tv_sec - a.tv_sec) * 1000000000L + (b.tv_nsec - a.tv_nsec);
    }
    qsort(t, (size_t)n, sizeof(long), cmp);
    printf("{\"median_ns\": %ld, \"p99_ns\": %ld, \"checksum\": %g}\n", t[n / 2], t[n * 99 / 100], (double)sum);
    free(t);
    return 0;
}
"""


def input_ranges(net: Network) -> np.ndarray:
    """The half-widths of :data:`INPUT_RANGES` for ``net``'s inputs, in order."""
    missing = [v for v in net.input_names if v not in INPUT_RANGES]
    if missing:
        raise ValueError(f"{net.source}: no benchmark range for the inputs {missing}; add them to INPUT_RANGES")
    return np.array([INPUT_RANGES[v] for v in net.input_names])


def c_latency(net: Network, flags: list[str], calls: int, build: Path, real: str = "float") -> dict:
    """Median and p99 (us) of the exported forward, compiled with ``flags``, timed by the C harness."""
    name = c_name(net.source)
    _, c = write_c(net, build, name, real)
    harness = build / "harness.c"
    half = ", ".join(str(np.float32(v)) + "f" for v in input_ranges(net))  # shortest float digits
    harness.write_text(HARNESS.replace("NAME", name).replace("N_INPUTS", str(net.inputs)).replace("HALF_RANGES", half))
    exe = build / f"harness_{'_'.join(f.strip('-').replace('=', '') for f in flags)}_{real}"
    compile_c([c, harness], exe, [*flags, f"-I{build}"], shared=False)
    out = json.loads(subprocess.run([str(exe), str(calls)], capture_output=True, text=True, check=True).stdout)
    return {"median_us": out["median_ns"] / 1e3, "p99_us": out["p99_ns"] / 1e3}


def python_latency(call, states: list, calls: int) -> dict:
    """Median and p99 (us) of ``call(state)`` over ``calls`` calls, each timed alone."""
    for k in range(min(calls, 2000)):  # warm-up
        call(states[k % len(states)])
    times = np.empty(calls, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(calls):
        s = states[k % len(states)]
        t0 = clock()
        call(s)
        times[k] = clock() - t0
    return {"median_us": float(np.median(times)) / 1e3, "p99_us": float(np.percentile(times, 99)) / 1e3}


def torch_forward(net: Network):
    """A torch callable of one state: the G&CNet module itself, or the imitation MLP rebuilt from its weights."""
    import torch

    torch.set_num_threads(1)
    model = getattr(net.policy, "model", None)
    if model is None:
        acts = {"softplus": torch.nn.Softplus, "relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}
        layers: list[torch.nn.Module] = []
        for k, (w, b) in enumerate(net.layers):
            lin = torch.nn.Linear(w.shape[1], w.shape[0])
            lin.weight.data, lin.bias.data = (
                torch.from_numpy(w.astype(np.float32)),
                torch.from_numpy(b.astype(np.float32)),
            )
            layers += [lin] + ([acts[net.activation]()] if k < len(net.layers) - 1 else [])
        mlp = torch.nn.Sequential(*layers).eval()
        mean, scale = torch.from_numpy(net.mean.astype(np.float32)), torch.from_numpy(net.scale.astype(np.float32))
        low, high = torch.tensor(net.low), torch.tensor(net.high)

        def model(x):
            return torch.clamp(mlp((x.float() - mean) / scale), low, high)

    def call(state: np.ndarray):
        with torch.no_grad():
            return model(torch.from_numpy(state[None]))

    return call


def footprint(net: Network, build: Path) -> dict:
    """Counts of the exported network, and the host object's size at -O2."""
    name = c_name(net.source)
    _, c = write_c(net, build, name)
    obj = compile_c([c], build / f"{name}.o", ["-O2", "-c"], shared=False)
    try:  # Berkeley format: text (code and const data), data, bss
        text = int(
            subprocess.run(["size", str(obj)], capture_output=True, text=True, check=True)
            .stdout.splitlines()[1]
            .split()[0]
        )
    except (OSError, subprocess.CalledProcessError, IndexError, ValueError):
        text = None
    return {
        "parameters": net.parameters,
        "constant_bytes": 4 * net.constants,
        "working_bytes": 4 * net.work_floats,
        "macs": net.macs,
        "softplus": net.transcendentals - len(net.asinh_scales) - (2 if net.output == "sigmoid" else 0),
        "asinhf": len(net.asinh_scales),
        "tanhf": 2 if net.output == "sigmoid" else 0,
        "host_object_text_bytes": text,
    }


def mcu_fit(net: Network, fp: dict) -> dict:
    hidden = fp["softplus"]
    act_cycles = CYCLES["softplus"] if net.activation == "softplus" else CYCLES["other activation"]
    if net.activation == "relu":
        act_cycles = 2
    cycles = (
        fp["macs"] * CYCLES["mac"]
        + hidden * act_cycles
        + fp["asinhf"] * CYCLES["asinhf"]
        + fp["tanhf"] * CYCLES["tanhf"]
    )
    ms = cycles / MCU["hz"] * 1e3
    period_ms = 1e3 / MCU["loop_hz"]
    flash = fp["constant_bytes"] + CODE_BYTES
    return {
        "cycles": cycles,
        "ms": ms,
        "loop_share": ms / period_ms,
        "flash_bytes": flash,
        "flash_share": flash / MCU["flash"],
        "ram_share": fp["working_bytes"] / MCU["ram"],
        "fits": bool(ms <= period_ms and flash <= MCU["flash"] and fp["working_bytes"] <= MCU["ram"]),
    }


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", nargs="?", default="policies/models/gcnet_eps0.2")
    parser.add_argument("--calls", type=int, default=100_000, help="timed calls per row (at least 100,000)")
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md and benchmarks/results/")
    args = parser.parse_args(argv)
    if args.calls < 100_000:
        parser.error("--calls must be at least 100,000 (the issue's figure)")
    import onnxruntime as ort

    net = load_network(args.model)
    rng = np.random.default_rng(0)
    box = input_ranges(net)
    states64 = [s for s in rng.uniform(-box, box, (4096, net.inputs))]
    states32 = [s.astype(np.float32)[None] for s in states64]
    rows = []
    with tempfile.TemporaryDirectory(prefix="quad2d-bench-export-") as tmp:
        build = Path(tmp)
        for label, flags in (
            ("C float, gcc -O2", ["-O2"]),
            ("C float, gcc -O3 -march=native", ["-O3", "-march=native"]),
        ):
            rows.append({"what": label, **c_latency(net, flags, args.calls, build)})
        rows.append(
            {
                "what": "C double, gcc -O3 -march=native (reference arithmetic)",
                **c_latency(net, ["-O3", "-march=native"], args.calls, build, "double"),
            }
        )
        options = ort.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = 1
        session = ort.InferenceSession(onnx_model(net).SerializeToString(), options, providers=["CPUExecutionProvider"])
        onnx_input = session.get_inputs()[0].name
        rows.append(
            {
                "what": f"onnxruntime {ort.__version__} (float, 1 thread)",
                **python_latency(lambda s: session.run(["u"], {onnx_input: s}), states32, args.calls),
            }
        )
        rows.append(
            {
                "what": f"NumPy {np.__version__} (policy.act, float64)",
                **python_latency(net.policy.act, states64, args.calls),
            }
        )
        import torch

        rows.append(
            {
                "what": f"torch {torch.__version__} (float32, 1 thread)",
                **python_latency(torch_forward(net), states64, args.calls),
            }
        )
        fp = footprint(net, build)
    fit = mcu_fit(net, fp)
    table = pd.DataFrame(rows)
    table["calls"] = args.calls
    c_best = table.loc[table.what.str.startswith("C float, gcc -O3"), "median_us"].item()
    numpy_us = table.loc[table.what.str.startswith("NumPy"), "median_us"].item()
    stamp = utc_stamp()
    try:
        model_label = str(Path(args.model).resolve().relative_to(ROOT))
    except ValueError:
        model_label = str(args.model)
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    widths = " x ".join(str(w) for w in net.widths)
    md = "\n".join(
        [
            "## On-board export: latency and footprint",
            "",
            f"Measured {stamp} on {cpu_model()}, {os.cpu_count()} cores (load average {load} while measuring), "
            f"Python {platform.python_version()}, gcc flags `{' '.join(C_FLAGS)}` plus those named, with "
            f"`python benchmarks/bench_export.py {model_label} --calls {args.calls}` (results also in "
            "`benchmarks/results/export_latency.csv`). Network: "
            f"`{model_label}` ({net.kind}, {net.inputs} inputs {', '.join(net.input_names)}, layers {widths}, "
            f"{net.activation}, "
            f"{'asinh input features, ' if net.asinh_scales else ''}{fp['parameters']:,} parameters). "
            "One single-state forward per call, median and p99 over the calls; the C is timed in a C harness "
            "(its clock reads included, about 20-40 ns), the others from Python.",
            "",
            table.to_markdown(index=False, floatfmt=".2f"),
            "",
            f"Targets (at most 25k parameters: {'yes' if fp['parameters'] <= 25_000 else 'no'}, {fp['parameters']:,}): "
            f"C at most 2 us: **{c_best:.2f} us** ({'met' if c_best <= 2 else 'not met'}); NumPy single-state at most "
            f"10 us: **{numpy_us:.2f} us** ({'met' if numpy_us <= 10 else 'not met'}).",
            "",
            f"Footprint: {fp['constant_bytes']:,} bytes of float constants (weights, biases, normalisation"
            f"{', asinh scales' if net.asinh_scales else ''}), {fp['working_bytes']:,} bytes of working memory "
            f"(two stack buffers of the widest layer; nothing else, no heap), {fp['macs']:,} multiply-accumulates, "
            f"{fp['softplus']} hidden activations, {fp['asinhf']} asinhf and {fp['tanhf']} tanhf per call"
            + (
                f"; the x86-64 object at -O2 is {fp['host_object_text_bytes']:,} bytes of text (code and constants)."
                if fp["host_object_text_bytes"]
                else "."
            ),
            "",
            f"{MCU['name']}, 1 MB flash, 192 KB RAM, a {MCU['loop_hz']:.0f} Hz loop, by arithmetic: assuming "
            f"{CYCLES['mac']} cycles per multiply-accumulate (no float SIMD: load the weight, load and store the "
            f"accumulator, VFMA), {CYCLES['softplus']} per softplus (the export's polynomial with one VDIV), "
            f"{CYCLES['asinhf']} per asinhf and {CYCLES['tanhf']} per tanhf (newlib), a forward is "
            f"{fit['cycles']:,.0f} cycles = **{fit['ms']:.2f} ms**, {100 * fit['loop_share']:.0f} % of the "
            f"{1e3 / MCU['loop_hz']:.0f} ms period; flash {fit['flash_bytes']:,} bytes with {CODE_BYTES} for code "
            f"({100 * fit['flash_share']:.1f} % of 1 MB; the weights stay in flash as const); RAM "
            f"{fp['working_bytes']:,} bytes of stack ({100 * fit['ram_share']:.2f} % of 192 KB). "
            f"**{'Fits' if fit['fits'] else 'Does not fit'}.**",
        ]
    )
    if args.write:
        out_dir = ROOT / "benchmarks" / "results"
        out_dir.mkdir(parents=True, exist_ok=True)
        table.assign(model=model_label, date=stamp).to_csv(out_dir / "export_latency.csv", index=False)
        pd.DataFrame([{**fp, **{f"mcu_{k}": v for k, v in fit.items()}, "model": model_label, "date": stamp}]).to_csv(
            out_dir / "export_footprint.csv", index=False
        )
    publish(md, BEGIN, END, args.write)
    return table


if __name__ == "__main__":
    main()
