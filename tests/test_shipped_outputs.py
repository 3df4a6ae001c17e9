"""The shipped networks fly as they did before the shared format and evaluator (tests/reference/shipped_outputs.npz).

The reference was recorded by ``tests/reference/record_shipped_outputs.py`` with the
separate G&CNet and imitation evaluators of the commit it first named, and recorded again
when a shipped network changed (the script's docstring says when); a network older than the
shared format stays in its legacy layout, which the reader keeps.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from policies import mlp
from policies.gcnet import GCNetPolicy
from policies.imitation_policy import ImitationPolicy

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = np.load(Path(__file__).with_name("reference") / "shipped_outputs.npz")
GCNETS = ["gcnet_eps0.2", "gcnet_eps0.5"]
IMITATION = ["bc_imitation_eps0.2", "dagger_eps0.2", "dagger_robust_eps0.2", "dagger_delay_eps0.2"]


@pytest.mark.parametrize("name", GCNETS + IMITATION)
def test_shipped_network_acts_bit_identically_to_the_recorded_outputs(name):
    policy = (GCNetPolicy if name in GCNETS else ImitationPolicy).load(ROOT / "policies" / "models" / name)
    states = REFERENCE["states"]
    np.testing.assert_array_equal(policy.act(states), REFERENCE[f"{name}/batch"])
    np.testing.assert_array_equal(np.stack([policy.act(s) for s in states]), REFERENCE[f"{name}/one"])


@pytest.mark.parametrize("name", GCNETS + IMITATION)
def test_shipped_descriptions_are_the_shared_format_or_a_legacy_layout_the_reader_keeps(name):
    header = json.loads((ROOT / "policies" / "models" / f"{name}.json").read_text())
    assert header["format"] in (mlp.FORMAT, *mlp.LEGACY_FORMATS)
    assert mlp.parse_header(header).output == ("sigmoid" if name in GCNETS else "clip")


def test_both_kinds_save_in_one_format_and_fly_as_before(tmp_path):
    from policies.gcnet import GCNet, GCNetConfig, save_gcnet
    from policies.imitation_policy import save_mlp_policy

    rng = np.random.default_rng(0)
    net = GCNet(GCNetConfig(hidden=(8, 8), asinh_scales=(1.0,) * 6, metadata={"eps": 0.2}))
    save_gcnet(net, tmp_path / "g")
    layers = [(rng.normal(size=(o, i)), rng.normal(size=o)) for i, o in ((6, 8), (8, 2))]
    save_mlp_policy(tmp_path / "i", layers, np.zeros(6), np.ones(6), metadata={"eps": 0.2})
    headers = [json.loads((tmp_path / f"{n}.json").read_text()) for n in ("g", "i")]
    assert {h["format"] for h in headers} == {mlp.FORMAT}
    assert [h["config"]["output"] for h in headers] == ["sigmoid", "clip"]
    obs = rng.normal(size=(20, 6))
    np.testing.assert_array_equal(GCNetPolicy.load(tmp_path / "g").act(obs), GCNetPolicy(net).act(obs))
    with pytest.raises(ValueError, match="not an imitation policy"):
        ImitationPolicy.load(tmp_path / "g")
    with pytest.raises(ValueError, match="not a quad2d G&CNet description"):
        GCNetPolicy.load(tmp_path / "i")
