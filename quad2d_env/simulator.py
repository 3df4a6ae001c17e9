"""N planar quadrotors stepped together by the native kernel.

:class:`Simulator` owns the arrays (structure-of-arrays, so the C loop over
drones vectorises) and hands them to ``_sim.Kernel``, which implements the
step.  The single environment uses ``num_envs=1``; the vector environments
use the same object with more drones, so both run exactly the same code.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from . import _sim
from .config import RK4_STABILITY, Quad2DConfig, QuadParams
from .dynamics import STATE_NAMES

__all__ = ["Simulator", "ARRIVED", "FAILED", "HELD", "TERMINATED", "TRUNCATED", "carry_forward", "default_threads"]

ARRIVED = 1
"""Bit of :attr:`Simulator.flags`: within arrival radius and speed tolerance."""
FAILED = 2
"""Bit of :attr:`Simulator.flags`: left the flight box, exceeded max pitch, or diverged."""
HELD = 4
"""Bit of :attr:`Simulator.flags`: inside the arrival region for ``hold_time`` since entering it."""
TERMINATED = 8
"""Bit of :attr:`Simulator.flags`: the episode ended (failed, or held with ``terminate_on_arrival``)."""
TRUNCATED = 16
"""Bit of :attr:`Simulator.flags`: the step limit was reached (also when the same step terminated, as
gymnasium's ``TimeLimit`` reports it)."""

_COEF_ROWS = 5  # thrust per throttle / m, base thrust / m, L dF / Ixx, drag, g

THREADS_ENV = "QUAD2D_NUM_THREADS"


def default_threads() -> int:
    """Threads a new Simulator uses for batches of at least ``_sim.PAR_MIN`` drones, the caller included.

    ``QUAD2D_NUM_THREADS`` if set, else 0: every core the process may run on (its
    affinity mask) while that measures faster than the calling thread alone; the
    kernel times both on recent steps, so on a machine busy with other jobs it falls
    back to one thread. The threads are the kernel's own pool, whose workers sleep on
    a condition variable between steps, so they take no core from a learner then, and
    the process-wide OpenMP runtime (shared with torch) is not used. Smaller batches
    always run on the calling thread. Results do not depend on the thread count.
    """
    raw = os.environ.get(THREADS_ENV, "0")
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"{THREADS_ENV} must be a non-negative integer, got {raw!r}") from None
    if value < 0:
        raise ValueError(f"{THREADS_ENV} must be a non-negative integer, got {raw!r}")
    return value


def _series(r: float, offset: int) -> float:
    """``sum_k (-r)^k / (k + offset)!`` for 0 <= r < 1, without the cancellation of its closed form."""
    term, total, k = 1.0 / math.factorial(offset), 0.0, 0
    while abs(term) > 1e-18 * abs(total) or k < 2:
        total += term
        k += 1
        term *= -r / (k + offset)
    return total


def lag_weights(config: Quad2DConfig) -> dict[str, float]:
    """The kernel's motor-lag constants for one physics step h: RK4 stage weights and the decay.

    Over a step the motor state is ``a + (m0 - a) e(t)``, ``e(t) = exp(-t / tau)``, exactly. The
    stages read ``a + (m0 - a) w`` (``w0`` at t = 0, ``wh`` at both midpoints, ``w1`` at h), with
    ``wh = e(h/2)`` and ``w0``, ``w1`` chosen so that RK4's quadrature is exact for ``e`` and for
    ``(h - t) e``: ``(w0 + 4 wh + w1) / 6 = I0`` and ``(w0 + 2 wh) / 6 = I1``, the means of ``e`` and
    ``(h - t) e / h`` over the step. ``e1 = e(h)`` ends the step. As tau grows the weights tend to the
    point values e(0), e(h/2), e(h) (they differ by ``(h/tau)^3 / 120``). Computed here with IEEE
    ``math``: the kernel is built with -ffast-math, which assumes no infinities, and a tiny tau
    makes ``h / tau`` infinite.
    """
    tau = config.motor_time_constant
    if tau <= 0:
        return {"lag_w0": 0.0, "lag_wh": 0.0, "lag_w1": 0.0, "lag_e1": 0.0}
    r = config.physics_dt / tau  # inf for a subnormal tau: every weight is then 0 (the motor follows at once)
    if r < 1.0:
        i0, i1 = _series(r, 1), _series(r, 2)
    else:
        inv = 1.0 / r
        i0, i1 = -math.expm1(-r) * inv, (1.0 + math.expm1(-r) * inv) * inv
    wh = math.exp(-0.5 * r)
    w0 = 6.0 * i1 - 2.0 * wh
    return {"lag_w0": w0, "lag_wh": wh, "lag_w1": 6.0 * i0 - 4.0 * wh - w0, "lag_e1": math.exp(-r)}


