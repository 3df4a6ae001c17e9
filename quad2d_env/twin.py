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
each for autograd cost four times as long as the forward and reverse passes written out.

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

    def reset(self, states: np.ndarray | Tensor, targets: np.ndarray | Tensor) -> TwinState:
        """Drones at absolute ``states`` ``(n, 6)`` with ``targets`` ``(n, 2)``; the motors and every
        pending command at the config's reset throttle, as the kernel's ``place`` fills them."""
        states, targets = self._tensor(states), self._tensor(targets)
        if states.shape != (self.n, 6) or targets.shape != (self.n, 2):
            raise ValueError(
                f"Twin.reset: states must be ({self.n}, 6) and targets ({self.n}, 2), got "
                f"{tuple(states.shape)} and {tuple(targets.shape)}"
            )
        thr = float(self.config.reset_throttle)
        motors = torch.full((2, self.n), thr, dtype=self.dtype, device=self.device)
        pending = torch.full((self.periods, 2, self.n), thr, dtype=self.dtype, device=self.device)
        return TwinState(torch.cat([states.T, motors]).contiguous(), pending, targets.T.contiguous())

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


def _accel(th: Tensor, vx: Tensor, vz: Tensor, m1: Tensor, m2: Tensor, coef: tuple[Tensor, ...]) -> tuple[Tensor, ...]:
    """The kernel's ``accel``, and what its reverse pass needs: (ax, az, qd, sin, cos, thrust)."""
    thr, base, rot, drag, g = coef
    T = (m1 + m2) * thr + base
    sin, cos = torch.sin(th), torch.cos(th)
    return -T * sin - drag * vx, T * cos - g - drag * vz, rot * (m2 - m1), sin, cos, T


def _rk4(y: tuple[Tensor, ...], a1: Tensor, a2: Tensor, coef: tuple[Tensor, ...], lagw, h: float, lag: bool):  # noqa: ANN001, ANN202
    """One physics step, written as the kernel's ``rk4`` is (same terms, same order).

    Returns the new 8 rows and the stage values the reverse pass reads: sin, cos and thrust of each stage.
    """
    x, z, vx, vz, th, q, m1, m2 = y
    hh, h6 = 0.5 * h, h / 6.0
    if lag:  # m(t) = a + (m0 - a) exp(-t / tau): the stages read it with the kernel's weights
        w0, wh, w1, e1 = lagw
        d1, d2 = m1 - a1, m2 - a2
        mk = ((a1 + d1 * w0, a2 + d2 * w0), (a1 + d1 * wh, a2 + d2 * wh), (a1 + d1 * w1, a2 + d2 * w1))
        end = (a1 + d1 * e1, a2 + d2 * e1)
    else:
        mk = ((a1, a2),) * 3
        end = (a1, a2)
    ax1, az1, qd1, s1, c1, T1 = _accel(th, vx, vz, *mk[0], coef)
    vx2, vz2, th2, q2 = vx + hh * ax1, vz + hh * az1, th + hh * q, q + hh * qd1
    ax2, az2, qd2, s2, c2, T2 = _accel(th2, vx2, vz2, *mk[1], coef)
    vx3, vz3, th3, q3 = vx + hh * ax2, vz + hh * az2, th + hh * q2, q + hh * qd2
    ax3, az3, qd3, s3, c3, T3 = _accel(th3, vx3, vz3, *mk[1], coef)
    vx4, vz4, th4, q4 = vx + h * ax3, vz + h * az3, th + h * q3, q + h * qd3
    ax4, az4, qd4, s4, c4, T4 = _accel(th4, vx4, vz4, *mk[2], coef)
    out = (
        x + h6 * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4),
        z + h6 * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4),
        vx + h6 * (ax1 + 2.0 * ax2 + 2.0 * ax3 + ax4),
        vz + h6 * (az1 + 2.0 * az2 + 2.0 * az3 + az4),
        th + h6 * (q + 2.0 * q2 + 2.0 * q3 + q4),
        q + h6 * (qd1 + 2.0 * qd2 + 2.0 * qd3 + qd4),
        *end,
    )
    return out, (s1, c1, T1, s2, c2, T2, s3, c3, T3, s4, c4, T4)


def _accel_vjp(gax: Tensor, gaz: Tensor, gqd: Tensor, sin: Tensor, cos: Tensor, T: Tensor, coef: tuple[Tensor, ...]):  # noqa: ANN202
    """Adjoints of accel's inputs (theta, vx, vz, m1, m2) from those of its outputs (ax, az, qd)."""
    thr, _, rot, drag, _ = coef
    gT = cos * gaz - sin * gax
    gth = -T * (cos * gax + sin * gaz)
    tg, rg = thr * gT, rot * gqd
    return gth, -drag * gax, -drag * gaz, tg - rg, tg + rg


