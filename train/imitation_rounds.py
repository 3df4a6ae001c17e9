"""One DAgger round's data: the learner flies, our expert labels the states it visits.

:class:`ExpertLabeler` wraps the CasADi expert as DAgger's labeller;
:func:`collect_round` flies one episode per environment with the current policy
(mixing in the expert's label with probability ``beta`` per step) and turns each
episode's labelled states into trajectories (:func:`_fragments`), split where a
label failed.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from imitation.data import types
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import DummyVecEnv

from quad2d_env.dynamics import STATE_NAMES

from .imitation_config import DAggerConfig

__all__ = ["ExpertLabeler", "RoundData", "collect_round"]


class ExpertLabeler:
    """Our CasADi expert as DAgger's labeller: ``ExpertPolicy.label`` with bookkeeping.

    ``labeler(states (n, 6)) -> (n, 2)`` float32, NaN rows where the expert accepted
    no solution; :attr:`queries`, :attr:`failures` and :attr:`seconds` count every call.
    """

    def __init__(self, expert: Any) -> None:
        self.expert = expert
        self.queries = 0
        self.failures = 0
        self.seconds = 0.0

    def __call__(self, states: np.ndarray) -> np.ndarray:
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        start = time.perf_counter()
        labels = np.asarray(self.expert.label(states), dtype=np.float64).reshape(len(states), 2)
        self.seconds += time.perf_counter() - start
        self.queries += len(states)
        self.failures += int((~np.isfinite(labels).all(axis=1)).sum())
        return labels.astype(np.float32)


@dataclass
class RoundData:
    """One round's rollouts: the labelled fragments and what they cost."""

    trajectories: list[types.Trajectory] = field(default_factory=list)
    samples: int = 0
    queries: int = 0
    failed: list[dict] = field(default_factory=list)
    env_steps: int = 0
    episodes: int = 0
    arrived: int = 0
    expert_steps: int = 0
    """Steps whose flown action was the expert's (beta mixing)."""


def _fragments(
    records: list[tuple[np.ndarray, np.ndarray | None]], last_obs: np.ndarray, terminal: bool
) -> list[types.Trajectory]:
    """Trajectories from one episode's labelled states ``(obs, label or None)``, in order.

    A failed label (None) closes the current fragment: its state becomes the
    fragment's last observation and carries no action. The last fragment closes
    with the episode's final state; it is ``terminal`` if the episode ended by
    arrival or failure (not by the time limit).
    """
    out: list[types.Trajectory] = []
    obs: list[np.ndarray] = []
    acts: list[np.ndarray] = []
    for o, label in records:
        if label is None:
            if acts:
                out.append(types.Trajectory(obs=np.stack([*obs, o]), acts=np.stack(acts), infos=None, terminal=False))
            obs, acts = [], []
        else:
            obs.append(o)
            acts.append(label)
    if acts:
        out.append(
            types.Trajectory(
                obs=np.stack([*obs, last_obs]).astype(np.float32), acts=np.stack(acts), infos=None, terminal=terminal
            )
        )
    return out


def collect_round(
    policy: ActorCriticPolicy,
    venv: DummyVecEnv,
    labeler: ExpertLabeler,
    config: DAggerConfig,
    beta: float,
    rng: np.random.Generator,
    seed: int,
    round_num: int = 0,
) -> RoundData:
    """Fly one episode in each of ``venv``'s environments and label every ``label_every``-th state.

    With probability ``beta`` per step (drawn per environment, as imitation's
    ``InteractiveTrajectoryCollector`` does) the state is labelled too and the
    expert's label is flown instead of the policy's action; where that label
    failed, the policy's action is flown. Environments are seeded with ``seed``.
    With ``config.delay_aware`` the expert is asked about each state carried
    through its env's delay line; the pair stored is (visited state, that label).
    """
    n = venv.num_envs
    venv.seed(seed)
    obs = cast(np.ndarray, venv.reset())  # a Box observation space: one array, not a dict or tuple
    envs = [e.unwrapped for e in venv.envs]
    live = np.ones(n, dtype=bool)
    step = np.zeros(n, dtype=np.int64)
    records: list[list[tuple[np.ndarray, np.ndarray | None]]] = [[] for _ in range(n)]
    data = RoundData(episodes=n)
    while live.any():
        action, _ = policy.predict(obs, deterministic=True)
        action = np.asarray(action, dtype=np.float32)
        mix = live & (rng.uniform(size=n) < beta)
        ask = live & ((step % config.label_every == 0) | mix)
        labels = np.full((n, 2), np.nan, dtype=np.float32)
        queried = obs
        if ask.any():
            if config.delay_aware:
                queried = _landing_states(envs, obs, ask)
            labels[ask] = labeler(queried[ask])
            data.queries += int(ask.sum())
        ok = cast(np.ndarray, np.isfinite(labels).all(axis=1))  # numpy types .all(axis=...) as maybe a scalar
        fly_expert = mix & ok
        action[fly_expert] = labels[fly_expert]
        data.expert_steps += int(fly_expert.sum())
        for i in np.flatnonzero(ask):
            if ok[i]:
                records[i].append((obs[i].copy(), labels[i].copy()))
                data.samples += 1
            else:
                records[i].append((obs[i].copy(), None))
                data.failed.append(
                    {
                        "round": round_num,
                        "episode": int(i),
                        "step": int(step[i]),
                        **{f"{name}": float(v) for name, v in zip(STATE_NAMES, queried[i])},
                    }
                )
        data.env_steps += int(live.sum())
        next_obs, _, dones, infos = venv.step(action)
        for i in np.flatnonzero(live & dones):
            live[i] = False
            truncated = bool(infos[i].get("TimeLimit.truncated", False))
            data.arrived += int(bool(infos[i].get("arrived", False)))
            last = np.asarray(infos[i]["terminal_observation"], dtype=np.float32)
            data.trajectories.extend(_fragments(records[i], last, terminal=not truncated))
        step += 1
        obs = cast(np.ndarray, next_obs)
    return data


def _landing_states(envs: Sequence[Any], obs: np.ndarray, ask: np.ndarray) -> np.ndarray:
    """``obs`` with the rows ``ask`` carried forward through each env's delay line (nominal physics)."""
    from quad2d_env.simulator import carry_forward

    out = np.array(obs, dtype=np.float64)
    asked = np.flatnonzero(ask)
    by_config: dict[tuple, list[int]] = {}
    for i in asked:  # envs with the same delay line and physics share one batched prediction
        c = envs[int(i)].config
        by_config.setdefault((c.delay_steps, c.physics_dt, c.throttle_limits, c.params), []).append(int(i))
    for rows in by_config.values():
        pending = np.stack([envs[i].pending_commands() for i in rows])
        out[rows] = carry_forward(envs[rows[0]].config, out[rows], pending)
    return out.astype(np.float32)