def coefficients(params: QuadParams) -> tuple[float, float, float, float, float]:
    """The kernel's per-drone coefficients, derived from the physical parameters."""
    dF = params.thrust_range
    return (
        dF / params.mass,
        2.0 * params.thrust_min / params.mass,
        params.arm_length * dF / params.inertia,
        params.drag,
        params.gravity,
    )


class Simulator:
    """Batched physics, delay line, reward and termination flags of ``Quad2DTarget-v0``.

    Args:
        config: the environment configuration (physics, delay, task, reward).
        num_envs: number of drones stepped together.
        max_steps: the step limit of an episode (``config.max_episode_steps`` by default).

    After :meth:`step`, :attr:`obs` (float32, ``(n, 6)``: state relative to the
    target), :attr:`reward` and :attr:`flags` (bits :data:`ARRIVED`, :data:`FAILED`,
    :data:`HELD`, :data:`TERMINATED`, :data:`TRUNCATED`) hold the outcome for every
    drone; :attr:`steps` (control periods since reset), :attr:`arrival_step` (the
    step of first arrival, -1 before it) and :attr:`inside` (consecutive steps in
    the arrival region: the hold clock) are the episode's clocks, kept by the kernel.
    The kernel also unpacks the outcome per drone into :attr:`terminated`, :attr:`truncated`,
    :attr:`arrived`, :attr:`failed`, :attr:`held` (bool) and :attr:`t`, :attr:`arrival_time`
    (nan before the first arrival), :attr:`hold` (s, float64), and :attr:`done` (terminated
    or truncated), and counts the finished drones in :attr:`ndone`; the float rows are
    :attr:`outcome_float` (reward, t, arrival_time, hold), the bool rows :attr:`outcome_bool`
    (terminated, truncated, arrived, failed, held, done). All of these are buffers the next
    step overwrites: copy what you keep.
    """

    def __init__(self, config: Quad2DConfig, num_envs: int = 1, max_steps: int | None = None) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.config = config
        self.num_envs = n = int(num_envs)
        self._state = np.zeros((8, n))  # x z vx vz theta q motor1 motor2
        self._coef = np.zeros((_COEF_ROWS, n))
        self._ring = np.zeros((max(config.delay_steps, 1), 2, n))
        self._target = np.zeros((2, n))
        self.obs = np.zeros((n, 6), dtype=np.float32)
        self.flags = np.zeros(n, dtype=np.uint8)
        self.steps = np.zeros(n, dtype=np.int32)
        self.arrival_step = np.full(n, -1, dtype=np.int32)
        self.inside = np.zeros(n, dtype=np.int32)
        # The per-drone outcome, in two blocks whose rows are the named arrays, so a view that
        # returns fresh arrays copies each block once (see Episodes.step).
        self.outcome_float = np.zeros((4, n))
        self.reward, self.t, self.arrival_time, self.hold = self.outcome_float
        self.arrival_time[:] = np.nan
        self.outcome_bool = np.zeros((6, n), dtype=bool)
        self.terminated, self.truncated, self.arrived, self.failed, self.held, self.done = self.outcome_bool
        self.params: list[QuadParams] = [config.params] * n
        self._coef[:] = np.asarray(coefficients(config.params))[:, None]
        lo, hi = config.throttle_limits
        eps = config.power_weight
        task = {
            "n": n,
            "substeps": config.substeps,
            "delay_steps": config.delay_steps,
            "lag": float(config.motor_time_constant > 0),
            "dt": config.dt,
            **lag_weights(config),
            "umin": lo,
            "umax": hi,
            "w_time": 1.0 - eps,
            "w_power": eps,
            "fail_penalty": config.failure_penalty,
            "shaping": config.shaping,
            "shaping_speed": config.shaping_speed,
            "shaping_near": config.shaping_near,
            "shaping_discount": config.shaping_discount,
            **{f"bias_{name}": b for name, b in zip(STATE_NAMES, config.observation_bias)},
            "arrive_r2": config.arrival_radius**2,
            "arrive_v2": config.arrival_speed**2,
            "box_x": config.flight_box[0],
            "box_z": config.flight_box[1],
            "max_pitch": config.max_pitch,
            "max_steps": config.max_episode_steps if max_steps is None else max_steps,
            "hold_steps": config.hold_steps,
            "terminate_on_arrival": float(config.terminate_on_arrival),
        }
        self._kernel = _sim.Kernel(
            task,
            self._state,
            self._coef,
            self._ring,
            self._target,
            self.obs,
            self.reward,
            self.flags,
            self.steps,
            self.arrival_step,
            self.inside,
            self.terminated,
            self.truncated,
            self.arrived,
            self.failed,
            self.held,
            self.t,
            self.arrival_time,
            self.hold,
            self.done,
        )
        self._kernel.max_threads = default_threads()
        self._reset_throttle = float(config.reset_throttle)  # the config is frozen
        # The kernel's strict step entry points, bound once: the views call them every step.
        self.advance = self._kernel.advance
        """:meth:`step` for the batch views: a C-contiguous float32/float64 ``(n, 2)`` action (anything
        else raises ``TypeError``: the caller converts and retries); the number of finished drones."""
        self.step_env = self._kernel.step_env
        """:meth:`step` for the single environment (strict as :attr:`advance`): drone 0's (reward,
        terminated, truncated, arrived, failed, held, t, arrival_time or None, hold)."""
        # Views the single environment reads every step without indexing cost.
        self.state0 = self._state[:6, 0]
        self.target0 = self._target[:, 0]
        self.obs0 = self.obs[0]

    @property
    def ndone(self) -> int:
        """Drones terminated or truncated by the last :meth:`step`."""
        return self._kernel.ndone

    @property
    def max_threads(self) -> int:
        """Threads for a step of at least ``_sim.PAR_MIN`` drones, the caller included (0: every
        core the process may run on, while that measures faster; see :func:`default_threads`);
        smaller batches always run on the calling thread."""
        return self._kernel.max_threads

    @max_threads.setter
    def max_threads(self, value: int) -> None:
        self._kernel.max_threads = int(value)

    # -- state access ----------------------------------------------------
    @property
    def states(self) -> np.ndarray:
        """Absolute states, ``(n, 6)`` copy."""
        return self._state[:6].T.copy()

    def states_of(self, index) -> np.ndarray:
        """Absolute states of drones ``index``, ``(k, 6)`` copy."""
        return self._state[:6, index].T.copy()

    @property
    def targets(self) -> np.ndarray:
        """Target positions, ``(n, 2)`` copy."""
        return self._target.T.copy()

    @property
    def motor_throttles(self) -> np.ndarray:
        """Throttle reaching the rotors now (after delay and motor lag), ``(n, 2)`` copy."""
        return self._state[6:].T.copy()

    def pending_commands(self, index=slice(None)) -> np.ndarray:
        """Commands in the delay line of drones ``index``, in the order they will reach the rotors.

        Shape ``(k, delay_steps, 2)``: one command per physics step (``config.physics_dt``);
        the command issued at the next :meth:`step` acts after all of them. Empty
        (``delay_steps = 0``) without delay.
        """
        idx = np.atleast_1d(np.arange(self.num_envs)[index])
        d = self.config.delay_steps
        if d == 0:
            return np.zeros((len(idx), 0, 2))
        order = (self._kernel.head + np.arange(d)) % d
        return self._ring[order][:, :, idx].transpose(2, 0, 1).copy()

    def reset(self, index, states: np.ndarray, targets: np.ndarray, params: list[QuadParams] | None = None) -> None:
        """Place drones ``index`` (int, slice, mask or index array) at absolute ``states``.

        The delay line and the motors are filled with the config's reset
        throttle (hover by default); ``params`` optionally replaces the
        drones' physical parameters (domain randomisation).
        """
        if isinstance(index, np.ndarray) and index.ndim == 1 and index.dtype.kind in "iu":
            idx = index  # already drone numbers (Episodes' autoreset): skip the arange
        else:
            idx = np.atleast_1d(np.arange(self.num_envs)[index])
        states = np.asarray(states, dtype=float).reshape(len(idx), 6)
        targets = np.asarray(targets, dtype=float).reshape(len(idx), 2)
        if params is not None:
            if len(params) != len(idx):
                raise ValueError(f"got {len(params)} QuadParams for {len(idx)} drones")
            # The config refuses its own drag (and its randomisation) when RK4 cannot damp it; the same
            # rule for parameters given here, before anything changes.
            stiff = [p.drag for p in params if p.drag >= self.config.max_drag]
            if stiff:
                raise ValueError(
                    f"QuadParams.drag={max(stiff)!r} 1/s is too stiff for RK4 at physics_dt={self.config.physics_dt!r} s:"
                    f" drag must be < {self.config.max_drag:.6g} 1/s (drag * physics_dt < {RK4_STABILITY:.4f})"
                )
        idx = np.ascontiguousarray(idx, dtype=np.int64)
        # States, targets, motors and delay line written, clocks, flags and outcome cleared and obs
        # recomputed, in one call; non-finite states or targets change nothing (ValueError).
        self._kernel.place(idx, np.ascontiguousarray(states), np.ascontiguousarray(targets), self._reset_throttle)
        if params is not None:
            for i, p in zip(idx, params):
                self.params[i] = p
                self._coef[:, i] = coefficients(p)

    def place(self, index: np.ndarray, states: np.ndarray, targets: np.ndarray) -> None:
        """:meth:`reset` without parameters, for arrays already the kernel's: ``index`` int64 drone
        numbers, ``states`` ``(k, 6)`` and ``targets`` ``(k, 2)`` C-contiguous float64 (a view's autoreset).
        Non-finite states or targets change nothing (``ValueError``)."""
        self._kernel.place(index, states, targets, self._reset_throttle)

    def set_targets(self, index, targets) -> None:
        """Move the targets of drones ``index`` (int, slice, mask or index array) to ``targets`` in mid-flight.

        ``targets`` is ``(k, 2)`` (x, z), one row per drone of ``index``, or one ``(2,)`` row for
        all of them. State, delay line, parameters and step counter stay; the arrival and hold
        clocks (:attr:`arrival_step`, :attr:`inside`) restart, so that they belong to the new
        target; every observation is recomputed relative to its drone's target. What a course
        does when its drone passes a gate. Refused with ``ValueError`` (nothing changed) for a
        repeated drone, a wrong shape or a non-finite target; a drone out of range raises
        ``IndexError``.
        """
        idx = np.atleast_1d(np.arange(self.num_envs)[index])
        if len(np.unique(idx)) != len(idx):
            raise ValueError(f"set_targets: index names a drone more than once: {idx.tolist()}")
        rows = np.asarray(targets, dtype=float)
        if rows.shape == (2,):
            rows = np.broadcast_to(rows, (len(idx), 2))
        if rows.shape != (len(idx), 2):
            raise ValueError(
                f"set_targets: targets must have shape ({len(idx)}, 2) (x, z per drone) or (2,), got {rows.shape}"
            )
        if not np.isfinite(rows).all():
            bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))
            raise ValueError(
                f"set_targets: targets must be finite, got {rows[bad].tolist()} for drones {idx[bad].tolist()}"
            )
        self._target[:, idx] = rows.T
        self.inside[idx] = 0
        self.arrival_step[idx] = -1
        self._kernel.observe()

    def step(self, action) -> tuple[float, int]:
        """Advance every drone by one control period ``dt``.

        ``action`` has shape ``(n, 2)`` (or ``(2,)`` when n = 1). Non-finite
        values raise ``ValueError`` and leave the state untouched; finite
        values are clipped to ``config.throttle_limits``.
        Returns the reward and flags of drone 0 (what the single env needs).
        """
        try:
            return self._kernel.step(action)
        except TypeError:
            arr = np.ascontiguousarray(action, dtype=np.float64)
            if arr.size != 2 * self.num_envs:
                raise ValueError(f"action must have shape ({self.num_envs}, 2), got {np.shape(action)}") from None
            return self._kernel.step(arr)


