"""The G&CNet model: paper architecture, safe files, NumPy path equal to torch."""

import hashlib
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from policies.gcnet import GCNet, GCNetConfig, GCNetPolicy, load_gcnet, model_files, save_gcnet

MODELS = Path(__file__).resolve().parents[1] / "policies" / "models"


def _states(n, seed):
    """Relative states spread like the paper's box (positions, velocities, pitch, a near-zero rate)."""
    return np.random.default_rng(seed).normal(size=(n, 6)) * [10, 10, 5, 5, 1, 0.01]


def _model(seed=0, **kw):
    torch.manual_seed(seed)
    model = GCNet(GCNetConfig(**kw))
    model.set_normalisation(_states(500, seed))
    return model


def test_default_architecture_is_the_papers():
    model = GCNet()
    linear = [m for m in model.mlp if isinstance(m, torch.nn.Linear)]
    assert [(lin.in_features, lin.out_features) for lin in linear] == [(6, 100), (100, 100), (100, 100), (100, 2)]
    assert all(isinstance(m, torch.nn.Softplus) for m in model.mlp if not isinstance(m, torch.nn.Linear))
    out = model(torch.randn(1000, 6) * 100)
    assert out.min() >= 0 and out.max() <= 1  # sigmoid outputs


@pytest.mark.parametrize("activation", ["softplus", "relu", "tanh", "elu", "silu"])
def test_numpy_inference_equals_torch(activation):
    model = _model(activation=activation, hidden=(32, 16))
    obs = _states(256, 1)
    with torch.no_grad():
        ref = model(torch.from_numpy(obs)).numpy()
    policy = GCNetPolicy(model)
    np.testing.assert_allclose(policy.act(obs), ref, atol=1e-6)
    np.testing.assert_allclose(policy.act(obs[0]), ref[0], atol=1e-6)


def test_saved_model_reloads_to_identical_outputs(tmp_path):
    model = _model(metadata={"eps": 0.2, "seed": 0})
    save_gcnet(model, tmp_path / "net")
    loaded = load_gcnet(tmp_path / "net")
    obs = torch.randn(64, 6, dtype=torch.float64)
    with torch.no_grad():
        assert torch.equal(model(obs), loaded(obs))
    assert loaded.config.metadata == {"eps": 0.2, "seed": 0}
    assert GCNetPolicy(loaded).name == "G&CNet(eps=0.2)"


