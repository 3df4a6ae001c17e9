"""The hold-phase labels: a hover regulator with a large delay margin, blended in only near the target."""

import numpy as np
import pandas as pd
import pytest

from evaluate.stability import delay_margin_linear
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES
from train.hold_labels import HoldLabels, HoverRegulator, hold_pairs, hold_weight, relabel


def test_the_default_hover_regulator_keeps_the_hover_stable_beyond_the_papers_delay_margin():
    reg = HoverRegulator()
    assert delay_margin_linear(reg.A, reg.B, reg.K) > 0.0638  # the paper's G&CNet: 63.8 ms


def test_labels_are_the_regulators_near_hover_and_the_experts_far_away():
    labels = HoldLabels()
    reg = HoverRegulator(labels)
    near = np.array([[0.02, -0.01, 0.01, 0.0, 0.01, 0.0]])
    far = np.array([[2.0, 1.0, 0.5, 0.0, 0.2, 0.0]])
    frame = pd.DataFrame(np.vstack([near, far]), columns=list(STATE_NAMES))
    frame[list(CONTROL_NAMES)] = np.float32(0.9)
    out = relabel(frame, labels, reg)
    np.testing.assert_allclose(out.loc[0, list(CONTROL_NAMES)].to_numpy(float), reg(near)[0], rtol=1e-6)
    np.testing.assert_array_equal(
        out.loc[1, list(CONTROL_NAMES)].to_numpy(), frame.loc[1, list(CONTROL_NAMES)].to_numpy()
    )
    assert hold_weight(near, labels)[0] == 1.0 and hold_weight(far, labels)[0] == 0.0


def test_the_blend_is_continuous_between_the_two_radii():
    labels = HoldLabels(inner=1.0, outer=3.0)
    rho = np.linspace(0.0, 4.0, 401)
    x = np.zeros((len(rho), 6))
    x[:, 0] = rho * labels.scales[0]
    w = hold_weight(x, labels)
    assert np.all(np.diff(w) <= 0) and np.max(np.abs(np.diff(w))) < 0.02
    assert w[rho <= 1.0].min() == 1.0 and w[rho >= 3.0].max() == 0.0


def test_synthetic_hold_pairs_lie_in_the_inner_ball_with_regulator_labels():
    labels = HoldLabels(synthetic=500)
    reg = HoverRegulator(labels)
    pairs = hold_pairs(labels, reg, seed=0)
    x = pairs[list(STATE_NAMES)].to_numpy()
    assert len(pairs) == 500 and np.all(hold_weight(x, labels) == 1.0)
    np.testing.assert_allclose(pairs[list(CONTROL_NAMES)].to_numpy(), reg(x), rtol=1e-6)


def test_bad_hold_settings_are_refused_with_the_field_named():
    with pytest.raises(ValueError, match="inner < outer"):
        HoldLabels(inner=3.0, outer=1.0)
    with pytest.raises(ValueError, match="HoldLabels.r"):
        HoldLabels(r=-1.0)