def carry_forward(config: Quad2DConfig, states: np.ndarray, commands: np.ndarray) -> np.ndarray:
    """States after flying ``commands`` from ``states`` with the nominal physics of ``config``.

    ``states`` ``(k, 6)``, ``commands`` ``(k, m, 2)``: one throttle pair per physics step
    (``config.physics_dt``), applied as given (no delay, no motor lag: the commands are
    what reaches the rotors, e.g. :meth:`Simulator.pending_commands`). Runs the
    simulator's own kernel, one physics step per call. Returns ``(k, 6)``.
    """
    states = np.atleast_2d(np.asarray(states, dtype=float))
    commands = np.asarray(commands, dtype=float)
    if commands.ndim != 3 or commands.shape[0] != len(states) or commands.shape[2] != 2:
        raise ValueError(
            f"commands must have shape ({len(states)}, m, 2) for {len(states)} states, got {commands.shape}"
        )
    if config.motor_time_constant > 0:
        raise ValueError(
            "carry_forward models no motor lag: the motor state is not part of the 6 states; "
            f"got motor_time_constant={config.motor_time_constant!r}"
        )
    if len(states) == 0 or commands.shape[1] == 0:
        return states.copy()
    step_config = dataclasses.replace(
        config, dt=config.physics_dt, substeps=1, delay=0.0, param_noise={}, observation_bias=(0.0,) * 6
    )
    sim = Simulator(step_config, len(states))
    sim.reset(slice(None), states, np.zeros((len(states), 2)))
    for j in range(commands.shape[1]):
        sim.step(np.ascontiguousarray(commands[:, j]))
    return sim.states
