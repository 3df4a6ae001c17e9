"""Simulator.set_targets: the public call that moves a drone's target in mid-flight (a course's next waypoint)."""

import numpy as np
import pytest

from quad2d_env import Simulator, make_config


def _hovering(n=3):
    """n drones hovering at rest at their target (0, 0), after a few steps."""
    cfg = make_config(terminate_on_arrival=False)
    sim = Simulator(cfg, n)
    sim.reset(slice(None), np.zeros((n, 6)), np.zeros((n, 2)))
    hover = np.full((n, 2), cfg.hover_throttle)
    for _ in range(3):
        sim.step(hover)
    assert sim.arrived.all() and (sim.inside > 0).all()
    return cfg, sim, hover


def test_a_hovering_drone_is_observed_relative_to_its_new_target():
    cfg, sim, hover = _hovering()
    before = sim.states
    steps = sim.steps.copy()
    sim.set_targets(np.array([1]), [[0.5, -0.25]])
    np.testing.assert_array_equal(sim.targets, [[0, 0], [0.5, -0.25], [0, 0]])
    np.testing.assert_array_equal(sim.states, before)  # state and step counter stay
    np.testing.assert_array_equal(sim.steps, steps)
    np.testing.assert_allclose(sim.obs[1, :2], before[1, :2] - [0.5, -0.25], atol=1e-6)
    np.testing.assert_allclose(sim.obs[[0, 2], :2], before[[0, 2], :2], atol=1e-6)
    # The moved drone's arrival and hold clocks restart; the others' run on.
    assert sim.arrival_step[1] == -1 and sim.inside[1] == 0
    assert (sim.arrival_step[[0, 2]] >= 0).all() and (sim.inside[[0, 2]] > 0).all()
    sim.step(hover)
    assert sim.arrived.tolist() == [True, False, True]  # 0.56 m from its new target
    # Moved back onto the drone, it arrives again in the next step, its clock from zero.
    sim.set_targets(1, sim.states_of([1])[:, :2])
    sim.step(hover)
    assert sim.arrived[1] and sim.inside[1] == 1


def test_one_row_for_several_drones_and_a_mask():
    _, sim, _ = _hovering()
    sim.set_targets(np.array([True, False, True]), [1.0, 2.0])
    np.testing.assert_array_equal(sim.targets, [[1, 2], [0, 0], [1, 2]])
    sim.set_targets(slice(None), [[0, 1], [0, 2], [0, 3]])
    np.testing.assert_array_equal(sim.targets, [[0, 1], [0, 2], [0, 3]])


@pytest.mark.parametrize(
    "index, targets, match",
    [
        (np.array([0, 1]), [[0.0, 0.0]] * 3, r"shape \(2, 2\)"),
        (np.array([0]), [[0.0, 0.0, 0.0]], r"shape \(1, 2\)"),
        (np.array([0, 2]), [[0.0, 0.0], [np.nan, 1.0]], r"finite.*drones \[2\]"),
        (np.array([1]), [[np.inf, 0.0]], "finite"),
        (np.array([1, 1]), [[0.0, 0.0], [1.0, 1.0]], "more than once"),
    ],
)
def test_refusals_change_nothing(index, targets, match):
    _, sim, _ = _hovering()
    before = (sim.targets, sim.obs.copy(), sim.inside.copy(), sim.arrival_step.copy())
    with pytest.raises(ValueError, match=match):
        sim.set_targets(index, targets)
    after = (sim.targets, sim.obs, sim.inside, sim.arrival_step)
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)


def test_a_drone_out_of_range_is_an_index_error():
    _, sim, _ = _hovering()
    with pytest.raises(IndexError):
        sim.set_targets(np.array([3]), [[0.0, 0.0]])
