"""PPO on the whole native batch, one tensor per step: the networks, the rollout, GAE and the update.

The rollout steps every drone of every delay group at once through
:class:`quad2d_env.vector.Quad2DTargetVectorEnv` (the env's own episodes, same-step
autoreset) and keeps the batch as ``(T, N, ...)`` tensors; GAE runs over T with N in each
tensor op, and the update draws minibatches from the flattened ``T * N`` decisions.

Actions: a Gaussian over the throttles' logits, squashed by a sigmoid into [0, 1]. The
samples are stored before the squash: the ratio of two squashed densities is that of their
Gaussians (the Jacobian cancels), so PPO needs no correction, and the deterministic action,
``sigmoid(mean)``, is what :mod:`policies.mlp`'s ``"sigmoid"`` output computes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from quad2d_env.config import Quad2DConfig
from quad2d_env.vector import Quad2DTargetVectorEnv

from .settings import PPOSettings

__all__ = ["ActorCritic", "RunningNorm", "TrainingBatch", "Rollout", "collect", "gae", "update", "EpisodeTally"]

_ACT = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}
_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def _mlp(inputs: int, hidden: tuple[int, ...], outputs: int, activation: str, out_gain: float) -> nn.Sequential:
    """Orthogonal init (gain sqrt 2 inside, ``out_gain`` at the output), zero biases: SB3's PPO init."""
    widths = (inputs, *hidden)
    layers: list[nn.Module] = []
    for a, b in zip(widths[:-1], widths[1:]):
        layers += [nn.Linear(a, b), _ACT[activation]()]
    layers.append(nn.Linear(widths[-1], outputs))
    linear = [m for m in layers if isinstance(m, nn.Linear)]
    for m in linear:
        nn.init.orthogonal_(m.weight, gain=math.sqrt(2) if m is not linear[-1] else out_gain)
        nn.init.zeros_(m.bias)
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Separate actor and critic MLPs on the normalised observation, and a learned log std per throttle.

    Separate networks with one Adam: Adam's per-parameter step makes the value loss's scale
    (returns of tens) irrelevant to the actor, so neither needs a loss weight.
    """

    obs_mean: torch.Tensor
    obs_std: torch.Tensor

    def __init__(self, settings: PPOSettings, hover: float) -> None:
        super().__init__()
        self.actor = _mlp(6, settings.hidden, 2, settings.activation, 0.01)
        self.critic = _mlp(6, settings.hidden, 1, settings.activation, 1.0)
        self.log_std = nn.Parameter(torch.full((2,), float(settings.log_std_init)))
        with torch.no_grad():  # the first policy hovers: sigmoid(bias) = the hover throttle
            self.actor_layers()[-1].bias.fill_(math.log(hover / (1.0 - hover)))
        self.register_buffer("obs_mean", torch.zeros(6))
        self.register_buffer("obs_std", torch.ones(6))

    def actor_layers(self) -> list[nn.Linear]:
        return [m for m in self.actor if isinstance(m, nn.Linear)]

    def actor_arrays(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The actor's (weight (out, in), bias) pairs as float32 arrays (copies)."""
        return [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in self.actor_layers()]

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std

    def log_prob(self, mean: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return (-0.5 * ((z - mean) / self.log_std.exp()) ** 2 - self.log_std - _LOG_SQRT_2PI).sum(-1)


@dataclass
class RunningNorm:
    """Running mean and variance of the observations (Chan et al.'s merge of batch moments), float64."""

    mean: np.ndarray = field(default_factory=lambda: np.zeros(6))
    var: np.ndarray = field(default_factory=lambda: np.ones(6))
    count: float = 0.0
    epsilon: float = 1e-8

    def update(self, obs: np.ndarray) -> None:
        x = np.asarray(obs, dtype=np.float64).reshape(-1, 6)
        n, mean, var = len(x), x.mean(axis=0), x.var(axis=0)
        total = self.count + n
        delta = mean - self.mean
        m2 = self.var * self.count + var * n + delta**2 * self.count * n / total
        self.mean, self.var, self.count = self.mean + delta * n / total, m2 / total, total

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var + self.epsilon)

    def load_into(self, agent: ActorCritic) -> None:
        """Freeze these statistics in the networks' input (as float32, the precision they act in)."""
        agent.obs_mean.copy_(torch.from_numpy(self.mean.astype(np.float32)))
        agent.obs_std.copy_(torch.from_numpy(self.std.astype(np.float32)))


