"""On-board export (policies.export): C99 and ONNX equal the NumPy path, fly the same, export the same bytes.

The networks: every shipped one (6 state inputs), a small asinh G&CNet, and a goal-conditioned one
(8 inputs: ``add_goal_inputs`` of the shipped ``gcnet_eps0.2``, its goal weights then perturbed so that
the goal changes the throttles).
"""

import ctypes
import hashlib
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
from policies.gcnet import GOAL_NAMES, GCNet, GCNetConfig, GCNetPolicy, add_goal_inputs, load_gcnet, save_gcnet
from quad2d_env import Quad2DConfig
from quad2d_env.dynamics import STATE_NAMES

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


GOAL_SPEED = 3.0
"""Goal velocities (vx_f, vz_f) of the 8-input parity tests: uniform in +-3 m/s, past the courses' pass speeds."""


def _inputs(names: tuple[str, ...], n: int, seed: int) -> np.ndarray:
    """Random inputs of a network reading ``names``: the states of :func:`_states`, then goal velocities if any."""
    states = _states(Quad2DConfig(), n, seed)
    assert names[:6] == STATE_NAMES and names[6:] in ((), GOAL_NAMES), names
    if not names[6:]:
        return states
    goals = np.random.default_rng(seed + 1).uniform(-GOAL_SPEED, GOAL_SPEED, (n, len(GOAL_NAMES)))
    return np.hstack([states, goals.astype(np.float32).astype(np.float64)])


@pytest.fixture(scope="module")
def asinh_net(tmp_path_factory) -> Path:
    """A small G&CNet with asinh features, so that path is tested whatever is shipped."""
    torch.manual_seed(0)
    model = GCNet(GCNetConfig(hidden=(32, 24), asinh_scales=(0.1, 0.1, 0.1, 0.1, 0.05, 0.5), metadata={"eps": 0.2}))
    model.set_normalisation(_states(Quad2DConfig(), 2000, 9))
    path = tmp_path_factory.mktemp("asinh") / "gcnet_small"
    save_gcnet(model, path)
    return path


@pytest.fixture(scope="module")
def goal_net(tmp_path_factory) -> Path:
    """The shipped gcnet_eps0.2 with the goal velocity as inputs 7 and 8 (``add_goal_inputs``), then the first
    layer's goal columns (the goal and its asinh features) perturbed, so that the goal matters."""
    goals = np.random.default_rng(3).uniform(-GOAL_SPEED, GOAL_SPEED, (5000, 2))
    model = add_goal_inputs(load_gcnet(MODELS / "gcnet_eps0.2"), goals)
    cols = [i for i in range(model.config.features) if i % model.config.inputs >= 6]  # [6, 7, 14, 15]
    weight = model.mlp[0].weight
    with torch.no_grad():
        noise = torch.randn(weight.shape[0], len(cols), generator=torch.Generator().manual_seed(4))
        weight[:, cols] += 0.3 * noise.to(weight.dtype)
    path = tmp_path_factory.mktemp("goal") / "gcnet_goal"
    save_gcnet(model, path)
    return path


def _tiny_tensors(inputs: int, outputs: int, hidden: tuple[int, ...], asinh: bool) -> dict[str, np.ndarray]:
    """Weights of a small network from exact rationals (no RNG, no libm), the same numbers on every machine."""

    def values(n: int, k: int) -> np.ndarray:
        return (((np.arange(n) * k) % 101 - 50) / 64.0).astype(np.float32)

    features = inputs * (2 if asinh else 1)
    widths = (features, *hidden, outputs)
    tensors = {
        "input_mean": values(features, 7).astype(np.float64),
        "input_scale": 1.0 + np.abs(values(features, 11)).astype(np.float64),
    }
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        tensors[f"layers.{i}.weight"] = values(a * b, 13 + i).reshape(b, a)
        tensors[f"layers.{i}.bias"] = values(b, 17 + i)
    return tensors


FLOAT_TOL = 3e-4
"""Float exports against the float64 NumPy path: float32 sums, as the networks' own float32 (torch) gives;
the widest shipped network so far (3 x 512) is at 5e-5 in C and 1.1e-4 in onnxruntime, in 0..1 throttles."""
CASES = [p.name for p in SHIPPED] + ["asinh-small", "goal-8-inputs"]


@pytest.fixture(scope="module")
def paths(asinh_net, goal_net) -> dict[str, Path]:
    return {**{p.name: p for p in SHIPPED}, "asinh-small": asinh_net, "goal-8-inputs": goal_net}


