"""The episode is written once: every view of the task gives the same episodes, flags and clocks."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

import quad2d_env
from evaluate.rollout import fly_batch
from quad2d_env import Quad2DConfig
from quad2d_env.episode import Episodes
from quad2d_env.sb3_vec_env import Quad2DTargetSB3VecEnv
from quad2d_env.vector import Quad2DTargetVectorEnv

HOVER = Quad2DConfig().hover_throttle


def _leave_and_return(obs: np.ndarray, t: float) -> np.ndarray:
    """Hover 3 steps, climb at full throttle for 8, then damp the climb and hover again."""
    if t < 0.03:
        u = HOVER
    elif t < 0.11:
        u = 1.0
    else:
        u = float(np.clip(HOVER - 2.0 * obs[3] - 1.0 * obs[1], 0.0, 1.0))
    return np.array([u, u], dtype=np.float32)


def test_hold_clock_restarts_when_the_drone_leaves_the_region():
    env = gym.make("Quad2DTarget-v0", hold_time=0.2)
    obs, info = env.reset(options={"state": np.zeros(6), "target": (0.0, 0.0)})
    holds, inside = [], []
    while True:
        obs, _, terminated, truncated, info = env.step(_leave_and_return(obs, info["t"]))
        holds.append(info["hold"])
        inside.append(info["arrived"])
        if terminated or truncated:
            break
    holds = np.array(holds)
    assert terminated and info["held"] and not info["failed"]
    assert info["arrival_time"] == pytest.approx(0.01)  # the first entry, not the re-entry
    left = int(np.flatnonzero(~np.array(inside))[0])
    assert holds[left] == 0.0 and holds[left - 1] > 0.0  # leaving resets the clock
    assert holds[-1] == pytest.approx(0.2)  # ended exactly when the hold was complete
    reentry = int(np.flatnonzero(~np.array(inside))[-1]) + 1
    assert info["t"] == pytest.approx((reentry + 1) * 0.01 + 0.2)


def test_zero_hold_time_ends_the_episode_at_first_arrival():
    env = gym.make("Quad2DTarget-v0")
    env.reset(options={"state": np.zeros(6)})
    _, _, terminated, _, info = env.step(np.full(2, HOVER, np.float32))
    assert terminated and info["arrived"] and info["held"] and info["arrival_time"] == pytest.approx(0.01)


def test_a_drone_that_arrives_and_drifts_away_is_not_held():
    cfg = Quad2DConfig(hold_time=1.0, max_episode_time=3.0)

    def drift(obs):  # hover, then a slow climb out of the region for good
        return np.full((len(obs), 2), HOVER + 0.05, np.float32)  # leaves the region after about 0.66 s

    flights = fly_batch(drift, cfg, np.zeros((1, 6)), np.zeros(2))
    assert flights.arrived[0] and flights.arrival_time[0] == pytest.approx(0.01)
    assert not flights.held[0] and not flights.success[0] and flights.reached[0]


def _arrive_and_fail_config() -> Quad2DConfig:
    # A flight box narrower than the arrival radius: a drone drifting out of it is inside the region
    # and failing in the same step.
    return Quad2DConfig(
        flight_box=(0.05, 30.0),
        max_episode_time=1.0,
        hold_time=0.5,
        initial_box=((-0.045, 0.045), (-0.02, 0.02), (-0.08, 0.08), (-0.02, 0.02), (0, 0), (0, 0)),
    )


def _lean(obs: np.ndarray) -> np.ndarray:
    """Hover thrust, a little differential: the drone tilts and drifts."""
    obs = np.atleast_2d(obs)
    u = np.tile(np.array([HOVER + 0.002, HOVER - 0.002], np.float32), (len(obs), 1))
    return u if len(obs) > 1 else u[0]


def _single_runs(cfg: Quad2DConfig, seeds: list[int]) -> list[dict]:
    env = quad2d_env.Quad2DTargetEnv(config=cfg)
    runs = []
    for s in seeds:
        obs, info = env.reset(seed=s)
        start = info["state"]
        while True:
            obs, _, term, trunc, info = env.step(_lean(obs))
            if term or trunc:
                break
        runs.append(
            {
                "start": start,
                "end": info["state"],
                "t": info["t"],
                "failed": info["failed"],
                "held": info["held"],
                "arrival": info["arrival_time"] or np.nan,
            }
        )
    return runs


def test_single_vector_sb3_and_fly_batch_fly_the_same_episodes():
    cfg = _arrive_and_fail_config()
    seeds = [3, 4, 5, 6, 7, 8]
    single = _single_runs(cfg, seeds)
    n = len(seeds)

    venv = Quad2DTargetVectorEnv(n, config=cfg)
    obs, _ = venv.reset(seed=seeds[0])  # environment i gets seeds[0] + i
    sb3 = Quad2DTargetSB3VecEnv(n, config=cfg)
    sb3.seed(seeds[0])
    obs_sb3 = sb3.reset()
    np.testing.assert_array_equal(obs, obs_sb3)
    ends_v, ends_s = [None] * n, [None] * n
    while any(e is None for e in ends_v):
        obs, _, term, trunc, info = venv.step(_lean(obs))
        obs_sb3, _, dones, infos = sb3.step(_lean(obs_sb3))
        for i in np.flatnonzero(term | trunc):
            if ends_v[i] is None:
                ends_v[i] = (
                    info["final_state"][i],
                    info["t"][i],
                    info["failed"][i],
                    info["held"][i],
                    info["arrival_time"][i],
                )
        for i in np.flatnonzero(dones):
            if ends_s[i] is None:
                ends_s[i] = (infos[i]["t"], infos[i]["failed"], infos[i]["held"])
    flights = fly_batch(_lean, cfg, np.array([r["start"] for r in single]), np.zeros(2))
    for i, r in enumerate(single):
        state_v, t_v, failed_v, held_v, arrival_v = ends_v[i]
        # n = 1 and n = 6 take different SIMD paths through sin/cos: equal to the last bits.
        np.testing.assert_allclose(state_v, r["end"], rtol=1e-12, atol=1e-12)
        assert (t_v, failed_v, held_v) == (r["t"], r["failed"], r["held"])
        assert ends_s[i] == (r["t"], r["failed"], r["held"])
        np.testing.assert_equal(arrival_v, r["arrival"])
        k = flights.end[i]
        np.testing.assert_array_equal(flights.states[i, k], state_v)
        assert (flights.failed[i], flights.held[i]) == (r["failed"], r["held"])
        np.testing.assert_equal(flights.arrival_time[i], r["arrival"])
    # The suite must contain the case the views used to disagree on: arriving and failing in one step.
    assert any(r["failed"] and not np.isnan(r["arrival"]) for r in single)
    assert not all(r["failed"] for r in single)
    assert all(flights.arrived[i] for i, r in enumerate(single) if not np.isnan(r["arrival"]))


BAD_OPTIONS = [
    ({"state": np.zeros(5)}, "'state'"),
    ({"state": [0, 0, 0, 0, np.nan, 0]}, "'state'"),
    ({"target": (1.0,)}, "'target'"),
    ({"state": [40.0, 0, 0, 0, 0, 0]}, "flight_box"),
    ({"state": [0, 0, 0, 0, 7.0, 0]}, "max_pitch"),
    ({"speed": 1.0}, "unknown"),
]


@pytest.mark.parametrize("options,phrase", BAD_OPTIONS)
def test_every_view_refuses_the_same_reset_options(options, phrase):
    for reset in (
        lambda: gym.make("Quad2DTarget-v0").reset(options=options),
        lambda: Quad2DTargetVectorEnv(2).reset(options=options),
        lambda: (lambda e: (e.set_options(options), e.reset()))(Quad2DTargetSB3VecEnv(2)),
    ):
        with pytest.raises(ValueError, match=phrase):
            reset()


def test_every_view_accepts_a_target_alone():
    target = (3.0, -2.0)
    _, info = gym.make("Quad2DTarget-v0").reset(seed=0, options={"target": target})
    venv = Quad2DTargetVectorEnv(2)
    venv.reset(seed=0, options={"target": target})
    np.testing.assert_array_equal(venv.episodes.sim.targets, [target, target])
    np.testing.assert_array_equal(venv.episodes.sim.states[0], info["state"])


def test_vector_seeds_follow_gymnasiums_convention():
    venv = Quad2DTargetVectorEnv(3)
    obs_list, _ = venv.reset(seed=[1, 2, 3])
    obs_int, _ = venv.reset(seed=1)
    np.testing.assert_array_equal(obs_list, obs_int)  # seed s gives env i the seed s + i
    single, _ = gym.make("Quad2DTarget-v0").reset(seed=3)
    np.testing.assert_array_equal(obs_list[2], single)
    with pytest.raises(ValueError, match="3 seeds"):
        venv.reset(seed=[1, 2])


def test_gymnasium_max_episode_steps_is_the_one_limit():
    assert gym.spec("Quad2DTarget-v0").max_episode_steps == 2000
    env = gym.make("Quad2DTarget-v0", max_episode_steps=2500, terminate_on_arrival=False)
    assert env.spec.max_episode_steps == 2500
    env.reset(options={"state": np.zeros(6)})
    hover = np.full(2, HOVER, np.float32)
    for _ in range(2499):
        assert env.step(hover)[3] is False
    assert env.step(hover)[3] is True
    with pytest.raises(ValueError, match="max_episode_steps"):
        gym.make("Quad2DTarget-v0", max_episode_time=30.0)


def test_sb3_seed_options_and_per_drone_attributes():
    venv = Quad2DTargetSB3VecEnv(3)
    venv.seed(10)
    obs = venv.reset()
    for i in range(3):
        np.testing.assert_array_equal(obs[i], gym.make("Quad2DTarget-v0").reset(seed=10 + i)[0])
    states = np.array([[1.0, 2.0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0], [-1.0, 0, 0, 0, 0.1, 0]])
    venv.set_options({"state": states})
    venv.reset()
    np.testing.assert_array_equal(np.array(venv.get_attr("state")), states)
    assert venv.env_method("pending_commands", indices=[1])[0].shape == (0, 2)
    assert venv.get_attr("config", indices=0)[0] is venv.config


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros((2, 1)), np.array([0.5 + 1j, 0.5]), "ab"])
def test_the_single_env_refuses_anything_but_two_real_throttles(action):
    env = gym.make("Quad2DTarget-v0", disable_env_checker=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(action)


def test_float32_delay_is_a_whole_number_of_physics_steps():
    assert Quad2DConfig(delay=np.float32(0.036)).delay_steps == 18


def test_the_sb3_checker_passes_on_a_single_env_with_hold():
    check_env(quad2d_env.Quad2DTargetEnv(hold_time=0.5), warn=False)


def test_episodes_draw_independent_streams_per_drone():
    e = Episodes(Quad2DConfig(), 2)
    e.seed([5, 5])
    e.reset()
    np.testing.assert_array_equal(e.sim.states[0], e.sim.states[1])
