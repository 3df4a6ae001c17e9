"""Closed-loop flights of a policy, recorded: one flight loop for both tasks.

:func:`fly_loop` steps N drones together until every episode has ended; what is flown and
what is recorded is the task's, given as a small strategy object (:class:`FlightTask`):

* :class:`TargetFlight` (``Quad2DTarget-v0``, :func:`fly_batch`): drones from given states
  to given targets in one :class:`~quad2d_env.episode.Episodes` batch, every state and
  control recorded, each drone's first arrival, hold and failure (the :class:`Flights` record);
* :class:`CourseFlight` (``Quad2DWaypoints-v0``, :func:`evaluate.course_suite.fly_courses`):
  drones through waypoint courses in one :class:`~quad2d_env.course_episode.CourseEpisodes`
  batch, each drone's completion, gates passed, failure, ``course_time`` and end recorded.

A target is a course of one waypoint, its stop: flown either way, a policy arrives at the
same time (``tests/test_flight_loop.py``). :func:`fly` runs one episode of any environment.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import gymnasium as gym
import numpy as np
import pandas as pd

from policies.course_tracking import course_act
from quad2d_env.config import Quad2DConfig
from quad2d_env.course_episode import CourseEpisodes
from quad2d_env.courses import Course
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES
from quad2d_env.episode import Episodes

__all__ = ["fly", "fly_batch", "fly_loop", "Flights", "FlightTask", "TargetFlight", "CourseFlight"]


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


class FlightTask(Protocol):
    """What :func:`fly_loop` needs of a task: its batch, how the policy is called, what is recorded."""

    n: int
    """Drones flown."""
    steps: int
    """The step limit."""
    episodes: Any
    """The batch stepped (passed to ``on_step``)."""

    def start(self, policy) -> tuple[np.ndarray, Any]:
        """Reset the batch and the policy; the first observations and what they belong to (or None)."""
        ...

    def act(self, policy, obs: np.ndarray, seen: Any) -> np.ndarray:
        """The policy's ``(n, 2)`` actions for ``obs``."""
        ...

    def step(self, k: int, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step ``k`` of the batch (recording what the task records of it): obs, terminated, truncated, info."""
        ...

    def finish(self, finished: np.ndarray, k: int, info: dict) -> None:
        """Record the drones (mask ``finished``) whose episode ended in step ``k``."""
        ...

    def observe(
        self, live: np.ndarray, obs: np.ndarray, new_obs: np.ndarray, seen: Any, info: dict
    ) -> tuple[np.ndarray, Any]:
        """What the policy is given next, ``live`` being the drones still flying."""
        ...

    def close(self, live: np.ndarray, steps: int) -> None:
        """The loop ended after ``steps`` steps with ``live`` still flying (truncated)."""
        ...


Task = TypeVar("Task", bound=FlightTask)


def fly_loop(task: Task, policy, on_step: Callable[[int, Any, np.ndarray], None] | None = None) -> Task:
    """Fly ``policy`` on ``task`` until every drone's episode has ended or ``task.steps`` have passed.

    ``on_step(step, task.episodes, live)``, if given, is called before each control step with
    the mask of drones still flying. Returns ``task``, which holds the record.
    """
    obs, seen = task.start(policy)
    live = np.ones(task.n, dtype=bool)
    steps = 0
    for k in range(task.steps):
        if on_step is not None:
            on_step(k, task.episodes, live.copy())
        action = task.act(policy, obs, seen)
        new_obs, terminated, truncated, info = task.step(k, action)
        finished = live & (terminated | truncated)
        task.finish(finished, k, info)
        live &= ~finished
        obs, seen = task.observe(live, obs, new_obs, seen, info)
        steps = k + 1
        if not live.any():
            break
    task.close(live, steps)
    return task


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


class _BatchFlight:
    """What both tasks share: the batch's step, and the info keys copied for drones as they finish.

    :attr:`RECORD` names ``(attribute, info key)`` pairs: in the step that ends a drone's
    episode, ``attribute[i] = info[key][i]``. By default the policy is given the new
    observations and nothing is left to do when the loop ends.
    """

    RECORD: tuple[tuple[str, str], ...] = ()
    episodes: Any

    def step(self, k: int, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        obs, _, terminated, truncated, info = self.episodes.step(action)
        return obs, terminated, truncated, info

    def finish(self, finished: np.ndarray, k: int, info: dict) -> None:
        for attribute, key in self.RECORD:
            getattr(self, attribute)[finished] = info[key][finished]

    def observe(self, live: np.ndarray, obs: np.ndarray, new_obs: np.ndarray, seen: Any, info: dict) -> tuple:
        return new_obs, seen

    def close(self, live: np.ndarray, steps: int) -> None:
        pass


class TargetFlight(_BatchFlight):
    """The target task for :func:`fly_loop`: drones from ``states`` to ``targets`` (see :func:`fly_batch`).

    The policy gets the batch's observations (float32 actions); every state and control is
    recorded; :attr:`flights` is the record once flown.
    """

    RECORD = (("failed", "failed"), ("held", "held"), ("arrival_time", "arrival_time"))

    def __init__(
        self, config: Quad2DConfig, states: np.ndarray, targets: np.ndarray, params: list | None = None
    ) -> None:
        self.config = config
        self.states = np.atleast_2d(np.asarray(states, dtype=float))
        self.n = n = len(self.states)
        self.targets = np.broadcast_to(np.asarray(targets, dtype=float), (n, 2)).copy()
        self.params = params
        self.steps = config.max_episode_steps
        self.episodes = Episodes(config, n)
        self.rec_states = np.empty((n, self.steps + 1, 6))
        self.rec_controls = np.zeros((n, self.steps, 2), dtype=np.float32)
        self.end = np.full(n, self.steps)
        self.failed = np.zeros(n, dtype=bool)
        self.held = np.zeros(n, dtype=bool)
        self.arrival_time = np.full(n, np.nan)
        self.flights: Flights | None = None

    def start(self, policy) -> tuple[np.ndarray, None]:
        sim = self.episodes.sim
        sim.reset(slice(None), self.states, self.targets, self.params)
        self._act = _act(policy)
        if hasattr(policy, "reset"):
            policy.reset()
        self.rec_states[:, 0] = sim.states
        return sim.obs.copy(), None

    def act(self, policy, obs: np.ndarray, seen: None) -> np.ndarray:
        return np.asarray(self._act(obs), dtype=np.float32).reshape(self.n, 2)

    def step(self, k: int, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        self.rec_controls[:, k] = action
        out = super().step(k, action)
        self.rec_states[:, k + 1] = self.episodes.sim.states
        return out

    def finish(self, finished: np.ndarray, k: int, info: dict) -> None:
        self.end[finished] = k + 1
        super().finish(finished, k, info)

    def close(self, live: np.ndarray, steps: int) -> None:
        # A drone still live at the loop's end was truncated; its record is read where it stands.
        rest = np.flatnonzero(live)
        if len(rest):
            info = self.episodes.outcome()
            self.held[rest], self.arrival_time[rest] = info["held"][rest], info["arrival_time"][rest]
        states, controls = self.rec_states[:, : steps + 1], self.rec_controls[:, :steps]
        t = np.arange(states.shape[1]) * self.config.dt
        arrived = ~np.isnan(self.arrival_time)
        self.flights = Flights(
            t, states, controls, self.targets, arrived, self.failed, self.end, self.held, self.arrival_time
        )


class CourseFlight(_BatchFlight):
    """The course task for :func:`fly_loop`: one drone per course (see :func:`evaluate.course_suite.fly_courses`).

    A policy that ``reads_info`` is given each drone's course and waypoint with the observation
    (:func:`policies.course_tracking.course_act`); one that does not but has ``set_courses`` is told
    the courses after ``reset()``. A finished drone's later observations are its last one,
    frozen, and so is its waypoint. Recorded per drone: ``completed`` (without failing),
    ``failed``, ``gates`` (passed), ``course_time`` (the episodes' first arrival at the final
    stop) and ``end`` (t).
    """

    RECORD = (
        ("course_time", "course_time"),
        ("completed", "completed"),
        ("failed", "failed"),
        ("gates", "gates_passed"),
        ("end", "t"),
    )

    def __init__(self, config: Quad2DConfig, courses: Sequence[Course]) -> None:
        self.courses = list(courses)
        self.n = n = len(self.courses)
        self.episodes = CourseEpisodes(config, n, self.courses[0])
        self.steps = self.episodes.max_steps
        self.course_time = np.full(n, np.nan)
        self.completed = np.zeros(n, dtype=bool)
        self.failed = np.zeros(n, dtype=bool)
        self.gates = np.zeros(n, dtype=np.int64)
        self.end = np.full(n, np.nan)
        self._flying = np.zeros(n, dtype=bool)  # episode_start after the first step: no drone restarts

    def start(self, policy) -> tuple[np.ndarray, dict]:
        episodes = self.episodes
        episodes.reset(None, self.courses)
        if hasattr(policy, "reset"):
            policy.reset()
        if hasattr(policy, "set_courses") and not getattr(policy, "reads_info", False):
            policy.set_courses(self.courses)
        return episodes.observe(), episodes.observation_info(np.ones(self.n, dtype=bool))

    def act(self, policy, obs: np.ndarray, seen: dict) -> np.ndarray:
        return np.asarray(course_act(policy, obs, seen), dtype=np.float64).reshape(self.n, 2)

    def observe(
        self, live: np.ndarray, obs: np.ndarray, new_obs: np.ndarray, seen: dict, info: dict
    ) -> tuple[np.ndarray, dict]:
        obs = np.where(live[:, None], new_obs, obs)
        waypoint = np.where(live, info["waypoint"], seen["waypoint"])
        return obs, {**seen, "waypoint": waypoint, "episode_start": self._flying}

    def close(self, live: np.ndarray, steps: int) -> None:
        self.completed &= ~self.failed  # completed without failing (both are read as drones finish)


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
        flights = fly_loop(TargetFlight(config, states, targets, params), policy).flights
    assert flights is not None  # close() wrote it
    return flights
