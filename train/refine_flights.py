"""The flights ``train.refine`` trains on and the cost it lowers along them (see :mod:`train.refine`).

* :func:`draw_drones`: randomised drones (delay on the physics-step grid, motor lag, mass, thrust).
* :class:`LeadIn`: the network's own flights, flown by the native kernel; a training flight starts
  where one of them stands some seconds before it arrives.
* :func:`fly_window`: one batch of flights through the differentiable twin, the cost summed along
  them and backpropagated (whole, or in truncated segments).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from quad2d_env.config import Quad2DConfig, QuadParams
from quad2d_env.simulator import Simulator
from quad2d_env.twin import Twin, TwinState

__all__ = ["Cost", "LeadIn", "draw_drones", "fly_window", "TERMS"]

TERMS = ("time", "power", "hold")
"""The objective's terms, in the order :func:`fly_window` reports them."""


@dataclass(frozen=True)
class Cost:
    """The objective of a flight of ``steps`` control periods (per drone, averaged over the batch).

    ``(1 - eps) * sum_k dt * a_k + eps * int (u1^2 + u2^2) dt + hold_weight * mean over the last
    ``hold_steps`` periods of rho_k^2``. ``a = r^p / (1 + r^p)`` is a smooth "not arrived yet",
    ``r^2 = (d / (s R))^2 + (v / (s V))^2`` with the config's arrival radius R and speed V and the
    softness ``s`` (``arrive_scale``): near 1 until the drone nears the arrival region, 1/2 on its
    edge (s = 1), so its sum is a smooth arrival time and arriving sooner lowers it (the paper's
    (1 - eps) t_f on a fixed horizon). The sharpness ``p`` (``arrive_power``, 2 by default): a larger
    one makes ``a`` nearer the first-arrival indicator, so that once inside the region a drone gains
    little by going deeper (with p = 2, a is still 0.2 at half the radius, which rewards slowing
    into the region as much as arriving early). ``rho^2 = (d / R)^2 + (v / V)^2``: the hold term keeps the
    drone in the region over the last seconds. The power term is the kernel's energy of the
    commands that reached the rotors.
    """

    eps: float
    dt: float
    steps: int
    hold_steps: int
    hold_weight: float
    arrive_radius: float
    arrive_speed: float
    arrive_scale: float = 1.0
    arrive_power: float = 2.0

    @classmethod
    def of(
        cls,
        config: Quad2DConfig,
        eps: float,
        horizon: float,
        hold_time: float,
        hold_weight: float,
        scale: float,
        power: float = 2.0,
    ) -> Cost:
        """The cost of flights of ``horizon`` s under ``config`` (its dt, arrival radius and speed)."""
        steps = int(round(horizon / config.dt))
        hold = min(steps, int(round(hold_time / config.dt)))
        r, v = config.arrival_radius, config.arrival_speed
        return cls(eps, config.dt, steps, hold, hold_weight, r, v, scale, power)

    def terms(self, s: TwinState, energy: torch.Tensor, k: int) -> tuple[torch.Tensor, ...]:
        """The three terms (per drone) of control period ``k`` (0-based), after it."""
        ex, ez = s.state[0] - s.target[0], s.state[1] - s.target[1]
        d2, v2 = ex * ex + ez * ez, s.state[2] * s.state[2] + s.state[3] * s.state[3]
        r2 = d2 / (self.arrive_scale * self.arrive_radius) ** 2 + v2 / (self.arrive_scale * self.arrive_speed) ** 2
        rp = r2 if self.arrive_power == 2.0 else r2 ** (0.5 * self.arrive_power)
        time = ((1.0 - self.eps) * self.dt) * rp / (1.0 + rp)
        power = self.eps * energy
        if k < self.steps - self.hold_steps:
            return time, power, torch.zeros_like(time)
        rho2 = d2 / self.arrive_radius**2 + v2 / self.arrive_speed**2
        return time, power, (self.hold_weight / self.hold_steps) * rho2


def draw_drones(
    config: Quad2DConfig,
    n: int,
    rng: np.random.Generator,
    delay_range: Sequence[float],
    lag_range: Sequence[float],
    mass_range: Sequence[float],
    thrust_range: Sequence[float],
) -> tuple[list[QuadParams], np.ndarray, np.ndarray]:
    """``n`` drones: (params, delays in s, motor time constants in s), each drawn uniformly in its range.

    Delays are whole physics steps (the kernel's resolution) between the range's ends; mass and
    thrust are factors of ``config.params`` (thrust scales the minimum and maximum thrust alike,
    as the robustness suite's cases do).
    """
    h = config.physics_dt
    lo, hi = math.ceil(delay_range[0] / h - 1e-9), math.floor(delay_range[1] / h + 1e-9)
    delays = rng.integers(lo, hi + 1, n) * h
    taus = rng.uniform(lag_range[0], lag_range[1], n)
    mass = rng.uniform(mass_range[0], mass_range[1], n)
    thrust = rng.uniform(thrust_range[0], thrust_range[1], n)
    p = config.params
    params = [p.scaled(mass=m, thrust_min=t, thrust_max=t) for m, t in zip(mass.tolist(), thrust.tolist())]
    return params, delays, taus


