"""On-board export (policies.export): C99 and ONNX equal the NumPy path, fly the same, export the same bytes."""

import ctypes
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from evaluate.rollout import fly_batch
from evaluate.suites import box_starts
from policies import export, mlp
from policies.export import CPolicy, c_name, compile_c, load_network, onnx_model, write_c, write_onnx
from policies.gcnet import GCNet, GCNetConfig, save_gcnet
from quad2d_env import Quad2DConfig

MODELS = Path(__file__).resolve().parents[1] / "policies" / "models"
SHIPPED = sorted(
    p.with_suffix("")
    for p in MODELS.glob("*.json")
    if json.loads(p.read_text()).get("format") in (mlp.FORMAT, *mlp.LEGACY_FORMATS)
)


def _states(config: Quad2DConfig, n: int, seed: int) -> np.ndarray:
    """Relative states over the flight box: positions anywhere in it, speeds and pitch past the start box."""
    box = np.asarray(config.initial_box)
    fx, fz = config.flight_box
    low = [-fx, -fz, *(1.5 * box[2:5, 0]), -2.0]
    high = [fx, fz, *(1.5 * box[2:5, 1]), 2.0]
    # float32 first: the exports take float states, so both sides see the same numbers
    return np.random.default_rng(seed).uniform(low, high, (n, 6)).astype(np.float32).astype(np.float64)


@pytest.fixture(scope="module")
def asinh_net(tmp_path_factory) -> Path:
    """A small G&CNet with asinh features, so that path is tested whatever is shipped."""
    torch.manual_seed(0)
    model = GCNet(GCNetConfig(hidden=(32, 24), asinh_scales=(0.1, 0.1, 0.1, 0.1, 0.05, 0.5), metadata={"eps": 0.2}))
    model.set_normalisation(_states(Quad2DConfig(), 2000, 9))
    path = tmp_path_factory.mktemp("asinh") / "gcnet_small"
    save_gcnet(model, path)
    return path


FLOAT_TOL = 3e-4
"""Float exports against the float64 NumPy path: float32 sums, as the networks' own float32 (torch) gives;
the widest shipped network so far (3 x 512) is at 5e-5 in C and 1.1e-4 in onnxruntime, in 0..1 throttles."""
CASES = [p.name for p in SHIPPED] + ["asinh-small"]


@pytest.fixture(scope="module")
def cache(asinh_net, tmp_path_factory):
    """Per model, built once for the module: (network, {real: CPolicy}, 100,000 states, their NumPy throttles)."""
    paths = {**{p.name: p for p in SHIPPED}, "asinh-small": asinh_net}
    done = {}

    def get(case: str):
        if case not in done:
            path = paths[case]
            net = load_network(path)
            build = tmp_path_factory.mktemp(c_name(path))
            c = {real: CPolicy(net, real=real, build_dir=build) for real in export.REALS}
            states = _states(Quad2DConfig(), 100_000, 0)
            done[case] = (net, c, states, net.policy.act(states))
        return done[case]

    return get


def test_every_shipped_network_is_found():
    names = {p.name for p in SHIPPED}
    assert {"gcnet_eps0.2", "gcnet_eps0.5"} <= names and any(n.startswith("dagger") for n in names), names


@pytest.mark.parametrize("flags", [("-O2",), ("-O3", "-march=native")])
def test_export_compiles_warning_free(asinh_net, tmp_path, flags):
    """-Wall -Wextra -Werror -pedantic -std=c99, in float and in double, as an object file."""
    for path in (SHIPPED[0], asinh_net):
        _, c = write_c(load_network(path), tmp_path)
        for double in (0, 1):
            compile_c(
                [c], tmp_path / "net.o", [*flags, "-c", f"-D{c_name(path).upper()}_DOUBLE={double}"], shared=False
            )


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_c_equals_numpy_on_100k_states(cache, case):
    """double: within 1e-5 (it is the output's float rounding, about 3e-8); float: see FLOAT_TOL."""
    net, c, states, ref = cache(case)
    assert np.abs(c["double"].act(states) - ref).max() <= 1e-5
    assert np.abs(c["float"].act(states) - ref).max() <= FLOAT_TOL
    np.testing.assert_allclose(c["double"].act(states[7]), ref[7], atol=1e-5)  # the single-state call


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_onnxruntime_equals_numpy_on_100k_states(cache, case):
    import onnxruntime as ort

    net, _, states, ref = cache(case)
    for real, tol in (("double", 1e-5), ("float", FLOAT_TOL)):
        session = ort.InferenceSession(onnx_model(net, real).SerializeToString(), providers=["CPUExecutionProvider"])
        (u,) = session.run(["u"], {"state": states.astype(np.float32)})
        assert u.shape == (len(states), 2) and u.dtype == np.float32
        assert np.abs(u - ref).max() <= tol, real