@pytest.fixture(scope="module")
def cache(paths, tmp_path_factory):
    """Per model, built once for the module: (network, {real: CPolicy}, 100,000 inputs, their NumPy throttles)."""
    done = {}

    def get(case: str):
        if case not in done:
            path = paths[case]
            net = load_network(path)
            build = tmp_path_factory.mktemp(c_name(path))
            c = {real: CPolicy(net, real=real, build_dir=build) for real in export.REALS}
            inputs = _inputs(net.input_names, 100_000, 0)
            done[case] = (net, c, inputs, net.policy.act(inputs))
        return done[case]

    return get


def test_every_shipped_network_is_found():
    names = {p.name for p in SHIPPED}
    assert {"gcnet_eps0.2", "gcnet_eps0.5"} <= names and any(n.startswith("dagger") for n in names), names


@pytest.mark.parametrize("case", [SHIPPED[0].name, "asinh-small", "goal-8-inputs"])
@pytest.mark.parametrize("flags", [("-O2",), ("-O3", "-march=native")])
def test_export_compiles_warning_free(paths, tmp_path, flags, case):
    """-Wall -Wextra -Werror -pedantic -std=c99, in float and in double, as an object file."""
    path = paths[case]
    _, c = write_c(load_network(path), tmp_path)
    for double in (0, 1):
        compile_c([c], tmp_path / "net.o", [*flags, "-c", f"-D{c_name(path).upper()}_DOUBLE={double}"], shared=False)


def test_goal_inputs_change_the_8_input_test_networks_throttles(goal_net):
    """The 8-input parity cases are not the 6-input function: on the same states, the goal moves the throttles
    away from the shipped network's by far more than the tolerances on more than a tenth of the inputs (its goal
    weights are perturbed; most of the others are saturated bang-bang throttles, 0 or 1 either way)."""
    goal = GCNetPolicy.load(goal_net)
    assert goal.config.inputs == 8
    inputs = _inputs((*STATE_NAMES, *GOAL_NAMES), 2000, 5)
    shipped = GCNetPolicy.load(MODELS / "gcnet_eps0.2").act(inputs[:, :6])
    moved = np.abs(goal.act(inputs) - shipped).max(axis=1)
    assert np.mean(moved > 100 * FLOAT_TOL) > 0.1


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_c_equals_numpy_on_100k_states(cache, case):
    """double: within 1e-5 (it is the output's float rounding, about 3e-8); float: see FLOAT_TOL."""
    net, c, states, ref = cache(case)
    assert states.shape == (100_000, net.inputs)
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
        (u,) = session.run(["u"], {session.get_inputs()[0].name: states.astype(np.float32)})
        assert u.shape == (len(states), 2) and u.dtype == np.float32
        assert np.abs(u - ref).max() <= tol, real


# What a broken or saturated state estimator can hand the on-board forward: huge finite floats up to
# FLT_MAX (1e37 and, in theta, 8e35 used to give NaN throttles in the float C, 3e38 in onnxruntime) and inf.
HUGE = np.array([1e20, 8e35, 1e37, 3e38, np.finfo(np.float32).max, np.inf], dtype=np.float32)
HUGE = np.concatenate([HUGE, -HUGE])


def _poisoned(names: tuple[str, ...], values: np.ndarray) -> np.ndarray:
    """float32 rows of an ordinary input with each position in turn set to each of ``values``, then rows
    with every position at once set to each value."""
    base = _inputs(names, 1, 11)[0].astype(np.float32)
    rows = np.tile(base, (len(names) * len(values), 1))
    for pos in range(len(names)):
        rows[pos * len(values) : (pos + 1) * len(values), pos] = values
    return np.vstack([rows, np.repeat(values[:, None], len(names), axis=1)])


def _onnx_forward(net, real: str, inputs: np.ndarray) -> np.ndarray:
    import onnxruntime as ort

    session = ort.InferenceSession(onnx_model(net, real).SerializeToString(), providers=["CPUExecutionProvider"])
    (u,) = session.run(["u"], {session.get_inputs()[0].name: inputs.astype(np.float32)})
    return u


def _assert_throttles(u: np.ndarray, rows: int) -> None:
    assert u.shape == (rows, 2)
    assert np.all(np.isfinite(u)) and np.all((u >= 0) & (u <= 1)), u[~np.all(np.isfinite(u) & (u >= 0) & (u <= 1), 1)]


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("real", export.REALS)
def test_c_throttles_are_finite_in_0_1_for_huge_and_infinite_inputs_in_every_position(cache, case, real):
    net, c, _, _ = cache(case)
    inputs = _poisoned(net.input_names, HUGE)
    _assert_throttles(c[real].forward(inputs), len(inputs))


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("real", export.REALS)
def test_onnxruntime_throttles_are_finite_in_0_1_for_huge_and_infinite_inputs_in_every_position(cache, case, real):
    net, _, _, _ = cache(case)
    inputs = _poisoned(net.input_names, HUGE)
    _assert_throttles(_onnx_forward(net, real, inputs), len(inputs))


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("real", export.REALS)
def test_nan_in_any_input_gives_zero_throttles_in_c_and_onnxruntime(cache, case, real):
    """The documented answer to a broken state estimate, motors off, from every input position (and all at once)."""
    net, c, _, _ = cache(case)
    inputs = _poisoned(net.input_names, np.array([np.nan, -np.nan], dtype=np.float32))
    np.testing.assert_array_equal(c[real].forward(inputs), 0.0)
    np.testing.assert_array_equal(_onnx_forward(net, real, inputs), 0.0)