@dataclass
class EpisodeTally:
    """Episodes that ended since the last read (held, failed or timed out; not those cut by a segment's
    restart, so early on, when no drone arrives, few end): how many, held, failed, their summed length (s)."""

    episodes: int = 0
    held: int = 0
    failed: int = 0
    seconds: float = 0.0

    def take(self) -> dict[str, float]:
        n = max(self.episodes, 1)
        out = {
            "episodes": self.episodes,
            "ended_held_rate": self.held / n,
            "ended_failed_rate": self.failed / n,
            "mean_length_s": self.seconds / n,
        }
        self.episodes, self.held, self.failed, self.seconds = 0, 0, 0, 0.0
        return out


class TrainingBatch:
    """The drones training flies: one vector env per delay (``configs``), stepped as one batch of N."""

    def __init__(self, configs: list[Quad2DConfig], envs: int) -> None:
        per = envs // len(configs)
        self.envs = [Quad2DTargetVectorEnv(per, config=c) for c in configs]
        self.slices = [slice(g * per, (g + 1) * per) for g in range(len(configs))]
        self.n = per * len(configs)
        self.tally = EpisodeTally()

    def reset(self, seeds: list[int]) -> np.ndarray:
        """Every drone restarts; group g's drone i draws its starts from the stream of seed ``seeds[g] + i``."""
        return np.concatenate([env.reset(seed=int(s))[0] for env, s in zip(self.envs, seeds)])

    def step(self, throttles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(obs, reward, terminated, truncated, final_obs) of one control period for all N drones."""
        parts = [env.step(throttles[s]) for env, s in zip(self.envs, self.slices)]
        obs = np.concatenate([p[0] for p in parts])
        reward, term, trunc = (np.concatenate([p[k] for p in parts]) for k in (1, 2, 3))
        final = np.concatenate([p[4].get("final_obs", p[0]) for p in parts])
        done = term | trunc
        if done.any():
            held = np.concatenate([p[4]["held"] for p in parts])
            failed = np.concatenate([p[4]["failed"] for p in parts])
            t = np.concatenate([p[4]["t"] for p in parts])
            self.tally.episodes += int(done.sum())
            self.tally.held += int((held & done).sum())
            self.tally.failed += int((failed & done).sum())
            self.tally.seconds += float(t[done].sum())
        return obs, reward, term, trunc, final


@dataclass
class Rollout:
    """One rollout, ``(T, N, ...)``: raw observations, pre-squash actions, their log-probs, values,
    discounted rewards of each decision (truncation bootstraps included) and its episode-end mask."""

    obs: torch.Tensor
    z: torch.Tensor
    logp: torch.Tensor
    value: torch.Tensor
    reward: torch.Tensor
    done: torch.Tensor
    last_value: torch.Tensor


def _repeat(batch: TrainingBatch, u: np.ndarray, settings: PPOSettings, t: int, boot: list) -> tuple:
    """Hold throttles ``u`` for ``action_repeat`` periods: (next obs, discounted reward, ended mask).

    A drone whose episode ends inside the repeat keeps only the rewards up to its end; a
    time-limit end (not a termination) queues its last observation in ``boot`` for a value
    bootstrap. Its later periods fly the next episode's first steps on the held command.
    """
    n = batch.n
    reward, alive, disc = np.zeros(n), np.ones(n, dtype=bool), 1.0
    obs = None
    for _ in range(settings.action_repeat):
        obs, r, term, trunc, final = batch.step(u)
        reward += np.where(alive, disc * r, 0.0)
        ended = alive & (term | trunc)
        cut = ended & trunc & ~term
        if cut.any():
            idx = np.flatnonzero(cut)
            boot.append((t, idx, disc * settings.gamma, final[idx]))
        alive &= ~ended
        disc *= settings.gamma
    return obs, reward, ~alive


@torch.no_grad()
def collect(
    agent: ActorCritic, batch: TrainingBatch, obs: np.ndarray, settings: PPOSettings, gen: torch.Generator
) -> tuple[Rollout, np.ndarray]:
    """A rollout of ``settings.rollout`` decisions for every drone from ``obs``; returns it and the next obs."""
    T, n = settings.rollout, batch.n
    buf = {k: torch.empty((T, n, w)) for k, w in (("obs", 6), ("z", 2))}
    scal = {k: torch.empty((T, n)) for k in ("logp", "value", "reward", "done")}
    boot: list = []
    std = agent.log_std.exp()
    for t in range(T):
        x = torch.from_numpy(obs)
        xn = agent.normalise(x)
        mean = agent.actor(xn)
        z = mean + std * torch.randn(mean.shape, generator=gen)
        buf["obs"][t], buf["z"][t] = x, z
        scal["logp"][t] = agent.log_prob(mean, z)
        scal["value"][t] = agent.critic(xn).squeeze(-1)
        obs, reward, ended = _repeat(batch, torch.sigmoid(z).numpy(), settings, t, boot)
        scal["reward"][t] = torch.from_numpy(reward)
        scal["done"][t] = torch.from_numpy(ended.astype(np.float32))
    if boot:  # the value of each time-limited episode's last state, discounted to its decision
        values = agent.critic(agent.normalise(torch.from_numpy(np.concatenate([b[3] for b in boot])))).squeeze(-1)
        at = 0
        for t, idx, factor, _ in boot:
            scal["reward"][t, torch.from_numpy(idx)] += factor * values[at : at + len(idx)]
            at += len(idx)
    last = agent.critic(agent.normalise(torch.from_numpy(obs))).squeeze(-1)
    return Rollout(buf["obs"], buf["z"], scal["logp"], scal["value"], scal["reward"], scal["done"], last), obs


def gae(rollout: Rollout, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(advantages, returns), ``(T, N)``: generalised advantage estimation per decision (discount ``gamma``)."""
    T = rollout.reward.shape[0]
    adv = torch.empty_like(rollout.reward)
    last = torch.zeros_like(rollout.last_value)
    for t in reversed(range(T)):
        next_value = rollout.last_value if t == T - 1 else rollout.value[t + 1]
        live = 1.0 - rollout.done[t]
        delta = rollout.reward[t] + gamma * live * next_value - rollout.value[t]
        last = delta + gamma * lam * live * last
        adv[t] = last
    return adv, adv + rollout.value


def update(
    agent: ActorCritic,
    opt: torch.optim.Optimizer,
    rollout: Rollout,
    settings: PPOSettings,
    gen: torch.Generator,
) -> dict[str, float]:
    """``epochs`` passes of ``minibatches`` clipped-surrogate steps over the rollout; returns their means."""
    adv, ret = gae(rollout, settings.decision_gamma, settings.gae_lambda)
    obs, z, logp0 = rollout.obs.reshape(-1, 6), rollout.z.reshape(-1, 2), rollout.logp.reshape(-1)
    adv, ret = adv.reshape(-1), ret.reshape(-1)
    xn_all = agent.normalise(obs)  # the statistics are frozen over the update: normalise once
    size = len(obs)
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "approx_kl": 0.0, "clip_fraction": 0.0}
    steps, kl = 0, 0.0
    for _ in range(settings.epochs):
        order = torch.randperm(size, generator=gen)
        for idx in order.chunk(settings.minibatches):
            xn, a = xn_all[idx], adv[idx]
            a = (a - a.mean()) / (a.std() + 1e-8)
            log_ratio = agent.log_prob(agent.actor(xn), z[idx]) - logp0[idx]
            ratio = log_ratio.exp()
            clipped = ratio.clamp(1.0 - settings.clip_range, 1.0 + settings.clip_range)
            policy_loss = -torch.min(ratio * a, clipped * a).mean()
            value_loss = 0.5 * (agent.critic(xn).squeeze(-1) - ret[idx]).pow(2).mean()
            entropy = (agent.log_std + 0.5 + _LOG_SQRT_2PI).sum()
            opt.zero_grad(set_to_none=True)
            (policy_loss + value_loss - settings.ent_coef * entropy).backward()
            nn.utils.clip_grad_norm_([*agent.actor.parameters(), agent.log_std], settings.max_grad_norm)
            nn.utils.clip_grad_norm_(agent.critic.parameters(), settings.max_grad_norm)
            opt.step()
            with torch.no_grad():
                kl = float(((ratio - 1) - log_ratio).mean())
                stats["policy_loss"] += float(policy_loss)
                stats["value_loss"] += float(value_loss)
                stats["approx_kl"] += kl
                stats["clip_fraction"] += float(((ratio - 1).abs() > settings.clip_range).float().mean())
            steps += 1
    if settings.kl_target > 0:  # kl: how far the last minibatch's policy had moved from the rollout's
        _adapt(opt, kl, settings.kl_target)
    return {k: v / steps for k, v in stats.items()} | {"learning_rate": opt.param_groups[0]["lr"]}


def _adapt(opt: torch.optim.Optimizer, kl: float, target: float) -> None:
    """The adaptive step of large-batch PPO (as in rl-games), once per update: an update that moved the
    policy more than twice ``target`` from the rollout's shrinks the next one's step by 1.5, one that moved
    it less than half grows it by 1.5. Per minibatch (rl-games' choice) the KL accumulated within an
    update drove the step to its floor at every update of 5 x 32 minibatches."""
    for group in opt.param_groups:
        if kl > 2.0 * target:
            group["lr"] = max(group["lr"] / 1.5, 1e-5)
        elif kl < 0.5 * target:
            group["lr"] = min(group["lr"] * 1.5, 1e-2)