def test_missing_weights_file_gives_a_clear_error(tmp_path):
    save_gcnet(_model(), tmp_path / "net")
    (tmp_path / "net.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="net.safetensors"):
        load_gcnet(tmp_path / "net")


def test_corrupt_weights_file_gives_a_clear_error(tmp_path):
    save_gcnet(_model(), tmp_path / "net")
    (tmp_path / "net.safetensors").write_bytes(b"\x00garbage" * 10)
    with pytest.raises(ValueError, match="corrupt G&CNet weights"):
        load_gcnet(tmp_path / "net.json")


def test_weights_that_do_not_fit_the_architecture_are_refused(tmp_path):
    save_gcnet(_model(), tmp_path / "net")
    meta = json.loads((tmp_path / "net.json").read_text())
    meta["config"]["hidden"] = [50, 50, 50]
    (tmp_path / "net.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="do not match"):
        load_gcnet(tmp_path / "net")
    with pytest.raises(ValueError, match="do not match"):
        GCNetPolicy.load(tmp_path / "net")


def test_the_numpy_loader_flies_the_same_network_as_the_torch_model(tmp_path):
    model = _model(metadata={"eps": 0.5})
    save_gcnet(model, tmp_path / "net")
    obs = np.random.default_rng(3).normal(size=(32, 6))
    policy = GCNetPolicy.load(tmp_path / "net")
    np.testing.assert_array_equal(policy.act(obs), GCNetPolicy(model).act(obs))
    assert policy.name == "G&CNet(eps=0.5)" and policy.config == model.config
    with torch.no_grad():  # and the torch model it rebuilds on request is that network
        np.testing.assert_allclose(
            policy.model(torch.from_numpy(obs)).numpy(), model(torch.from_numpy(obs)).numpy(), rtol=0, atol=1e-15
        )


def test_flying_a_shipped_gcnet_needs_numpy_but_never_imports_torch():
    code = (
        "import sys, numpy as np, gymnasium as gym, quad2d_env\n"
        "from policies.gcnet import GCNetPolicy\n"
        "from evaluate.registry import shipped_gcnet\n"
        "policy = GCNetPolicy.load(shipped_gcnet(0.2))\n"
        "env = gym.make('Quad2DTarget-v0')\n"
        "obs, _ = env.reset(seed=0)\n"
        "for _ in range(50):\n"
        "    obs, *_ = env.step(policy.act(np.asarray(obs, np.float64)))\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert out.stdout.strip().splitlines()[-1] == "False", out.stderr


def test_loading_never_unpickles(tmp_path):
    """A pickle under the weights' name is rejected, not executed."""
    import pickle

    save_gcnet(_model(), tmp_path / "net")
    (tmp_path / "net.safetensors").write_bytes(pickle.dumps({"mlp.0.weight": "boom"}))
    with pytest.raises(ValueError, match="corrupt"):
        load_gcnet(tmp_path / "net")


def test_bad_architecture_is_refused():
    with pytest.raises(ValueError, match="activation"):
        GCNetConfig(activation="swish42")
    with pytest.raises(ValueError, match="hidden"):
        GCNetConfig(hidden=(100, 0))


def test_model_prefixes_with_dots_keep_their_names(tmp_path):
    a, b = _model(0, metadata={"eps": 0.2}), _model(1, metadata={"eps": 0.5})
    save_gcnet(a, tmp_path / "gcnet_eps0.2")
    save_gcnet(b, tmp_path / "gcnet_eps0.5")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "gcnet_eps0.2.json",
        "gcnet_eps0.2.safetensors",
        "gcnet_eps0.5.json",
        "gcnet_eps0.5.safetensors",
    ]
    assert load_gcnet(tmp_path / "gcnet_eps0.5").config.metadata["eps"] == 0.5
    assert load_gcnet(tmp_path / "gcnet_eps0.2.safetensors").config.metadata["eps"] == 0.2


ASINH = (0.1, 0.1, 0.1, 0.1, 0.05, 0.5)


def test_asinh_features_double_the_first_layer_and_are_standardised():
    model = _model(asinh_scales=ASINH, hidden=(16,))
    assert model.mlp[0].in_features == 12
    states = _states(500, 0)
    with torch.no_grad():
        z = model.normalise(torch.from_numpy(states)).numpy()
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=1e-12)
    # the asinh features resolve a centimetre where the plain ones see almost nothing
    near = torch.tensor([[0.0] * 6, [0.01, 0, 0, 0, 0, 0]], dtype=torch.float64)
    with torch.no_grad():
        dz = (model.normalise(near)[1] - model.normalise(near)[0]).abs().numpy()
    assert dz[6] > 20 * dz[0]


def test_asinh_model_numpy_path_and_files_match_torch(tmp_path):
    model = _model(asinh_scales=ASINH, hidden=(32, 16), metadata={"eps": 0.2})
    save_gcnet(model, tmp_path / "net")
    loaded = load_gcnet(tmp_path / "net")
    assert loaded.config.asinh_scales == ASINH
    obs = _states(256, 1)
    with torch.no_grad():
        ref = model(torch.from_numpy(obs)).numpy()
        assert np.array_equal(loaded(torch.from_numpy(obs)).numpy(), ref)
    np.testing.assert_allclose(GCNetPolicy(loaded).act(obs), ref, atol=1e-6)
    np.testing.assert_allclose(GCNetPolicy(loaded).act(obs[3]), ref[3], atol=1e-6)


def test_models_saved_before_asinh_features_still_load(tmp_path):
    save_gcnet(_model(), tmp_path / "net")
    meta = json.loads((tmp_path / "net.json").read_text())
    del meta["config"]["asinh_scales"]
    (tmp_path / "net.json").write_text(json.dumps(meta))
    assert load_gcnet(tmp_path / "net").config.asinh_scales == ()


@pytest.mark.parametrize("scales", [(0.1,) * 5, (0.1, 0.1, 0.1, 0.1, 0.0, 0.5), (0.1, 0.1, 0.1, 0.1, float("nan"), 1)])
def test_bad_asinh_scales_are_refused(scales):
    with pytest.raises(ValueError, match="asinh_scales"):
        GCNetConfig(asinh_scales=scales)


def test_weights_with_nan_are_refused_on_saving_and_on_load(tmp_path):
    from safetensors.numpy import load_file, save_file

    model = _model()
    with torch.no_grad():
        model.mlp[-1].bias[1] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite weights .*layers\.3\.bias"):  # mlp.6 is linear layer 3
        save_gcnet(model, tmp_path / "bad")
    weights, meta = save_gcnet(_model(), tmp_path / "net")
    tensors = load_file(str(weights))
    tensors["layers.3.bias"][1] = np.nan
    save_file(tensors, str(weights))
    header = json.loads(meta.read_text())
    header["weights_sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()  # as if saved so
    meta.write_text(json.dumps(header))
    with pytest.raises(ValueError, match=r"non-finite weights .*layers\.3\.bias"):
        GCNetPolicy.load(tmp_path / "net")


def test_weights_edited_in_place_with_the_same_size_are_refused_by_the_recorded_hash(tmp_path):
    from safetensors.torch import load_file, save_file

    weights, meta = save_gcnet(_model(), tmp_path / "net")
    assert json.loads(meta.read_text())["weights_sha256"] == hashlib.sha256(weights.read_bytes()).hexdigest()
    size = weights.stat().st_size
    tensors = load_file(str(weights))
    tensors["layers.3.bias"] = torch.full_like(tensors["layers.3.bias"], 20.0)  # flies [1, 1]
    save_file(tensors, str(weights))
    assert weights.stat().st_size == size
    with pytest.raises(ValueError, match="does not match the sha256 recorded in"):
        GCNetPolicy.load(tmp_path / "net")


def test_saved_files_have_the_usual_mode_not_0600(tmp_path):
    old = os.umask(0o022)
    try:
        weights, meta = save_gcnet(_model(), tmp_path / "net")
    finally:
        os.umask(old)
    assert stat.S_IMODE(weights.stat().st_mode) == 0o644 and stat.S_IMODE(meta.stat().st_mode) == 0o644


def test_nan_metadata_is_written_as_json_null():
    from policies.model_files import json_safe

    assert json.loads(
        json.dumps(json_safe({"mae": [{"mae_u1": float("nan"), "pairs": 0}], "x": float("inf")}), allow_nan=False)
    ) == {"mae": [{"mae_u1": None, "pairs": 0}], "x": None}


@pytest.mark.parametrize("name", ["gcnet_eps0.2", "gcnet_eps0.5"])
def test_shipped_gcnets_record_the_hash_of_their_weights_and_load(name):
    weights, meta = model_files(MODELS / name)
    assert json.loads(meta.read_text())["weights_sha256"] == hashlib.sha256(weights.read_bytes()).hexdigest()
    GCNetPolicy.load(MODELS / name)


@pytest.mark.parametrize(
    "bad, phrase",
    [
        (np.array([1.0, np.nan, 0, 0, 0, 0]), "must be finite"),
        (np.array([[0.0] * 6, [np.inf, 0, 0, 0, 0, 0]]), r"row\(s\) \[1\]"),
        (np.zeros(5), r"shape \(6,\) or \(n, 6\), got shape \(5,\)"),
        (None, r"shape \(6,\) or \(n, 6\) of real numbers, got None"),
        (np.zeros((2, 3, 6)), r"got shape \(2, 3, 6\)"),
        (np.zeros(6, dtype=complex), "real numbers, got dtype complex128"),
    ],
)
def test_gcnet_policy_refuses_nan_inf_and_wrong_shapes_naming_the_expected_shape(bad, phrase):
    net = GCNetPolicy(_model())
    with pytest.raises(ValueError, match=phrase):
        net(bad)
