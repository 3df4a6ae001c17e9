"""Every choice a batched PPO run makes, in one frozen record: the reward, the horizon, the learner.

A run's output depends on these fields and nothing else (with the seed and the torch thread
count, which fix the arithmetic), so they are what ``OUT/settings.json`` records and what a
rerun is compared with (:mod:`train.run_settings`). Each field is a command-line option of
``python -m train.ppo_batched`` (``--gae-lambda`` for ``gae_lambda``), and a recipe lists them.

Why these defaults (docs in ``train/batched/__init__.py``): a time-optimal flight of about 3 s
is 300 control periods, so the discount is 0.999 per 10 ms period (a horizon of about 10 s; 0.99
saw about 1 s ahead), and the policy acts every ``action_repeat`` periods; the env's own reward is
the paper's cost at eps 0.2 plus a progress term (potential shaping with ``shaping_discount`` 1:
distance gained pays, distance lost costs, undiscounted), and the episode ends only once the drone
has held the arrival region ``hold_time`` s, so the policy learns to stop and stay, as the suites
fly it. Training flies every drone group at its own actuation delay (``delays``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from quad2d_env.config import Quad2DConfig, make_config

__all__ = ["PPOSettings", "ACTIVATIONS", "SETTING_HELP", "settings_record", "env_configs"]

ACTIVATIONS = ("tanh", "relu", "elu", "silu")
"""Hidden activations the learner trains and :mod:`policies.mlp` evaluates the same way."""


@dataclass(frozen=True)
class PPOSettings:
    """A batched PPO run's settings; :meth:`check` says what is wrong with one, naming the option."""

    envs: int = 4096
    rollout: int = 16
    action_repeat: int = 4
    gamma: float = 0.999
    gae_lambda: float = 0.95
    epochs: int = 5
    minibatches: int = 16
    learning_rate: float = 1e-3
    kl_target: float = 0.02
    clip_range: float = 0.2
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "relu"
    log_std_init: float = -0.5
    power_weight: float = 0.2
    failure_penalty: float = 20.0
    shaping: float = 1.0
    shaping_near: float = 1.0
    shaping_speed: float = 0.0
    shaping_discount: float = 1.0
    hold_time: float = 2.0
    delays: tuple[float, ...] = (0.0, 0.018)
    seed: int = 0
    threads: int = 1
    checkpoint_every: int = 10_000_000

    def check(self) -> list[tuple[str, str]]:
        """(option, what is wrong) for each bad field; empty when the settings can train."""
        bad: list[tuple[str, str]] = []
        for name in ("envs", "rollout", "action_repeat", "epochs", "minibatches", "threads", "checkpoint_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                bad.append((name, f"must be an integer >= 1, got {value!r}"))
        for name in (
            "gamma",
            "gae_lambda",
            "learning_rate",
            "kl_target",
            "clip_range",
            "ent_coef",
            "max_grad_norm",
            "log_std_init",
            "power_weight",
            "failure_penalty",
            "shaping",
            "shaping_near",
            "shaping_speed",
            "shaping_discount",
            "hold_time",
        ):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                bad.append((name, f"must be a finite number, got {value!r}"))
        if not bad:
            bad += self._check_ranges()
        return bad

    def _check_ranges(self) -> list[tuple[str, str]]:
        bad = []
        for name in ("gamma", "gae_lambda"):
            if not 0.0 < getattr(self, name) <= 1.0:
                bad.append((name, f"must lie in (0, 1], got {getattr(self, name)!r}"))
        for name in ("learning_rate", "clip_range", "max_grad_norm"):
            if not getattr(self, name) > 0:
                bad.append((name, f"must be > 0, got {getattr(self, name)!r}"))
        if self.kl_target < 0:
            bad.append(("kl_target", f"must be >= 0 (0: a fixed step size), got {self.kl_target!r}"))
        if self.ent_coef < 0:
            bad.append(("ent_coef", f"must be >= 0, got {self.ent_coef!r}"))
        if not self.hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in self.hidden):
            bad.append(("hidden", f"must be one or more layer widths >= 1, got {self.hidden!r}"))
        if self.activation not in ACTIVATIONS:
            bad.append(("activation", f"must be one of {list(ACTIVATIONS)}, got {self.activation!r}"))
        if self.envs % len(self.delays or (0,)):
            bad.append(("envs", f"must be a multiple of the {len(self.delays)} delays, got {self.envs}"))
        if self.envs * self.rollout < self.minibatches:
            bad.append(("minibatches", f"must be at most envs * rollout = {self.envs * self.rollout}"))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            bad.append(("seed", f"must be an integer >= 0, got {self.seed!r}"))
        if not self.delays:
            bad.append(("delays", "must name at least one actuation delay (s), e.g. 0"))
        return bad + self._env_problems()

    def _env_problems(self) -> list[tuple[str, str]]:
        """What the environment itself refuses in these settings, under the field its message names
        (``Quad2DConfig.delay`` is ``delays``; a field of its own keeps its name)."""
        try:
            env_configs(self)
        except ValueError as exc:
            message = str(exc)
            named = [f.name for f in dataclasses.fields(self) if f"Quad2DConfig.{f.name}" in message]
            return [(named[0] if named else "delays", f"is refused by the environment: {message}")]
        return []

    @property
    def decision_gamma(self) -> float:
        """The discount of one decision, ``action_repeat`` control periods."""
        return self.gamma**self.action_repeat

    @property
    def batch(self) -> int:
        """Decisions per update (all drones, one rollout)."""
        return self.envs * self.rollout

    @property
    def update_steps(self) -> int:
        """Env steps (control periods of all drones) per update."""
        return self.batch * self.action_repeat

    @property
    def updates_per_checkpoint(self) -> int:
        """Updates between checkpoints: ``checkpoint_every`` rounded up to whole updates."""
        return max(1, -(-self.checkpoint_every // self.update_steps))


SETTING_HELP: dict[str, str] = {
    "envs": "drones stepped together (split evenly over --delays)",
    "rollout": "decisions per drone per update",
    "action_repeat": "control periods (10 ms) each decision is held",
    "gamma": "discount per control period (0.999: about 10 s ahead)",
    "gae_lambda": "GAE lambda per decision",
    "epochs": "passes over each rollout",
    "minibatches": "minibatches per pass",
    "learning_rate": "Adam step size (the first one when --kl-target adapts it)",
    "kl_target": "adapt the step size once per update to keep its KL from the rollout's policy near this (0: fixed)",
    "clip_range": "PPO ratio clip",
    "ent_coef": "entropy bonus",
    "max_grad_norm": "gradient norm clip, per network",
    "hidden": "hidden layer widths, e.g. 64 64",
    "activation": "hidden activation",
    "log_std_init": "initial log std of the Gaussian before the sigmoid",
    "power_weight": "eps of the paper's cost (the env's reward)",
    "failure_penalty": "cost of a failure",
    "shaping": "weight of the progress term (potential shaping)",
    "shaping_near": "weight of the potential's log term near the target",
    "shaping_speed": "weight of the potential's speed term",
    "shaping_discount": "1: a progress reward; gamma: Ng's invariant shaping",
    "hold_time": "s the drone must hold the arrival region before a training episode ends",
    "delays": "actuation delays (s) the drone groups fly at, e.g. 0 0.018",
    "seed": "seed of the weights, the noise and the starts",
    "threads": "torch CPU threads",
    "checkpoint_every": "env steps between checkpoints (rounded up to whole updates); the envs restart there",
}
"""The command line's help per field."""


def settings_record(settings: PPOSettings) -> dict[str, Any]:
    """The record ``OUT/settings.json`` holds: every field by its option (``--gae-lambda``)."""
    return {"--" + f.name.replace("_", "-"): getattr(settings, f.name) for f in dataclasses.fields(settings)}


def env_configs(settings: PPOSettings) -> list[Quad2DConfig]:
    """One training config per delay: the env's reward at these weights, the training hold, the suites'
    episode limit (20 s, plus the hold, as :func:`evaluate.suites.with_hold` extends it)."""
    base = Quad2DConfig()
    return [
        make_config(
            power_weight=settings.power_weight,
            failure_penalty=settings.failure_penalty,
            shaping=settings.shaping,
            shaping_near=settings.shaping_near,
            shaping_speed=settings.shaping_speed,
            shaping_discount=settings.shaping_discount,
            hold_time=settings.hold_time,
            max_episode_time=base.max_episode_time + settings.hold_time,
            delay=float(delay),
        )
        for delay in settings.delays
    ]