@dataclass(frozen=True)
class LeadIn:
    """The network's own flights from box starts, flown by the native kernel: where training flights start.

    ``track`` ``(n, T + 1, 6)``: the states; ``issued`` ``(n, T, 2)``: the clipped commands;
    ``arrival`` ``(n,)``: the period of first arrival (-1: never, within the config's time limit).
    """

    track: np.ndarray
    issued: np.ndarray
    arrival: np.ndarray
    reset_throttle: float

    @classmethod
    def fly(cls, act: Callable[[np.ndarray], np.ndarray], config: Quad2DConfig, starts: np.ndarray) -> LeadIn:
        """Fly ``act`` from the relative ``starts`` (target at the origin) until each has arrived or failed.

        The nominal drone without delay or lag: these flights only choose where training flights
        start, and each training flight then flies its own drone from there.
        """
        n = len(starts)
        flat = dataclasses.replace(config, delay=0.0, motor_time_constant=0.0, observation_bias=(0.0,) * 6)
        sim = Simulator(flat, n)
        sim.reset(slice(None), starts, np.zeros((n, 2)))
        lo, hi = config.throttle_limits
        states, commands = [sim.states], []
        arrival, failed = np.full(n, -1), np.zeros(n, dtype=bool)
        for k in range(config.max_episode_steps):
            u = np.clip(np.asarray(act(sim.obs.astype(np.float64)), dtype=np.float64).reshape(n, 2), lo, hi)
            sim.step(u)
            states.append(sim.states)
            commands.append(u)
            arrival[(arrival < 0) & sim.arrived] = k + 1
            failed |= sim.failed
            if ((arrival >= 0) | failed).all():  # a drone that left the box never arrives
                break
        return cls(np.stack(states, axis=1), np.stack(commands, axis=1), arrival, float(config.reset_throttle))

    def windows(self, rng: np.random.Generator, n: int, lead: int, periods: int) -> tuple[np.ndarray, ...]:
        """``n`` training starts: a flight each (a permutation of them, repeated as needed), at a period
        up to ``lead`` before its arrival (its start when it arrives sooner or never).

        Returns (states ``(n, 6)``, motors ``(n, 2)``: the last command issued, the ``periods``
        commands issued before, newest first ``(n, periods, 2)``, the flights, the periods picked).
        """
        flight = np.concatenate([rng.permutation(len(self.arrival)) for _ in range(-(-n // len(self.arrival)))])[:n]
        arrival = self.arrival[flight]
        pick = np.where(arrival >= 0, np.maximum(0, arrival - rng.integers(0, lead + 1, n)), 0)
        back = pick[:, None] - 1 - np.arange(max(periods, 1))[None, :]  # commands before the pick, newest first
        issued = self.issued[flight[:, None], np.maximum(back, 0)]
        issued[back < 0] = self.reset_throttle  # before the first command: the kernel's reset throttle
        return self.track[flight, pick], issued[:, 0], issued[:, :periods], flight, pick


def fly_window(
    model: torch.nn.Module, twin: Twin, s: TwinState, cost: Cost, segment: int = 0, backward: bool = True
) -> np.ndarray:
    """Fly ``cost.steps`` control periods of ``model`` through ``twin`` from ``s``; the batch means of the
    terms (:data:`TERMS`). With ``backward`` the objective is backpropagated into ``model``'s
    gradients: whole (``segment`` 0), or every ``segment`` periods, cutting the graph there
    (truncated backpropagation: the state carries on, its history's gradient is dropped).
    """
    totals = [torch.zeros((), dtype=torch.float64) for _ in TERMS]
    part: torch.Tensor | None = None
    for k in range(cost.steps):
        u = model(twin.observe(s))
        s, energy = twin.step(s, u)
        terms = [t.mean() for t in cost.terms(s, energy, k)]
        step = terms[0] + terms[1] + terms[2]
        part = step if part is None else part + step
        totals = [a + t.detach() for a, t in zip(totals, terms)]
        if (segment and (k + 1) % segment == 0) or k == cost.steps - 1:
            if backward:
                part.backward()
            part = None
            s = TwinState(s.state.detach(), s.pending.detach(), s.target)
    return np.array([float(t) for t in totals])
