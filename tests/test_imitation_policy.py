"""The exported imitation policy loader: NumPy inference, clipping, shipped files, refusals.

Collected in both installs: the loader must work without imitation (the
leaderboard runs in the modern install).
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from policies.imitation_policy import ImitationPolicy, load_mlp_policy, model_files, save_mlp_policy

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ["bc_imitation_eps0.2", "dagger_eps0.2"]
OBS_SCALE = np.array([10, 10, 5, 5, 1, 0.01])


def _layers(rng, widths=(6, 8, 8, 2)):
    return [(rng.normal(size=(o, i)) / np.sqrt(i), rng.normal(size=o)) for i, o in zip(widths[:-1], widths[1:])]


def _saved(tmp_path, rng=None, **kw):
    rng = np.random.default_rng(0) if rng is None else rng
    layers = kw.pop("layers", _layers(rng))
    path = tmp_path / "policy"
    save_mlp_policy(
        path,
        layers,
        kw.pop("mean", rng.normal(size=6)),
        kw.pop("scale", OBS_SCALE),
        metadata={"name": "test", "eps": 0.2},
        **kw,
    )
    return path, layers


def test_linear_policy_acts_as_the_clipped_affine_map_of_the_standardised_observation(tmp_path):
    rng = np.random.default_rng(1)
    W, b = rng.normal(size=(2, 6)), rng.normal(size=2)
    mean = rng.normal(size=6)
    path, _ = _saved(tmp_path, layers=[(W, b)], mean=mean)
    policy = ImitationPolicy.load(path)
    obs = rng.normal(size=(100, 6)) * OBS_SCALE
    W32, b32 = W.astype(np.float32).astype(float), b.astype(np.float32).astype(float)
    mean32, scale32 = mean.astype(np.float32).astype(float), OBS_SCALE.astype(np.float32).astype(float)
    expected = np.clip((obs - mean32) / scale32 @ W32.T + b32, 0.0, 1.0)
    np.testing.assert_allclose(policy.act(obs), expected, rtol=1e-12, atol=1e-12)


def test_hidden_layers_apply_softplus_between_linear_maps(tmp_path):
    rng = np.random.default_rng(2)
    mean = rng.normal(size=6)
    path, layers = _saved(tmp_path, rng, mean=mean)
    policy = ImitationPolicy.load(path)
    obs = rng.normal(size=(50, 6)) * OBS_SCALE
    f32 = lambda a: np.asarray(a, dtype=np.float32).astype(float)  # noqa: E731  (the file stores float32)
    h = (obs - f32(mean)) / f32(OBS_SCALE)
    for i, (w, b) in enumerate(layers):
        h = h @ f32(w).T + f32(b)
        if i < len(layers) - 1:
            h = np.log1p(np.exp(h))
    np.testing.assert_allclose(policy.act(obs), np.clip(h, 0, 1), atol=1e-12)


def test_single_observation_gives_two_throttles_and_a_batch_gives_one_row_each(tmp_path):
    policy = ImitationPolicy.load(_saved(tmp_path)[0])
    obs = np.random.default_rng(3).normal(size=(7, 6)) * OBS_SCALE
    assert policy.act(obs[0]).shape == (2,)
    assert policy(obs).shape == (7, 2)
    np.testing.assert_allclose(policy.act(obs)[4], policy.act(obs[4]))


def test_actions_are_clipped_to_the_unit_throttle_range(tmp_path):
    policy = ImitationPolicy.load(_saved(tmp_path)[0])
    u = policy.act(np.random.default_rng(4).normal(size=(2000, 6)) * OBS_SCALE * 100)
    assert u.min() == 0.0 and u.max() == 1.0


def test_observation_of_the_wrong_shape_is_refused(tmp_path):
    policy = ImitationPolicy.load(_saved(tmp_path)[0])
    for bad in (np.zeros(5), np.zeros((3, 7)), np.zeros((2, 3, 6))):
        with pytest.raises(ValueError, match="observation must be"):
            policy.act(bad)


def test_name_and_eps_come_from_the_saved_metadata(tmp_path):
    policy = ImitationPolicy.load(_saved(tmp_path)[0])
    assert policy.name == "test" and policy.eps == 0.2
    assert ImitationPolicy.load(tmp_path / "policy.json", name="other").name == "other"


def test_missing_description_or_weights_raise_file_not_found_naming_the_file(tmp_path):
    path, _ = _saved(tmp_path)
    weights, meta = model_files(path)
    weights.unlink()
    with pytest.raises(FileNotFoundError, match="policy.safetensors"):
        ImitationPolicy.load(path)
    meta.unlink()
    with pytest.raises(FileNotFoundError, match="policy.json"):
        ImitationPolicy.load(path)


def test_corrupt_json_raises_value_error(tmp_path):
    path, _ = _saved(tmp_path)
    model_files(path)[1].write_text("{not json")
    with pytest.raises(ValueError, match="corrupt imitation policy description"):
        ImitationPolicy.load(path)


def test_truncated_weights_file_raises_value_error(tmp_path):
    path, _ = _saved(tmp_path)
    weights = model_files(path)[0]
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(ValueError, match="corrupt imitation policy weights"):
        ImitationPolicy.load(path)


def _set_format(header):
    header["format"] = "quad2d-gcnet"


def _set_widths(header):
    header["config"]["hidden"] = [8, 9]


def _set_one_layer(header):
    header["config"]["hidden"] = [8]


@pytest.mark.parametrize(
    "edit, message",
    [
        (_set_format, "not an imitation policy, its output map is 'sigmoid'"),  # read as a G&CNet
        (_set_widths, "layers.1.bias, layers.1.weight, layers.2.weight differ"),  # widths other than the weights'
        (_set_one_layer, "layers.2.bias, layers.2.weight differ"),  # a layer count other than the weights'
    ],
    ids=["another-format", "other-widths", "other-layer-count"],
)
def test_description_that_does_not_describe_the_weights_raises_value_error(tmp_path, edit, message):
    path, _ = _saved(tmp_path)
    meta = model_files(path)[1]
    header = json.loads(meta.read_text())
    edit(header)
    meta.write_text(json.dumps(header))
    with pytest.raises(ValueError, match=message):
        ImitationPolicy.load(path)


def test_saving_refuses_non_finite_weights(tmp_path):
    layers = _layers(np.random.default_rng(5))
    layers[1][0][0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite weights"):
        _saved(tmp_path, layers=layers)


def test_weights_file_with_non_finite_values_raises_value_error(tmp_path):
    from safetensors.numpy import load_file, save_file

    path, _ = _saved(tmp_path)
    weights = model_files(path)[0]
    tensors = load_file(str(weights))
    tensors["layers.1.weight"][0, 0] = np.inf
    save_file(tensors, str(weights))
    with pytest.raises(ValueError, match="non-finite weights"):
        load_mlp_policy(path)


def test_saving_refuses_an_unknown_activation(tmp_path):
    with pytest.raises(ValueError, match="activation must be one of"):
        _saved(tmp_path, activation="gelu")


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_model_loads_and_gives_throttles_in_range_for_box_states(name):
    policy = ImitationPolicy.load(ROOT / "policies" / "models" / name)
    obs = np.random.default_rng(6).uniform(-1, 1, size=(500, 6)) * [10, 10, 5, 5, 1.05, 0.01]
    u = policy.act(obs)
    assert u.shape == (500, 2) and np.isfinite(u).all() and u.min() >= 0 and u.max() <= 1
    assert policy.eps == 0.2 and policy.metadata["command"].startswith("python -m train.imitation_il")


def test_loading_a_policy_imports_neither_imitation_nor_stable_baselines3():
    code = (
        "import sys; from policies.imitation_policy import ImitationPolicy; "
        f"p = ImitationPolicy.load({str(ROOT / 'policies' / 'models' / SHIPPED[0])!r}); p.act([0.0] * 6); "
        "bad = [m for m in ('imitation', 'stable_baselines3') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)


@pytest.mark.parametrize(
    "name", ["bc_imitation_eps0.2", "dagger_eps0.2", "dagger_robust_eps0.2", "dagger_delay_eps0.2"]
)
def test_every_shipped_imitation_policy_records_the_hash_of_its_weights(name):
    import hashlib

    weights, meta = model_files(ROOT / "policies" / "models" / name)
    assert json.loads(meta.read_text())["weights_sha256"] == hashlib.sha256(weights.read_bytes()).hexdigest()


def test_weights_changed_after_saving_are_refused_by_the_recorded_hash(tmp_path):
    from safetensors.numpy import load_file, save_file

    path, _ = _saved(tmp_path)
    weights = model_files(path)[0]
    tensors = load_file(str(weights))
    tensors["layers.2.bias"] = tensors["layers.2.bias"] + 1.0  # finite, same size
    save_file(tensors, str(weights))
    with pytest.raises(ValueError, match="does not match the sha256 recorded in"):
        ImitationPolicy.load(path)


def test_nan_or_inf_observations_are_refused_instead_of_giving_nan_throttles(tmp_path):
    policy = ImitationPolicy.load(_saved(tmp_path)[0])
    for bad in ([0.0, np.nan, 0, 0, 0, 0], np.array([[0.0] * 6, [0, 0, 0, 0, 0, -np.inf]]), None):
        with pytest.raises(ValueError, match="observation must be"):
            policy.act(bad)