def _rk4_vjp(
    g: list[Tensor], saved: Tensor, a1: Tensor, a2: Tensor, coef: tuple[Tensor, ...], lagw, h: float, lag: bool
):  # noqa: ANN001, ANN202
    """The reverse pass of :func:`_rk4`: adjoints of the 8 input rows and of (a1, a2) from the outputs'."""
    gx, gz, gvx, gvz, gth, gq, gm1, gm2 = g
    s1, c1, T1, s2, c2, T2, s3, c3, T3, s4, c4, T4 = saved.unbind(0)
    hh, k1 = 0.5 * h, h / 6.0
    k2 = 2.0 * k1
    # Stage 4 (t = h): the last stage's values enter the sums once.
    th4, vx4, vz4, m14, m24 = _accel_vjp(k1 * gvx, k1 * gvz, k1 * gq, s4, c4, T4, coef)
    vx4, vz4, q4 = vx4 + k1 * gx, vz4 + k1 * gz, k1 * gth
    # Stage 3 (t = h/2), read by stage 4 through vx4 = vx + h ax3, th4 = th + h q3, q4 = q + h qd3.
    th3, vx3, vz3, m13, m23 = _accel_vjp(k2 * gvx + h * vx4, k2 * gvz + h * vz4, k2 * gq + h * q4, s3, c3, T3, coef)
    vx3, vz3, q3 = vx3 + k2 * gx, vz3 + k2 * gz, k2 * gth + h * th4
    # Stage 2 (t = h/2), read by stage 3 with hh.
    th2, vx2, vz2, m12, m22 = _accel_vjp(k2 * gvx + hh * vx3, k2 * gvz + hh * vz3, k2 * gq + hh * q3, s2, c2, T2, coef)
    vx2, vz2, q2 = vx2 + k2 * gx, vz2 + k2 * gz, k2 * gth + hh * th3
    # Stage 1 (t = 0), at the input state.
    th1, vx1, vz1, m11, m21 = _accel_vjp(k1 * gvx + hh * vx2, k1 * gvz + hh * vz2, k1 * gq + hh * q2, s1, c1, T1, coef)
    g_vx = gvx + k1 * gx + vx1 + vx2 + vx3 + vx4
    g_vz = gvz + k1 * gz + vz1 + vz2 + vz3 + vz4
    g_th = gth + th1 + th2 + th3 + th4
    g_q = gq + k1 * gth + hh * th2 + q2 + q3 + q4
    sum1, sum2 = m11 + m12 + m13 + m14 + gm1, m21 + m22 + m23 + m24 + gm2
    if lag:  # stage k reads a + (m - a) w_k, the end a + (m - a) e1
        w0, wh, w1, e1 = lagw
        g_m1 = w0 * m11 + wh * (m12 + m13) + w1 * m14 + e1 * gm1
        g_m2 = w0 * m21 + wh * (m22 + m23) + w1 * m24 + e1 * gm2
        ga1, ga2 = sum1 - g_m1, sum2 - g_m2
    else:  # the stages and the end read the command itself
        g_m1, g_m2, ga1, ga2 = torch.zeros_like(gm1), torch.zeros_like(gm2), sum1, sum2
    return [gx, gz, g_vx, g_vz, g_th, g_q, g_m1, g_m2], ga1, ga2


class _Substeps(torch.autograd.Function):
    """The physics steps of one control period: (state (8, n), applied commands (substeps, 2, n)) ->
    (state (8, n), energy (n,)), with the reverse pass written out (see the module's docstring)."""

    @staticmethod
    def forward(ctx: Any, state: Tensor, applied: Tensor, coef: Tensor, lagw: Tensor, h: float, lag: bool):  # noqa: ANN205
        c = tuple(coef.unbind(0))
        w = tuple(lagw.unbind(0))
        y = tuple(state.unbind(0))
        energy = torch.zeros_like(y[0])
        saved = []
        for a1, a2 in applied.unbind(0):
            y, keep = _rk4(y, a1, a2, c, w, h, lag)
            saved.append(torch.stack(keep))
            energy = energy + (a1 * a1 + a2 * a2) * h
        ctx.save_for_backward(torch.stack(saved), applied, coef, lagw)
        ctx.h, ctx.lag = h, lag
        return torch.stack(y), energy

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, g_state: Tensor, g_energy: Tensor):  # noqa: ANN205
        saved, applied, coef, lagw = ctx.saved_tensors
        c, w, h = tuple(coef.unbind(0)), tuple(lagw.unbind(0)), ctx.h
        g = list(g_state.unbind(0))
        g_applied = torch.empty_like(applied)
        for sub in range(applied.shape[0] - 1, -1, -1):
            a1, a2 = applied[sub].unbind(0)
            g, ga1, ga2 = _rk4_vjp(g, saved[sub], a1, a2, c, w, h, ctx.lag)
            g_applied[sub, 0] = ga1 + (2.0 * h) * a1 * g_energy
            g_applied[sub, 1] = ga2 + (2.0 * h) * a2 * g_energy
        return torch.stack(g), g_applied, None, None, None, None
