"""Every view of an episode reports the same terminated and truncated flags, at the time limit too.

The drone starts at rest on its target (or on the final stop of a one-waypoint course) and
hovers, so it arrives in the first step and its hold clock runs from there; ``hold_time =
0.05 s`` completes the hold in step 6. The limit then falls while the hold runs (5 steps),
in the step it completes (6) or after it (7). Gymnasium's semantics, as its ``TimeLimit``
reports them: terminated when the hold completes, truncated in the step that reaches the
limit, both when they coincide. SB3 views report ``done`` and ``TimeLimit.truncated`` (truncated
and not terminated: whether to bootstrap).
"""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from quad2d_env import Quad2DTargetEnv, hover_state, make_vec
from quad2d_env.courses import Course
from quad2d_env.quad2d_waypoints import Quad2DWaypointsEnv
from quad2d_env.sb3_vec_env import Quad2DTargetSB3VecEnv
from quad2d_env.waypoints_sb3_vec_env import Quad2DWaypointsSB3VecEnv
from quad2d_env.waypoints_vector import Quad2DWaypointsVectorEnv

HOLD: dict[str, Any] = {"hold_time": 0.05}  # held in step 6
LIMITS = {"hold running at the limit": 5, "hold completing at the limit": 6, "hold completed before": 7}
START = hover_state(1.0, 2.0)
STOP = Course("stop", np.array([START[:2]]), 0.5, START)
HOVER = Quad2DTargetEnv().config.hover_throttle


def _single(env, options: dict, limit: int) -> list[tuple[bool, bool]]:
    env.reset(options=options)
    flags = []
    for _ in range(limit):
        _, _, terminated, truncated, _ = env.step(np.full(2, HOVER, dtype=np.float32))
        flags.append((bool(terminated), bool(truncated)))
        if terminated or truncated:
            break
    return flags


def _vector(venv, options: dict, limit: int) -> list[tuple[bool, bool]]:
    venv.reset(options=options)
    flags = []
    for _ in range(limit):
        _, _, terminated, truncated, _ = venv.step(np.full((1, 2), HOVER, dtype=np.float32))
        flags.append((bool(terminated[0]), bool(truncated[0])))
        if terminated[0] or truncated[0]:
            break
    return flags


def _sb3(venv, options: dict, limit: int) -> list[tuple[bool, bool]]:
    """(done, TimeLimit.truncated) per step."""
    venv.set_options(options)
    venv.reset()
    flags = []
    for _ in range(limit):
        venv.step_async(np.full((1, 2), HOVER, dtype=np.float32))
        _, _, done, infos = venv.step_wait()
        flags.append((bool(done[0]), bool(infos[0].get("TimeLimit.truncated", False))))
        if done[0]:
            break
    return flags


def _gym_views(limit: int) -> dict[str, list[tuple[bool, bool]]]:
    """(terminated, truncated) per step of every gymnasium view of the target and the course task."""
    target, course = {"state": START, "target": START[:2]}, {"course": STOP}
    seconds: dict[str, Any] = {"max_episode_time": limit * 0.01, **HOLD}
    return {
        "target, gymnasium.make": _single(gym.make("Quad2DTarget-v0", max_episode_steps=limit, **HOLD), target, limit),
        "target, Quad2DTargetEnv": _single(Quad2DTargetEnv(**seconds), target, limit),
        "target, vector": _vector(make_vec(1, max_episode_steps=limit, **HOLD), target, limit),
        "waypoints, gymnasium.make": _single(
            gym.make("Quad2DWaypoints-v0", course=STOP, max_episode_steps=limit, **HOLD), course, limit
        ),
        "waypoints, Quad2DWaypointsEnv": _single(Quad2DWaypointsEnv(course=STOP, **seconds), course, limit),
        "waypoints, vector": _vector(
            Quad2DWaypointsVectorEnv(1, course=STOP, max_episode_steps=limit, **HOLD), course, limit
        ),
    }


def _sb3_views(limit: int) -> dict[str, list[tuple[bool, bool]]]:
    seconds: dict[str, Any] = {"max_episode_time": limit * 0.01, **HOLD}
    target = {"state": START, "target": START[:2]}
    return {
        "target, SB3": _sb3(Quad2DTargetSB3VecEnv(1, **seconds), target, limit),
        "waypoints, SB3": _sb3(Quad2DWaypointsSB3VecEnv(1, course=STOP, **seconds), {"course": STOP}, limit),
    }


@pytest.mark.parametrize("limit", LIMITS.values(), ids=LIMITS.keys())
def test_every_gymnasium_view_reports_the_same_flags_at_every_step(limit):
    views = _gym_views(limit)
    first = views["target, gymnasium.make"]
    assert all(flags == first for flags in views.values()), views


@pytest.mark.parametrize("limit", LIMITS.values(), ids=LIMITS.keys())
def test_the_sb3_views_report_done_and_bootstrap_as_the_gymnasium_flags_say(limit):
    expected = [(te or tr, tr and not te) for te, tr in _gym_views(limit)["target, gymnasium.make"]]
    views = _sb3_views(limit)
    assert all(flags == expected for flags in views.values()), views


def test_a_hold_still_running_at_the_limit_is_truncated_only():
    assert _gym_views(5)["target, vector"] == [(False, False)] * 4 + [(False, True)]


def test_a_hold_completing_in_the_limits_step_is_terminated_and_truncated():
    assert _gym_views(6)["target, vector"] == [(False, False)] * 5 + [(True, True)]


def test_a_hold_completing_before_the_limit_is_terminated_only():
    assert _gym_views(7)["target, vector"] == [(False, False)] * 5 + [(True, False)]
