"""Closed-loop flights of a policy in ``Quad2DTarget-v0``, recorded as pandas tables."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pandas as pd

from quad2d_env.config import Quad2DConfig
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES
from quad2d_env.episode import Episodes

__all__ = ["fly", "fly_batch", "Flights"]


def _act(policy) -> Callable[[np.ndarray], np.ndarray]:
    """The policy's ``act`` (the interface of ``policies.base``: any object with ``act``), or the callable itself."""
    act = getattr(policy, "act", None)
    if callable(act):
        return act
    if callable(policy):
        return policy
    raise TypeError(f"a policy needs an act(obs) method or must be callable; got {type(policy).__name__}")


def fly(env: gym.Env, policy, seed: int | None = None, options: dict | None = None) -> pd.DataFrame:
    """Run one episode; one row per time step (the last row has no action).

    ``policy``: any object with ``act(obs)`` (and optionally ``reset()``), or a plain callable.

    Columns: ``t``, the absolute state ``x z vx vz theta q``, the action issued
    at that time ``u1 u2``, the reward received for it, and ``arrived`` /
    ``failed`` / ``held`` / ``terminated`` / ``truncated`` after it.
    """
    act = _act(policy)
    obs, info = env.reset(seed=seed, options=options)
    if hasattr(policy, "reset"):
        policy.reset()
    rows = []
    while True:
        action = np.asarray(act(obs), dtype=np.float32)
        row = {"t": info["t"], **dict(zip(STATE_NAMES, info["state"])), **dict(zip(CONTROL_NAMES, action))}
        obs, reward, terminated, truncated, info = env.step(action)
        row.update(
            reward=reward,
            arrived=info["arrived"],
            failed=info["failed"],
            held=info["held"],
            terminated=terminated,
            truncated=truncated,
        )
        rows.append(row)
        if terminated or truncated:
            break
    rows.append({"t": info["t"], **dict(zip(STATE_NAMES, info["state"]))})
    frame = pd.DataFrame(rows)
    frame.attrs["target"] = tuple(float(v) for v in info["target"])
    return frame


@dataclass
class Flights:
    """Closed-loop flights of n drones recorded on the control grid.

    ``states[i, k]`` is drone i's absolute state at ``t[k]``; ``controls[i, k]``
    the throttles it was sent over ``[t[k], t[k+1])``; ``end[i]`` the index of
    the sample where its episode ended (held, failure or the time limit).
    ``arrived``: reached the arrival region at least once (the environment's
    flag, also when the drone failed in the same step); ``held``: stayed there
    for the config's ``hold_time``; ``arrival_time``: the first arrival (nan if none).
    """

    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    targets: np.ndarray
    arrived: np.ndarray
    failed: np.ndarray
    end: np.ndarray
    held: np.ndarray
    arrival_time: np.ndarray

    def __len__(self) -> int:
        return len(self.targets)

    @property
    def success(self) -> np.ndarray:
        """Arrived and held without failing."""
        return self.held & ~self.failed

    @property
    def reached(self) -> np.ndarray:
        """Arrived at least once without failing (success before arrive-and-hold)."""
        return self.arrived & ~self.failed

    def flight(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, states, controls) of drone i up to the end of its episode."""
        k = int(self.end[i])
        return self.t[: k + 1], self.states[i, : k + 1], self.controls[i, :k]


def fly_batch(
    policy, config: Quad2DConfig, states: np.ndarray, targets: np.ndarray, params: list | None = None
) -> Flights:
    """Fly ``policy`` from every (state, target) pair at once in the native batch.

    The policy is called on the batch of observations (``policy((n, 6))``) and is
    reset first. All drones step together in one :class:`~quad2d_env.episode.Episodes`
    until each episode has ended (held, failed, or ``config.max_episode_time``); a
    finished drone's later samples are not part of its flight. ``params``
    optionally gives each drone its own :class:`QuadParams` (model mismatch).

    BLAS runs on one thread meanwhile: the policies' matrices are small, and splitting them
    between threads costs more than it saves (several times more on a busy machine).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _fly_batch(policy, config, states, targets, params)


def _fly_batch(policy, config: Quad2DConfig, states: np.ndarray, targets: np.ndarray, params: list | None) -> Flights:
    states = np.atleast_2d(np.asarray(states, dtype=float))
    n = len(states)
    targets = np.broadcast_to(np.asarray(targets, dtype=float), (n, 2)).copy()
    act = _act(policy)
    episodes = Episodes(config, n)
    sim = episodes.sim
    sim.reset(slice(None), states, targets, params)
    if hasattr(policy, "reset"):
        policy.reset()
    steps = config.max_episode_steps
    rec_states = np.empty((n, steps + 1, 6))
    rec_controls = np.zeros((n, steps, 2), dtype=np.float32)
    rec_states[:, 0] = sim.states
    end = np.full(n, steps)
    arrived = np.zeros(n, dtype=bool)
    failed = np.zeros(n, dtype=bool)
    held = np.zeros(n, dtype=bool)
    arrival_time = np.full(n, np.nan)
    live = np.ones(n, dtype=bool)
    for k in range(steps):
        action = np.asarray(act(sim.obs.copy()), dtype=np.float32).reshape(n, 2)
        rec_controls[:, k] = action
        _, _, terminated, truncated, info = episodes.step(action)
        rec_states[:, k + 1] = sim.states
        finished = live & (terminated | truncated)
        idx = np.flatnonzero(finished)
        end[idx] = k + 1
        failed[idx] = info["failed"][idx]
        held[idx] = info["held"][idx]
        arrival_time[idx] = info["arrival_time"][idx]
        live &= ~finished
        if not live.any():
            rec_states, rec_controls = rec_states[:, : k + 2], rec_controls[:, : k + 1]
            break
    # A drone still live at the loop's end was truncated; its record is read where it stands.
    rest = np.flatnonzero(live)
    if len(rest):
        info = episodes.outcome()
        held[rest], arrival_time[rest] = info["held"][rest], info["arrival_time"][rest]
    arrived = ~np.isnan(arrival_time)
    t = np.arange(rec_states.shape[1]) * config.dt
    return Flights(t, rec_states, rec_controls, targets, arrived, failed, end, held, arrival_time)
