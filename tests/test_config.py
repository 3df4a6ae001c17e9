"""Bad configuration is refused with a ValueError that names the field."""

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

from quad2d_env import Quad2DConfig, QuadParams, make_config


def test_defaults_are_the_papers_drone():
    p = QuadParams()
    assert (p.mass, p.inertia, p.arm_length) == (0.389, 0.001242, 0.08)
    assert (p.thrust_min, p.thrust_max, p.drag, p.gravity) == (1.76, 2.35, 0.5, 9.81)
    assert p.thrust_range == pytest.approx(0.59)
    # hover: 2 (F_min + u dF) = m g
    assert 2 * (p.thrust_min + p.hover_throttle * p.thrust_range) == pytest.approx(p.mass * p.gravity)


def test_default_delay_grid_holds_the_papers_delays():
    for tau, steps in ((0.0, 0), (0.018, 9), (0.036, 18)):
        assert Quad2DConfig(delay=tau).delay_steps == steps


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"delay": -0.001}, "delay"),
        ({"delay": 0.003}, "delay"),  # not a whole number of 2 ms physics steps
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.01}, "dt"),
        ({"substeps": 0}, "substeps"),
        ({"substeps": 2.5}, "substeps"),
        ({"throttle_limits": (0.5, 0.2)}, "throttle_limits"),
        ({"throttle_limits": (-0.1, 0.9)}, "throttle_limits"),
        ({"throttle_limits": (0.1, 1.2)}, "throttle_limits"),
        ({"throttle_limits": (0.3, 0.3)}, "throttle_limits"),
        ({"motor_time_constant": -0.01}, "motor_time_constant"),
        ({"arrival_radius": 0.0}, "arrival_radius"),
        ({"power_weight": 1.5}, "power_weight"),
        ({"max_episode_time": math.nan}, "max_episode_time"),
        ({"dt": math.nan}, "dt"),
        ({"target": (0.0, math.inf)}, "target"),
        ({"initial_box": ((0, 1),) * 5}, "initial_box"),
        ({"initial_box": ((0.0, 50.0),) * 6}, "initial_box"),  # outside the flight box
        ({"param_noise": {"mass": 1.5}}, "param_noise"),
        ({"param_noise": {"weight": 0.1}}, "param_noise"),
        ({"initial_throttle": 2.0}, "initial_throttle"),
    ],
)
def test_invalid_task_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Quad2DConfig(**kwargs)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"mass": 0.0}, "mass"),
        ({"mass": -1.0}, "mass"),
        ({"mass": math.nan}, "mass"),
        ({"inertia": 0.0}, "inertia"),
        ({"thrust_min": 2.5}, "thrust_min"),  # >= thrust_max
        ({"thrust_min": 2.35}, "thrust_min"),
        ({"thrust_max": math.nan}, "thrust_max"),
        ({"drag": -0.1}, "drag"),
        ({"drag": math.inf}, "drag"),
        ({"arm_length": 0.0}, "arm_length"),
    ],
)
def test_invalid_physical_parameters_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        QuadParams(**kwargs)


def test_gym_make_rejects_bad_config_and_unknown_options():
    with pytest.raises(ValueError, match="delay"):
        gym.make("Quad2DTarget-v0", delay=-0.018)
    with pytest.raises(ValueError, match="thrust_min"):
        gym.make("Quad2DTarget-v0", thrust_min=3.0)
    with pytest.raises(ValueError, match="unknown Quad2DTarget-v0 option"):
        gym.make("Quad2DTarget-v0", dleay=0.018)


def test_keyword_overrides_reach_the_physical_parameters():
    env = gym.make("Quad2DTarget-v0", drag=0.3, mass=0.5, delay=0.036)
    cfg = env.unwrapped.config
    assert cfg.params.drag == 0.3 and cfg.params.mass == 0.5 and cfg.delay_steps == 18
    assert make_config(cfg, dt=0.02).params.drag == 0.3


def test_config_is_frozen():
    cfg = Quad2DConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.dt = 0.5  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.params.mass = 1.0  # type: ignore[misc]
    assert np.allclose(cfg.initial_box[4], (-math.pi / 3, math.pi / 3))