@pytest.mark.parametrize("case", [p.name for p in SHIPPED])
def test_closed_loop_c_flies_as_numpy(cache, case, config):
    """The float C (what flies on board) and the NumPy path from the same starts: the same arrival times."""
    net, c, _, _ = cache(case)
    starts = box_starts(config, 20, 5)
    ref = fly_batch(net.policy, config, starts, np.zeros(2))
    got = fly_batch(c["float"], config, starts, np.zeros(2))
    np.testing.assert_array_equal(got.arrival_time, ref.arrival_time)
    np.testing.assert_array_equal(got.held, ref.held)


def test_fast_float_softplus_is_within_3_ulp(tmp_path):
    src = tmp_path / "sp.c"
    src.write_text(
        "#include <math.h>\n#include <string.h>\n"
        "void sp(float *h, long n)\n{\n    long i;\n    for (i = 0; i < n; ++i) {"
        f"{export.FAST_SOFTPLUS}    }}\n}}\n"
    )
    lib = ctypes.CDLL(str(compile_c([src], tmp_path / "libsp.so", ["-O3", "-march=native"])))
    x = np.concatenate([np.linspace(-200, 200, 400_001), [0.0, 87.0, -87.0, 88.5, -88.5, 1e30, -1e30, 3e38, -3e38]])
    x = x.astype(np.float32)
    h = x.copy()
    lib.sp(ctypes.c_void_p(h.ctypes.data), ctypes.c_long(len(h)))
    ref = np.float32(np.logaddexp(0.0, x.astype(np.float64)))
    big = ref > 1e-30  # below it the exact value is denormal and the export's ~0 is as good
    assert np.all(np.abs(h - ref)[big] <= 3 * np.spacing(ref[big]))
    assert np.all(np.abs(h[~big]) <= 1e-30)


def _copy(src: Path, dst: Path) -> Path:
    for suffix in (".json", ".safetensors"):
        shutil.copy(src.with_name(src.name + suffix), dst.with_name(dst.name + suffix))
    return dst


def test_reexport_gives_identical_bytes(asinh_net, tmp_path):
    """Twice, and from a copy elsewhere: the same C and ONNX bytes (no dates, no absolute paths)."""
    (tmp_path / "elsewhere").mkdir()
    copy = _copy(asinh_net, tmp_path / "elsewhere" / asinh_net.name)
    outs = []
    for k, path in enumerate((asinh_net, asinh_net, copy)):
        net = load_network(path)
        h, c = write_c(net, tmp_path / f"c{k}")
        o = write_onnx(net, tmp_path / f"m{k}.onnx")
        outs.append((h.read_bytes(), c.read_bytes(), o.read_bytes()))
    assert outs[0] == outs[1] == outs[2]


def test_corrupt_or_mismatched_model_is_refused(asinh_net, tmp_path, capsys):
    bad = _copy(asinh_net, tmp_path / "bad")
    weights = bad.with_name("bad.safetensors")
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0xFF  # one weight's bytes: the recorded sha256 no longer matches
    weights.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"bad\.safetensors.*sha256"):
        load_network(bad)
    with pytest.raises(SystemExit) as exc:
        export.main([str(bad), "--c", str(tmp_path / "out")])
    assert exc.value.code == 2 and "bad.safetensors" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # nothing written from a refused model

    meta = _copy(asinh_net, tmp_path / "wide").with_name("wide.json")
    header = json.loads(meta.read_text())
    header["config"]["hidden"] = [64, 24]  # the description no longer matches the tensors
    meta.write_text(json.dumps(header))
    with pytest.raises(ValueError, match=r"wide"):
        load_network(tmp_path / "wide")

    other = _copy(asinh_net, tmp_path / "other").with_name("other.json")
    other.write_text(json.dumps({**header, "format": "something-else"}))
    with pytest.raises(ValueError, match=r"other\.json.*format 'something-else'"):
        load_network(tmp_path / "other")

    (tmp_path / "broken.json").write_text("{not json")
    shutil.copy(weights, tmp_path / "broken.safetensors")
    with pytest.raises(ValueError, match=r"broken\.json"):
        load_network(tmp_path / "broken")
    with pytest.raises(FileNotFoundError, match=r"missing\.json"):
        load_network(tmp_path / "missing")


def test_cli_writes_c_and_onnx_and_names_a_missing_file(asinh_net, tmp_path, capsys):
    export.main([str(asinh_net), "--c", str(tmp_path / "c"), "--onnx", str(tmp_path / "net.onnx"), "--name", "ctl"])
    header = (tmp_path / "c" / "ctl.h").read_text()
    assert "void ctl_forward(const float state[6], float u[2]);" in header
    assert (tmp_path / "c" / "ctl.c").is_file() and (tmp_path / "net.onnx").stat().st_size > 0
    with pytest.raises(SystemExit) as exc:
        export.main([str(tmp_path / "nothing"), "--c", str(tmp_path / "c")])
    assert exc.value.code == 2 and "nothing.json" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        export.main([str(asinh_net)])  # neither --c nor --onnx
