"""What the environments cannot simulate faithfully is refused, with a message naming the field and the limit.

Each row: an input, the error it raises, and a phrase of the message that names what is wrong.
"""

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pytest

from quad2d_env import Quad2DConfig, QuadParams, Simulator, hover_state, make_config, make_vec
from quad2d_env.courses import Course, random_course

DEFAULT = Quad2DConfig()
FAST_START = np.array([0.0, 0.0, 1e200, 0.0, 0.0, 0.0])  # gave an infinite observation
FAST_COURSE = Course("fast", np.array([[3.0, 0.0]]), 0.5, FAST_START)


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
    # Starts no drone can have: beyond 2 * flight_box / dt (m/s) or 2 * max_pitch / dt (rad/s).
    (
        "a course starting at 1e200 m/s",
        lambda: gym.make("Quad2DWaypoints-v0", course=FAST_COURSE),
        ValueError,
        r"course 'fast': start is not physical: \|vx\| = 1e\+200 m/s exceeds 2 \* flight_box\[0\] / dt = 6000 m/s",
    ),
    (
        "a reset option course starting at 1e200 m/s",
        lambda: gym.make("Quad2DWaypoints-v0").reset(options={"course": FAST_COURSE}),
        ValueError,
        r"course 'fast': start is not physical: \|vx\|",
    ),
    (
        "a reset option state at 1e200 m/s",
        lambda: gym.make("Quad2DTarget-v0").reset(options={"state": FAST_START}),
        ValueError,
        r"reset option 'state' is not a physical start: \|vx\| = 1e\+200 m/s",
    ),
    (
        "a reset option state spinning past 2 * max_pitch / dt",
        lambda: make_vec(2).reset(options={"state": [0, 0, 0, 0, 0, 1e5]}),
        ValueError,
        r"\|q\| = 100000 rad/s exceeds 2 \* max_pitch / dt = 1256.64 rad/s",
    ),
    (
        "an initial box drawing 1e200 m/s",
        lambda: make_config(initial_box=((-1, 1), (-1, 1), (-1, 1), (-1e200, 1), (-1, 1), (-1, 1))),
        ValueError,
        r"Quad2DConfig.initial_box draws \|vz\| beyond 2 \* flight_box\[1\] / dt = 6000 m/s",
    ),
    # Courses are real numbers.
    (
        "complex gates",
        lambda: Course("c", np.array([[1 + 2j, 0.0]]), 0.5, hover_state()),
        ValueError,
        r"course 'c': gates must be real, got complex",
    ),
    (
        "a complex radius",
        lambda: Course("c", np.array([[1.0, 0.0]]), 0.5 + 1j, hover_state()),  # type: ignore[arg-type]
        ValueError,
        r"course 'c': radius must be real, got complex",
    ),
    (
        "a complex start with no imaginary part",
        lambda: Course("c", np.array([[1.0, 0.0]]), 0.5, hover_state() + 0j),
        ValueError,
        r"course 'c': start must be real, got complex",
    ),
    (
        "text gates",
        lambda: Course("c", np.array([["a", "b"]]), 0.5, hover_state()),
        ValueError,
        r"course 'c': gates must be real numbers",
    ),
    # Random courses need at least one draw per waypoint.
    (
        "random_course with max_tries 0",
        lambda: random_course(0, max_tries=0),
        ValueError,
        r"random_course: max_tries must be an integer >= 1",
    ),
    (
        "random_options with max_tries 0",
        lambda: gym.make("Quad2DWaypoints-v0", random_options={"max_tries": 0}),
        ValueError,
        r"max_tries must be an integer >= 1 \(draws per waypoint\), got 0",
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