@pytest.mark.parametrize("real", export.REALS)
def test_onnx_nan_row_leaves_the_other_rows_of_its_batch_alone(cache, real):
    net, _, states, _ = cache("goal-8-inputs")
    batch = states[:6].astype(np.float32)
    alone = _onnx_forward(net, real, batch)
    batch[2, 4] = np.nan
    u = _onnx_forward(net, real, batch)
    np.testing.assert_array_equal(u[2], 0.0)
    np.testing.assert_array_equal(np.delete(u, 2, axis=0), np.delete(alone, 2, axis=0))


@pytest.mark.parametrize("case", CASES)
def test_input_past_the_limit_gives_the_throttles_at_the_limit(cache, case):
    """As the header says: inf and any finite input past +-input_limit are read as the limit, in C and ONNX."""
    net, c, _, _ = cache(case)
    limit = np.float32(net.input_limit)
    past = np.array([np.inf, np.finfo(np.float32).max, 2 * limit], dtype=np.float32)
    beyond = _poisoned(net.input_names, np.concatenate([past, -past]))
    at = _poisoned(net.input_names, np.array([limit] * len(past) + [-limit] * len(past), dtype=np.float32))
    for real in export.REALS:
        np.testing.assert_array_equal(c[real].forward(beyond), c[real].forward(at))
        np.testing.assert_array_equal(_onnx_forward(net, real, beyond), _onnx_forward(net, real, at))


@pytest.mark.parametrize("case", CASES)
def test_input_limit_is_far_past_any_state(cache, case):
    """The clamp never touches a real input: positions in m, speeds, pitch and goal speeds are far below 1e20."""
    assert cache(case)[0].input_limit >= 1e20


def _float32_numbers(net, inputs: np.ndarray) -> list[np.ndarray]:
    """Every array the float forward computes for ``inputs``, in NumPy float32 (softplus hidden activations)."""
    x = inputs.astype(np.float32)
    if net.asinh_scales:
        x = np.hstack([x, np.arcsinh(x / np.float32(net.asinh_scales))])
    h = (x - net.mean.astype(np.float32)) / net.scale.astype(np.float32)
    numbers = [h]
    for k, (w, b) in enumerate(net.layers):
        h = h @ w.T.astype(np.float32) + b.astype(np.float32)
        numbers.append(h)
        if k < len(net.layers) - 1:
            h = np.logaddexp(np.float32(0), h)
    return numbers


@pytest.mark.parametrize("case", CASES)
def test_magnitude_bound_holds_for_the_float32_forward_at_the_input_limit(cache, case):
    """At the corners of the clamped input box, every float32 number of the forward is within the bound the
    limit is chosen by, and the bound leaves 2^28 to FLT_MAX: no sum can overflow."""
    net = cache(case)[0]
    signs = np.random.default_rng(0).choice([-1.0, 1.0], (2000, net.inputs))
    with np.errstate(over="raise", invalid="raise"):
        numbers = _float32_numbers(net, signs * net.input_limit)
    worst = max(float(np.abs(n).max()) for n in numbers)
    assert worst <= net.magnitude_bound(net.input_limit) <= 2.0**100


def test_network_whose_float_sums_overflow_for_ordinary_inputs_is_refused(tmp_path):
    """Weights near 1e30 would need a clamp below real states: refused rather than clamped silently."""
    tensors = _tiny_tensors(6, 2, (16, 8), False)
    tensors["layers.0.weight"] = tensors["layers.0.weight"] * np.float32(1e30)
    config = mlp.MLPConfig(6, 2, (16, 8), "softplus", "sigmoid", (), (), ())
    mlp.write_network(tmp_path / "huge", config, tensors)
    with pytest.raises(ValueError, match=r"huge\.json: its weights are so large that float sums could overflow"):
        load_network(tmp_path / "huge")


