"""The settings of the ``imitation`` runs, and the environment their learner flies.

:class:`TrainConfig` is what ``bc`` and ``dagger`` share (the data subset, the
network, BC's hyper-parameters); :class:`DAggerConfig` is the DAgger loop's budget
and rollout environment. ``DAggerConfig`` builds each rollout environment once
(:func:`_make_env`) so that a bad override is refused before round 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
from gymnasium import spaces

import quad2d_env  # noqa: F401  (registers Quad2DTarget-v0)
from quad2d_env.config import Quad2DConfig

if TYPE_CHECKING:
    from quad2d_env.quad2d_target import Quad2DTargetEnv

__all__ = ["ENV_ID", "TrainConfig", "DAggerConfig"]

ENV_ID = "Quad2DTarget-v0"


@dataclass(frozen=True)
class TrainConfig:
    """What both sub-commands share: the data subset, the network and BC's hyper-parameters."""

    trajectories: int = 5000
    """Expert trajectories from the training split (80 state-control pairs each)."""
    val_trajectories: int = 500
    """Trajectories from the validation split for the reported action MAE (never trained on)."""
    epochs: int = 20
    """BC passes over the expert pairs (dagger: its round 0)."""
    batch_size: int = 256
    lr: float = 1e-3
    ent_weight: float = 1e-3
    """imitation's default entropy bonus."""
    l2_weight: float = 0.0
    hidden: tuple[int, ...] = (100, 100, 100)
    seed: int = 0
    threads: int = 1
    """torch CPU threads: a 100-wide MLP at minibatch 256 is fastest on one."""
    final_batches: int = 0
    """After the constant-``lr`` training (bc: its epochs; dagger: its last round), this many more
    batches on the same pairs with the learning rate annealed from ``lr`` to 0 (cosine). At a
    constant 1e-3 the closed-loop tail moves a lot from one stopping point to the next; annealing
    lets the weights settle. 0: off (the models shipped before it existed)."""

    def __post_init__(self) -> None:
        for name in ("trajectories", "epochs", "batch_size", "threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if int(self.final_batches) < 0:
            raise ValueError(f"TrainConfig.final_batches must be >= 0, got {self.final_batches!r}")
        if self.val_trajectories < 0 or not self.lr > 0 or self.ent_weight < 0 or self.l2_weight < 0:
            raise ValueError("TrainConfig: val_trajectories >= 0, lr > 0, ent_weight >= 0, l2_weight >= 0")
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"TrainConfig.hidden must be positive widths, got {self.hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))


@dataclass(frozen=True)
class DAggerConfig:
    """The DAgger loop's budget."""

    rounds: int = 4
    """Rounds after round 0 (the expert dataset)."""
    episodes: int = 16
    """Episodes flown (in parallel) per round."""
    label_every: int = 5
    """Label every k-th visited state of an episode (k control periods apart, like the dataset's
    nodes rather than every 10 ms: neighbouring states carry nearly the same label)."""
    round_batches: int = 2000
    """BC batches on the whole aggregate after each round."""
    beta_rampdown: int = 1
    """imitation's LinearBetaSchedule(rampdown): beta = max(0, 1 - round / rampdown). 1: round 0 is the
    expert's (the dataset), every later round flies the learner alone."""
    max_episode_time: float | None = None
    """Cap on an episode's simulated time, s (default: the environment's 20 s)."""
    rollout_env: Mapping[str, Any] | Sequence[Mapping[str, Any]] = field(default_factory=dict)
    """``gym.make`` overrides for the learner's rollouts, e.g. ``{"delay": 0.036, "param_noise":
    {"mass": 0.05}}``: the learner then visits the states delay and model error push it into,
    and the expert (which knows neither) labels them with the nominal optimum. A list of such
    mappings: episode ``i`` of a round flies in ``rollout_env[i % len]`` (e.g. three delays)."""
    delay_aware: bool = False
    """Label the state the command will act on rather than the visited one: the visited state
    carried forward through the commands still in the rollout env's delay line, with nominal
    physics (:func:`quad2d_env.simulator.carry_forward`). The learner still sees the visited
    state, so it learns the expert's action for where it will be when its command lands. Without
    delay in a rollout env this is the plain label."""

    @property
    def rollout_envs(self) -> list[dict[str, Any]]:
        """The rollout overrides as a list (one mapping: every episode flies in it)."""
        envs = self.rollout_env
        return [dict(envs)] if isinstance(envs, Mapping) else [dict(e) for e in envs]

    def __post_init__(self) -> None:
        envs = self.rollout_env
        if not isinstance(envs, Mapping) and (
            isinstance(envs, (str, bytes))
            or not isinstance(envs, Sequence)
            or not envs
            or not all(isinstance(e, Mapping) for e in envs)
        ):
            raise ValueError(
                "DAggerConfig.rollout_env must be a mapping of gym.make overrides or a non-empty "
                f"list of them, got {envs!r}"
            )
        for overrides in self.rollout_envs:
            if "observation_bias" in overrides:
                raise ValueError("DAggerConfig.rollout_env cannot bias observations: the expert labels the observation")
            env = _make_env(None, overrides)  # refuses unknown or invalid fields now, not after round 0
            lag = cast("Quad2DTargetEnv", env.unwrapped).config.motor_time_constant
            env.close()
            if self.delay_aware and lag > 0:
                raise ValueError(
                    "DAggerConfig.delay_aware carries states forward without motor lag; rollout env "
                    f"{overrides!r} has motor_time_constant={lag!r}"
                )
        for name in ("rounds", "episodes", "label_every", "round_batches", "beta_rampdown"):
            v = getattr(self, name)
            if int(v) < (0 if name == "rounds" else 1):
                raise ValueError(f"DAggerConfig.{name} must be >= {0 if name == 'rounds' else 1}, got {v!r}")
        if self.max_episode_time is not None and not self.max_episode_time > 0:
            raise ValueError(f"DAggerConfig.max_episode_time must be > 0, got {self.max_episode_time!r}")


def _make_env(max_episode_time: float | None = None, overrides: Mapping[str, Any] | None = None) -> gym.Env:
    kwargs = dict(overrides or {})
    if max_episode_time is not None:
        # gymnasium.make's own limit is the one in force (see quad2d_env.quad2d_target.make_registered).
        kwargs["max_episode_steps"] = max(1, int(math.ceil(max_episode_time / Quad2DConfig().dt - 1e-9)))
    return gym.make(ENV_ID, **kwargs)


def _spaces() -> tuple[spaces.Space, spaces.Space]:
    env = _make_env()
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()
