"""What the environments cannot simulate faithfully is refused, with a message naming the field and the limit.

Each row: an input, the error it raises, and a phrase of the message that names what is wrong.
"""

from collections.abc import Callable

import numpy as np
import pytest

from quad2d_env import Quad2DConfig, QuadParams, Simulator, make_config, make_vec

DEFAULT = Quad2DConfig()


def _simulator_reset_with(params: QuadParams) -> None:
    sim = Simulator(DEFAULT, 1)
    sim.reset(0, np.zeros(6), np.zeros(2), [params])


REFUSALS: list[tuple[str, Callable[[], object], type[Exception], str]] = [
    # RK4 stops damping the drag at drag * physics_dt = 2.785 (1392.6 1/s at the default 2 ms step).
    (
        "drag at the RK4 limit",
        lambda: make_config(drag=1400.0),
        ValueError,
        r"QuadParams.drag=1400.0 1/s .* drag < 1392.6",
    ),
    (
        "drag randomised past the RK4 limit",
        lambda: make_config(drag=1000.0, param_noise={"drag": 0.5}),
        ValueError,
        r"param_noise\['drag'\] \(up to 1500 1/s\)",
    ),
    (
        "drag past the RK4 limit of a coarser step",
        lambda: make_config(drag=300.0, substeps=1),
        ValueError,
        r"physics_dt=0.01 s: drag \* physics_dt must be < 2.7853",
    ),
    (
        "drag past the RK4 limit given to Simulator.reset",
        lambda: _simulator_reset_with(QuadParams(drag=2000.0)),
        ValueError,
        r"QuadParams.drag=2000.0 1/s is too stiff for RK4",
    ),
    # The kernel's step clocks are int32.
    (
        "max_episode_time beyond int32 steps",
        lambda: make_config(max_episode_time=2.2e7),
        ValueError,
        r"Quad2DConfig.max_episode_time=22000000.0 s .* at most 2.14748e\+07 s",
    ),
    (
        "hold_time beyond int32 steps",
        lambda: make_config(hold_time=2.2e7),
        ValueError,
        r"Quad2DConfig.hold_time=22000000.0 s .* at most 2.14748e\+07 s",
    ),
    (
        "max_episode_steps of the vector env beyond int32 steps",
        lambda: make_vec(2, max_episode_steps=3_000_000_000),
        ValueError,
        r"Quad2DConfig.max_episode_time=.* counts them in int32",
    ),
    (
        "Simulator max_steps beyond int32",
        lambda: Simulator(DEFAULT, 1, max_steps=2**31),
        ValueError,
        r"max_steps must lie in \[1, 2147483647\]",
    ),
]


@pytest.mark.parametrize(("make", "error", "phrase"), [r[1:] for r in REFUSALS], ids=[r[0] for r in REFUSALS])
def test_each_unsimulable_input_is_refused_naming_the_field_and_the_limit(make, error, phrase):
    with pytest.raises(error, match=phrase):
        make()


def test_the_largest_accepted_limits_build_and_step():
    """Just inside the refusals: the RK4 drag limit and the int32 clocks."""
    cfg = make_config(drag=0.999 * DEFAULT.max_drag, max_episode_time=2.1e7, hold_time=2.1e7)
    venv = make_vec(2, config=cfg)
    venv.reset(seed=0)
    obs, _, terminated, truncated, _ = venv.step(np.full((2, 2), 0.5, dtype=np.float32))
    assert np.all(np.isfinite(obs)) and not terminated.any() and not truncated.any()
