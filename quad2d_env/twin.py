"""A differentiable twin of the native kernel: the same step, batched, in torch.

One physics: this is not a second place to change the model. The kernel (``_sim.c``) is the
simulator; this module follows it operation for operation so that gradients can flow through
closed-loop flights (``train.refine``), and ``tests/test_twin.py`` holds it to the kernel
(1e-9 in float64 over 2,000 control steps, with delay, motor lag, drag and randomised drones).
Change the kernel, then this, and the test says whether they still agree. Every number is read
from the one :class:`~quad2d_env.config.Quad2DConfig` / :class:`~quad2d_env.config.QuadParams`
through the simulator's own helpers (:func:`~quad2d_env.simulator.coefficients`,
:func:`~quad2d_env.simulator.lag_weights`), never restated.

What it models, as the kernel does: per control period ``dt``, ``substeps`` classical RK4 steps
of ``h = dt / substeps``; commands clipped to ``throttle_limits`` and applied after a delay of
whole physics steps (the kernel's ring buffer: a command issued at physics step ``p`` acts from
step ``p + delay_steps``, so a delay that is not a whole number of control periods splits a
period between two commands); the motor lag in closed form within each physics step, the RK4
stages reading it with the kernel's weights; linear drag; the observation bias (added to what
the policy sees only). What it leaves out: the episode bookkeeping (arrival, hold clocks,
failure flags, rewards): a differentiable objective is the caller's (``train.refine``).

Beyond one kernel, each drone may have its own delay and motor lag (a kernel has one of each):
a batch of randomised drones flies in one call, and is equal drone by drone to kernels of one
drone's configuration each. Observations are in the twin's dtype; the kernel's are float32.

Gradients: with respect to the states, the pending commands and the actions (not the drone's
parameters). The physics steps of a control period are one autograd node with a hand-written
reverse pass (:class:`_Substeps`, checked against finite differences by ``torch.autograd.gradcheck``
in the tests): the RK4 stages are some hundred small tensor operations per period, and recording
each for autograd took 21-30 ms per period of 1024 drones, forward and backward, against 8.5 ms
with the reverse pass written out (one thread of a busy 2-core machine).

torch is imported by this module only: ``import quad2d_env`` does not import it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch

from .config import Quad2DConfig, QuadParams
from .simulator import coefficients, lag_weights

__all__ = ["Twin", "TwinState"]

_LAG_KEYS = ("lag_w0", "lag_wh", "lag_w1", "lag_e1")
Tensor = torch.Tensor


class TwinState(NamedTuple):
    """Where a batch of twin drones stands between control periods (rows as the kernel's arrays).

    ``state``: ``(8, n)``, absolute ``x z vx vz theta q`` and the throttle reaching each rotor
    (``motor1 motor2``); ``pending``: ``(L, 2, n)``, the clipped commands of the last ``L``
    control periods, newest first (``L``: the longest delay in control periods, rounded up);
    ``target``: ``(2, n)``, absolute target positions.
    """

    state: Tensor
    pending: Tensor
    target: Tensor


def _per_drone(values: Sequence[float] | np.ndarray | float | None, default: float, n: int, name: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(default if values is None else values, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"Twin: {name} must be finite, got {values!r}")
    return arr


class Twin:
    """``n`` drones of ``config`` as torch tensors: :meth:`reset`, then :meth:`step` with actions.

    Args:
        config: everything the kernel reads (time step, substeps, throttle limits, reset throttle,
            observation bias, and the default delay, motor lag and drone).
        n: the batch size (default: the length of ``params``, ``delays`` or ``motor_time_constants``).
        params: one :class:`QuadParams` per drone (default ``config.params`` for all).
        delays: per-drone actuation delays, s (default ``config.delay``); each must be a whole
            number of physics steps, as the config requires of its own.
        motor_time_constants: per-drone motor lag, s (default ``config.motor_time_constant``).
        dtype: ``torch.float64`` (parity with the kernel) or ``torch.float32``.
    """

    def __init__(
        self,
        config: Quad2DConfig,
        n: int | None = None,
        params: Sequence[QuadParams] | None = None,
        delays: Sequence[float] | np.ndarray | float | None = None,
        motor_time_constants: Sequence[float] | np.ndarray | float | None = None,
        dtype: torch.dtype = torch.float64,
        device: str | torch.device = "cpu",
    ) -> None:
        if n is None:
            sized = [len(v) for v in (params, delays, motor_time_constants) if isinstance(v, (Sequence, np.ndarray))]
            n = sized[0] if sized else 1
        if n < 1:
            raise ValueError(f"Twin: n must be >= 1, got {n}")
        if dtype not in (torch.float64, torch.float32):
            raise ValueError(f"Twin: dtype must be torch.float64 or torch.float32, got {dtype}")
        params = [config.params] * n if params is None else list(params)
        if len(params) != n:
            raise ValueError(f"Twin: got {len(params)} QuadParams for {n} drones")
        stiff = [p.drag for p in params if p.drag >= config.max_drag]
        if stiff:  # the rule Simulator.reset applies to per-drone parameters
            raise ValueError(f"Twin: QuadParams.drag={max(stiff)!r} 1/s is too stiff for RK4 (< {config.max_drag:.6g})")
        self.config, self.n, self.dtype, self.device = config, n, dtype, torch.device(device)
        self.params = params
        delay = _per_drone(delays, config.delay, n, "delays")
        tau = _per_drone(motor_time_constants, config.motor_time_constant, n, "motor_time_constants")
        # Each distinct value goes through the config itself: its validation (whole physics steps,
        # tau >= 0) and the simulator's own lag weights, so nothing here restates the kernel's rules.
        steps = {d: dataclasses.replace(config, delay=d).delay_steps for d in set(delay.tolist())}
        weights = {t: lag_weights(dataclasses.replace(config, motor_time_constant=t)) for t in set(tau.tolist())}
        self.delay_steps = np.array([steps[d] for d in delay.tolist()], dtype=np.int64)
        """Per-drone delay in physics steps."""
        self.motor_time_constants = tau
        """Per-drone motor lag, s."""
        self.lag = bool(np.any(tau > 0))
        """Whether any drone has motor lag (without it the stages read the commands themselves)."""
        nsub = config.substeps
        self.periods = int(-(-int(self.delay_steps.max()) // nsub))
        """Control periods the oldest pending command may wait: the length of :attr:`TwinState.pending`."""
        self._coef = self._tensor(np.array([coefficients(p) for p in params]).T)  # (5, n): thr base rot drag g
        self._lagw = self._tensor(np.array([[weights[t][k] for k in _LAG_KEYS] for t in tau.tolist()]).T)
        # Physics sub-step s of a period reads the command issued ceil((delay - s) / substeps) periods
        # earlier (0: this period's): the kernel's ring buffer, read on the control grid.
        lookback = -((np.arange(nsub)[:, None] - self.delay_steps[None, :]) // nsub)
        self._lookback = torch.as_tensor(lookback, device=self.device)[:, None, :].expand(nsub, 2, n).contiguous()
        self._limits = tuple(float(v) for v in config.throttle_limits)
        self._bias = self._tensor(np.asarray(config.observation_bias, dtype=float))[:, None]

    def _tensor(self, value: np.ndarray | Tensor) -> Tensor:
        return torch.as_tensor(value, dtype=self.dtype, device=self.device)

    def reset(
        self,
        states: np.ndarray | Tensor,
        targets: np.ndarray | Tensor,
        motors: np.ndarray | Tensor | None = None,
        pending: np.ndarray | Tensor | None = None,
    ) -> TwinState:
        """Drones at absolute ``states`` ``(n, 6)`` with ``targets`` ``(n, 2)``.

        The motors and every pending command are at the config's reset throttle, as the kernel's
        ``place`` fills them, unless given: ``motors`` ``(n, 2)``, the throttle reaching the rotors;
        ``pending`` ``(n, L, 2)``, the commands of the last :attr:`periods` control periods, newest
        first (to start a flight where another one stands).
        """
        states, targets = self._tensor(states), self._tensor(targets)
        if states.shape != (self.n, 6) or targets.shape != (self.n, 2):
            raise ValueError(
                f"Twin.reset: states must be ({self.n}, 6) and targets ({self.n}, 2), got "
                f"{tuple(states.shape)} and {tuple(targets.shape)}"
            )
        thr = float(self.config.reset_throttle)
        rows = torch.full((2, self.n), thr, dtype=self.dtype, device=self.device)
        queue = torch.full((self.periods, 2, self.n), thr, dtype=self.dtype, device=self.device)
        if motors is not None:
            rows = self._tensor(motors).reshape(self.n, 2).T
        if pending is not None:
            queue = self._tensor(pending).reshape(self.n, self.periods, 2).permute(1, 2, 0)
        return TwinState(torch.cat([states.T, rows]).contiguous(), queue.contiguous(), targets.T.contiguous())

    def observe(self, s: TwinState) -> Tensor:
        """What the policy sees, ``(n, 6)``: the state relative to the target, plus the observation bias."""
        rel = torch.cat([s.state[:2] - s.target, s.state[2:6]]) + self._bias
        return rel.T

    def step(self, s: TwinState, action: Tensor) -> tuple[TwinState, Tensor]:
        """One control period with ``action`` ``(n, 2)`` issued now.

        Returns the new state and each drone's ``int (a1^2 + a2^2) dt`` over the commands applied
        in the period (the kernel's energy term). Actions are clipped to ``throttle_limits`` first,
        as the kernel does (so the gradient is zero where an action is clipped); they must be finite.
        """
        cmd = torch.clamp(action.to(self.dtype).T, *self._limits)
        history = torch.cat([cmd[None], s.pending]) if self.periods else cmd[None]  # (L + 1, 2, n), newest first
        nsub = self.config.substeps
        applied = history.gather(0, self._lookback) if self.periods else cmd[None].expand(nsub, 2, self.n)
        state, energy = _Substeps.apply(
            s.state, applied.contiguous(), self._coef, self._lagw, self.config.physics_dt, self.lag
        )
        return TwinState(state, history[:-1], s.target), energy


class _Physics(NamedTuple):
    """Per-drone rows the physics steps read: the kernel's coefficients, and two derived from them."""

    thr: Tensor
    base: Tensor
    rot: Tensor
    drag: Tensor
    gravity: Tensor
    """(2, n): (0, g), what the accelerations lose to gravity."""
    minus_drag: Tensor

    @classmethod
    def of(cls, coef: Tensor) -> _Physics:
        thr, base, rot, drag, g = coef.unbind(0)
        return cls(thr, base, rot, drag, torch.stack([torch.zeros_like(g), g]), -drag)


def _derivative(y: Tensor, m: Tensor, c: _Physics) -> tuple[Tensor, Tensor, Tensor]:
    """The kernel's ``accel`` on rows: ``y = (vx, vz, theta, q)`` and motors ``m`` (2, n) -> ``dy/dt``
    ``(ax, az, q, qd)``, and what the reverse pass reads: ``(-sin, cos)`` of the pitch, the thrust."""
    T = torch.addcmul(c.base, m.sum(0), c.thr)  # (m1 + m2) dF/m + 2 F_min/m
    th = y[2]
    sc = torch.stack([torch.sin(th).neg_(), torch.cos(th)])
    a = torch.addcmul(sc * T - c.gravity, c.drag, y[0:2], value=-1.0)  # -T sin - beta vx, T cos - g - beta vz
    qd = c.rot * (m[1] - m[0])
    return torch.cat([a, y[3:4], qd[None]]), sc, T


def _derivative_vjp(gk: Tensor, sc: Tensor, T: Tensor, c: _Physics) -> tuple[Tensor, Tensor]:
    """Adjoints of :func:`_derivative`'s inputs ``y`` (4, n) and ``m`` (2, n) from those of its output."""
    ga = gk[0:2]
    gT = (sc * ga).sum(0)
    gth = T * (sc[0] * ga[1] - sc[1] * ga[0])  # d(-sin, cos)/dtheta = (-cos, -sin)
    gy = torch.cat([ga * c.minus_drag, gth[None], gk[2:3]])
    tg, rg = c.thr * gT, c.rot * gk[3]
    return gy, torch.stack([tg - rg, tg + rg])


def _rk4(
    state: Tensor, a: Tensor, c: _Physics, lagw: tuple[Tensor, ...], h: float, lag: bool
) -> tuple[Tensor, list[Tensor]]:
    """One physics step of the rows ``state`` (8, n) under the applied commands ``a`` (2, n), as the
    kernel's ``rk4`` (the same stages and weights; rows at a time). Returns the new rows and the
    stage values the reverse pass reads."""
    p, y, m = state[0:2], state[2:6], state[6:8]
    if lag:  # m(t) = a + (m0 - a) exp(-t / tau): the stages read it with the kernel's weights
        w0, wh, w1, e1 = lagw
        d = m - a
        m0, mh, m1, end = (torch.addcmul(a, d, w) for w in (w0, wh, w1, e1))
    else:  # the stages and the end read the command itself
        m0 = mh = m1 = end = a
    k1, sc1, T1 = _derivative(y, m0, c)
    y2 = torch.add(y, k1, alpha=0.5 * h)
    k2, sc2, T2 = _derivative(y2, mh, c)
    y3 = torch.add(y, k2, alpha=0.5 * h)
    k3, sc3, T3 = _derivative(y3, mh, c)
    y4 = torch.add(y, k3, alpha=h)
    k4, sc4, T4 = _derivative(y4, m1, c)
    h6 = h / 6.0
    dy = torch.add(k1, k2, alpha=2.0).add_(k3, alpha=2.0).add_(k4)
    dp = torch.add(y[0:2], y2[0:2], alpha=2.0).add_(y3[0:2], alpha=2.0).add_(y4[0:2])
    out = torch.cat([torch.add(p, dp, alpha=h6), torch.add(y, dy, alpha=h6), end])
    return out, [sc1, T1, sc2, T2, sc3, T3, sc4, T4]


def _rk4_vjp(
    g: Tensor, keep: Sequence[Tensor], c: _Physics, lagw: tuple[Tensor, ...], h: float, lag: bool
) -> tuple[Tensor, Tensor]:
    """The reverse pass of :func:`_rk4`: adjoints of the input rows (8, n) and of ``a`` (2, n) from the outputs'."""
    gp, gy, gm = g[0:2], g[2:6], g[6:8]
    sc1, T1, sc2, T2, sc3, T3, sc4, T4 = keep
    k1, hh = h / 6.0, 0.5 * h
    k2 = 2.0 * k1
    k1gy, k2gy, k1gp, k2gp = gy * k1, gy * k2, gp * k1, gp * k2
    # Stage k's derivative enters the sums with weight k1 or k2 and the next stage's state with hh or h;
    # its state's velocity enters the position sum.
    gy4, gm4 = _derivative_vjp(k1gy, sc4, T4, c)
    gy4[0:2] += k1gp
    gy3, gm3 = _derivative_vjp(torch.add(k2gy, gy4, alpha=h), sc3, T3, c)
    gy3[0:2] += k2gp
    gy2, gm2 = _derivative_vjp(torch.add(k2gy, gy3, alpha=hh), sc2, T2, c)
    gy2[0:2] += k2gp
    gy1, gm1 = _derivative_vjp(torch.add(k1gy, gy2, alpha=hh), sc1, T1, c)
    gy1[0:2] += k1gp
    gy_in = gy + gy1 + gy2 + gy3 + gy4
    total = gm1 + gm2 + gm3 + gm4 + gm
    if lag:  # stage k reads a + (m - a) w_k, the end a + (m - a) e1
        w0, wh, w1, e1 = lagw
        gm_in = torch.addcmul(torch.addcmul(torch.addcmul(e1 * gm, w0, gm1), wh, gm2 + gm3), w1, gm4)
        return torch.cat([gp, gy_in, gm_in]), total - gm_in
    return torch.cat([gp, gy_in, torch.zeros_like(gm)]), total


class _Substeps(torch.autograd.Function):
    """The physics steps of one control period: (state (8, n), applied commands (substeps, 2, n)) ->
    (state (8, n), energy (n,)), with the reverse pass written out (see the module's docstring)."""

    @staticmethod
    def forward(ctx: Any, state: Tensor, applied: Tensor, coef: Tensor, lagw: Tensor, h: float, lag: bool):  # noqa: ANN205
        c, w = _Physics.of(coef), tuple(lagw.unbind(0))
        keep: list[Tensor] = []
        for a in applied.unbind(0):
            state, stages = _rk4(state, a, c, w, h, lag)
            keep += stages
        energy = (applied * applied).sum((0, 1)) * h  # the kernel's sum over the steps of (a1^2 + a2^2) h
        ctx.save_for_backward(applied, coef, lagw, *keep)
        ctx.h, ctx.lag = h, lag
        return state, energy

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, g_state: Tensor, g_energy: Tensor):  # noqa: ANN205
        applied, coef, lagw, *keep = ctx.saved_tensors
        c, w, h = _Physics.of(coef), tuple(lagw.unbind(0)), ctx.h
        g, g_applied = g_state, torch.empty_like(applied)
        for sub in range(applied.shape[0] - 1, -1, -1):
            g, g_applied[sub] = _rk4_vjp(g, keep[8 * sub : 8 * sub + 8], c, w, h, ctx.lag)
        g_applied += (2.0 * h) * applied * g_energy
        return g, g_applied, None, None, None, None