@pytest.mark.parametrize("case", [p.name for p in SHIPPED] + ["goal-8-inputs"])
def test_closed_loop_c_flies_as_numpy(cache, case, config):
    """The float C (what flies on board) and the NumPy path from the same starts: the same arrival times
    (a network that reads a goal flies courses, with the closed-form pass velocities: the same course times)."""
    net, c, _, _ = cache(case)
    if not net.reads_state:
        from evaluate.course_suite import fly_courses
        from policies.waypoint_policy import ClosedFormPassVelocities, WaypointPolicy
        from quad2d_env.courses import named_course, random_course

        courses = [named_course("zigzag"), random_course(3)]
        flown = [
            fly_courses(WaypointPolicy(p, lambda course: ClosedFormPassVelocities(course)), config, courses)
            for p in (net.policy, c["float"])
        ]
        np.testing.assert_array_equal(flown[1]["course_time"], flown[0]["course_time"])
        np.testing.assert_array_equal(flown[1]["gates_passed"], flown[0]["gates_passed"])
        assert flown[0]["gates_passed"].min() >= 1  # real flights through gates, not two drones failing at once
        return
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


# sha256 of the export of _tiny_tensors(6, 2, (16, 8), asinh=True). First recorded before goal inputs existed
# (commit b4d2070), which left them unchanged; recorded again when the forward began to clamp its inputs to
# +-input_limit, answer a NaN input with u = (0, 0) and clamp the throttles (issue 30): the header's comment,
# the INPUT_LIMIT define, the input loop and the output loop changed, and no other line.
SIX_INPUT_SHA256 = {
    "tiny.h": "0b4b6fe02e845da47f1f4bc2b3adf9703ccb58f16d8df5f6c9f049db90a17308",
    "float/tiny.c": "5f5368c50696b53425fe0837d6108fc83511df64210fe18904e21e7f48b506f3",
    "double/tiny.c": "c67aebff4a4f89fafb59652e3832ddcb31580075d156c2417c1f15d9ca002fc9",
}


def _write_tiny(path: Path, inputs: int, outputs: int = 2, output: str = "sigmoid", asinh: bool = False) -> Path:
    scales = (0.1,) * inputs if asinh else ()
    bounds = ((0.0,) * outputs, (1.0,) * outputs) if output == "clip" else ((), ())
    config = mlp.MLPConfig(inputs, outputs, (16, 8), "softplus", output, scales, *bounds)
    mlp.write_network(path, config, _tiny_tensors(inputs, outputs, (16, 8), asinh))
    return path


def test_6_input_c_export_has_its_recorded_bytes(tmp_path):
    """A fixed 6-input network (asinh features) exports to the recorded bytes: no change to the text goes unseen."""
    net = load_network(_write_tiny(tmp_path / "tiny", 6, asinh=True))
    got = {}
    for real in export.REALS:
        h, c = write_c(net, tmp_path / real, real=real)
        got["tiny.h"] = hashlib.sha256(h.read_bytes()).hexdigest()
        got[f"{real}/tiny.c"] = hashlib.sha256(c.read_bytes()).hexdigest()
    assert got == SIX_INPUT_SHA256


def test_8_input_header_declares_input_count_and_names_in_order(goal_net, tmp_path):
    export.main([str(goal_net), "--c", str(tmp_path), "--name", "ctl"])
    header = (tmp_path / "ctl.h").read_text()
    assert "#define CTL_INPUTS 8\n" in header
    assert "void ctl_forward(const float input[8], float u[2]);" in header
    rows = [line.split()[1:3] for line in header.splitlines() if line.startswith(" *   input[")]
    assert rows == [[f"input[{i}]", v] for i, v in enumerate((*STATE_NAMES, *GOAL_NAMES))]
    assert "void ctl_forward(const float input[8], float u[2])\n" in (tmp_path / "ctl.c").read_text()


def test_8_input_onnx_declares_batch_by_8_input_and_its_names(goal_net):
    model = onnx_model(load_network(goal_net))
    (inp,) = model.graph.input
    dims = [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim]
    assert inp.name == "input" and dims == ["batch", 8]
    names = (*STATE_NAMES, *GOAL_NAMES)
    assert {p.key: p.value for p in model.metadata_props}["inputs"] == ",".join(names)
    listed = ", ".join(f"{v} ({export.INPUT_MEANINGS[v]})" for v in names)
    assert f"input: the network's 8 inputs in order, {listed} " in model.graph.doc_string


@pytest.mark.parametrize(
    "kind, inputs, outputs, message",
    [
        ("sigmoid", 7, 2, r"tiny\.json: its inputs are not ones the export can name: .*8 with the goal.*has 7"),
        ("clip", 8, 2, r"tiny\.json: its inputs .*imitation policy reads the 6 state inputs; this one has 8"),
        ("sigmoid", 6, 3, r"tiny\.json: 3 outputs, the export writes the 2 throttles"),
    ],
    ids=["gcnet-7-inputs", "imitation-8-inputs", "3-outputs"],
)
def test_network_the_export_cannot_express_is_refused_naming_what_is_wrong(tmp_path, kind, inputs, outputs, message):
    path = _write_tiny(tmp_path / "tiny", inputs, outputs, kind)
    with pytest.raises(ValueError, match=message):
        load_network(path)
