"""DiffG&C: minimum-snap trajectories, differential flatness and feedback (paper, section III.B).

The baseline the G&CNet is measured against. From the state at the start of
an episode it plans polynomials x(t), z(t) to rest at the target, shortens the
arrival time by bisection until the rotor thrusts recovered by differential
flatness (with drag) would leave [thrust_min, thrust_max] anywhere along the
trajectory, and then flies it: feed-forward throttles from the flat outputs
plus PID feedback on position and velocity and a PD attitude loop.

Minimum snap: with position, velocity, acceleration and jerk fixed at both
ends of a single segment, the minimiser of ``int (d^4 p / dt^4)^2 dt`` over all
smooth curves satisfies ``d^8 p / dt^8 = 0`` (Euler-Lagrange), so it is the
unique degree-7 polynomial meeting the 8 boundary conditions, which is what
:func:`plan_min_snap` computes in closed form (``tests`` check it against the
QP over a higher-degree polynomial).

Flatness (planar model, ``f = (fx, fz)`` the specific force the rotors must give):
``fx = x'' + beta x'``, ``fz = z'' + beta z' + g``, collective ``T = |f|``,
``theta = atan2(-fx, fz)``, and ``theta''`` from the derivatives of ``f``
up to second order (i.e. the snap); ``T`` and ``theta''`` map to the two throttles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from math import factorial

import numpy as np
import numpy.typing as npt

from quad2d_env.config import Quad2DConfig

from .base import Policy, allocate_throttles
from .cascaded_pd import force_to_attitude

__all__ = ["MinSnapPlan", "plan_min_snap", "flat_controls", "fastest_feasible", "DiffGC"]

DEGREE = 7
_POWERS = np.arange(DEGREE + 1)


def poly_basis(s: npt.ArrayLike, order: int) -> np.ndarray:
    """d^order/ds^order of [1, s, ..., s^7] at s, shape (..., 8)."""
    x = np.asarray(s, dtype=float)[..., None]
    k = _POWERS
    coef = np.array([factorial(j) / factorial(j - order) if j >= order else 0.0 for j in k])
    exponent = np.maximum(k - order, 0)
    return coef * x**exponent


def snap_gram() -> np.ndarray:
    """Q with c^T Q c = int_0^1 (d^4 p / ds^4)^2 ds for p(s) = sum c_k s^k."""
    Q = np.zeros((DEGREE + 1, DEGREE + 1))
    for i in range(4, DEGREE + 1):
        for j in range(4, DEGREE + 1):
            ci = factorial(i) / factorial(i - 4)
            cj = factorial(j) / factorial(j - 4)
            Q[i, j] = ci * cj / (i + j - 7)
    return Q


def _min_snap_operator(start_orders: int) -> np.ndarray:
    """Linear map from boundary values to the minimum-snap coefficients (normalised time).

    Constraints: derivatives 0..start_orders-1 at s = 0 and 0..3 at s = 1; the
    solution of the KKT system of min c^T Q c s.t. A c = b, as a matrix acting on b.
    With all four orders fixed at the start this is the interpolating degree-7 polynomial.
    """
    A = np.vstack([poly_basis(0.0, d) for d in range(start_orders)] + [poly_basis(1.0, d) for d in range(4)])
    m = len(A)
    kkt = np.block([[2.0 * snap_gram(), A.T], [A, np.zeros((m, m))]])
    return np.linalg.inv(kkt)[: DEGREE + 1, DEGREE + 1 :]


# start="state": position, velocity, acceleration, jerk fixed at the start; start="free":
# only position and velocity (acceleration and jerk left to the optimiser).
_OPERATORS = {"state": _min_snap_operator(4), "free": _min_snap_operator(2)}


@dataclass(frozen=True)
class MinSnapPlan:
    """Polynomials x(t), z(t) relative to the target, t in [0, tf].

    ``coef[axis]`` are the coefficients in normalised time ``s = t / tf``.
    """

    coef: np.ndarray  # (2, 8)
    tf: float
    feasible: bool
    iterations: int

    def derivatives(self, t: np.ndarray, order: int) -> np.ndarray:
        """d^order/dt^order of (x, z) at times t (clamped to [0, tf]), shape (len(t), 2)."""
        s = np.clip(np.asarray(t, dtype=float) / self.tf, 0.0, 1.0)
        return (poly_basis(s, order) @ self.coef.T) / self.tf**order

    def position(self, t: np.ndarray) -> np.ndarray:
        return self.derivatives(t, 0)


def _coefficients(start: np.ndarray, tf: float) -> np.ndarray:
    """Minimum-snap coefficients (normalised time) from start derivatives (k, 2) to rest at the origin."""
    k = len(start)
    b = np.vstack([start * tf ** np.arange(k)[:, None], np.zeros((4, 2))])
    return (_OPERATORS["state" if k == 4 else "free"] @ b).T


def initial_derivatives(obs: np.ndarray, config: Quad2DConfig) -> np.ndarray:
    """Position, velocity, acceleration and jerk at the start, rows of (x, z).

    Acceleration and jerk follow from the model with the collective thrust that
    balances gravity at the current pitch and rate (the planner does not know
    the throttle in force; a drone at rest gets zero acceleration and jerk).
    """
    p = config.params
    ex, ez, vx, vz, theta, q = np.asarray(obs, dtype=float)
    thrust = p.gravity
    ax = -thrust * np.sin(theta) - p.drag * vx
    az = thrust * np.cos(theta) - p.gravity - p.drag * vz
    jx = -thrust * np.cos(theta) * q - p.drag * ax
    jz = -thrust * np.sin(theta) * q - p.drag * az
    return np.array([[ex, ez], [vx, vz], [ax, az], [jx, jz]])


def flatness(
    d1: np.ndarray, d2: np.ndarray, d3: np.ndarray, d4: np.ndarray, config: Quad2DConfig
) -> dict[str, np.ndarray]:
    """Thrust, pitch, pitch rate and acceleration, throttles from the flat outputs' derivatives (..., 2)."""
    p = config.params
    f = d2 + p.drag * d1 + np.array([0.0, p.gravity])
    df = d3 + p.drag * d2
    ddf = d4 + p.drag * d3
    fx, fz = f[..., 0], f[..., 1]
    D = fx**2 + fz**2
    N = fx * df[..., 1] - fz * df[..., 0]  # D * theta'
    dN = fx * ddf[..., 1] - fz * ddf[..., 0]
    dD = 2.0 * (fx * df[..., 0] + fz * df[..., 1])
    thrust = np.sqrt(D)
    q = N / D
    qdot = (dN * D - N * dD) / D**2
    dF = p.thrust_range
    u_sum = (thrust - 2.0 * p.thrust_min / p.mass) * p.mass / dF
    u_diff = qdot * p.inertia / (p.arm_length * dF)
    u = np.stack([(u_sum - u_diff) / 2.0, (u_sum + u_diff) / 2.0], axis=-1)
    return {"thrust": thrust, "theta": np.arctan2(-fx, fz), "q": q, "qdot": qdot, "u": u, "f": f}


def flat_controls(plan: MinSnapPlan, t: np.ndarray, config: Quad2DConfig) -> dict[str, np.ndarray]:
    """Differential flatness along the plan: thrust, pitch and its rates, and the throttles.

    Returns arrays over ``t``: ``thrust`` (collective, m/s^2), ``theta``, ``q``,
    ``qdot``, ``u`` (unclipped throttles, (len(t), 2)) and ``f`` (specific force).
    """
    d1, d2, d3, d4 = (plan.derivatives(t, k) for k in (1, 2, 3, 4))
    return flatness(d1, d2, d3, d4, config)


def _violation(start: np.ndarray, tf: float, config: Quad2DConfig, samples: int) -> float:
    """Largest excursion of the flatness throttles outside the limits along the plan (0: feasible)."""
    plan = MinSnapPlan(_coefficients(start, tf), tf, True, 0)
    u = flat_controls(plan, np.linspace(0.0, tf, samples), config)["u"]
    lo, hi = config.throttle_limits
    return float(max(0.0, lo - u.min(), u.max() - hi))


def plan_min_snap(
    obs: np.ndarray,
    config: Quad2DConfig = Quad2DConfig(),
    samples: int = 400,
    tol: float = 1e-3,
    t_max: float = 120.0,
    start: str = "auto",
) -> MinSnapPlan:
    """The minimum-time minimum-snap plan from relative state ``obs`` to rest at the target.

    Bisection on tf between an infeasible and a feasible time until they are
    ``tol`` apart; feasibility means both per-side thrusts recovered by
    flatness stay in [thrust_min, thrust_max] (throttles within
    ``config.throttle_limits``) at ``samples`` points spread over [0, tf].
    The bracket comes from a geometric grid of tf (factor 1.25).

    ``start`` sets the boundary conditions at t = 0: ``"state"`` fixes position,
    velocity, and the acceleration and jerk the model gives at hover thrust
    (exact for a drone at rest); ``"free"`` fixes position and velocity only;
    ``"auto"`` plans both and keeps the faster feasible one.
    """
    if start == "auto":
        plans = [plan_min_snap(obs, config, samples, tol, t_max, mode) for mode in _OPERATORS]
        return min(plans, key=lambda p: (not p.feasible, p.tf))
    if start not in _OPERATORS:
        raise ValueError(f"start must be 'auto', 'state' or 'free', got {start!r}")
    derivs = initial_derivatives(obs, config)
    if not np.all(np.isfinite(derivs)):
        raise ValueError(f"DiffG&C needs a finite state, got {obs!r}")
    fixed = derivs if start == "state" else derivs[:2]
    tf, feasible, iterations = fastest_feasible(lambda tf: _violation(fixed, tf, config, samples), 0.5, t_max, tol)
    return MinSnapPlan(_coefficients(fixed, tf), tf, feasible, iterations)


def fastest_feasible(
    violation: Callable[[float], float], first: float, last: float, tol: float
) -> tuple[float, bool, int]:
    """The smallest time (or time scale) ``T`` with ``violation(T) == 0``, by bracket and bisection.

    The bracket comes from the geometric grid ``first * 1.25**k`` up to ``last``: the
    first feasible grid point and the one before it (0 below the first); bisection
    then halves it until it is ``tol`` wide and returns its feasible end. Returns
    ``(T, feasible, evaluations)``; where no grid point is feasible, the
    least-violating grid point and ``feasible=False``. It assumes feasibility is
    monotone in ``T`` (slower is easier); where it is not, the answer is still feasible.
    """
    # Bracket: grow T until feasible. Some starts (falling fast, say) have no feasible
    # polynomial at any T; then the least-violating T is flown and the plan marked infeasible.
    grid = [first * 1.25**k for k in range(int(np.log(last / first) / np.log(1.25)) + 1)]
    violations = []
    for k in range(len(grid)):  # k is the bracket's index after the loop
        violations.append(violation(grid[k]))
        if violations[-1] == 0.0:
            break
    else:
        return grid[int(np.argmin(violations))], False, len(grid)
    hi, lo = grid[k], grid[k - 1] if k > 0 else 0.0
    iterations = k + 1
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if violation(mid) == 0.0:
            hi = mid
        else:
            lo = mid
        iterations += 1
    return hi, True, iterations


class DiffGC(Policy):
    """DiffG&C as a policy: plans at the first step of each episode, then tracks the plan.

    Works on one observation or a batch (one plan per row). Args:
        config: the environment config (physics, ``dt``, throttle limits).
        kp, kd, ki: position PID gains on the specific-force command.
        k_theta, k_q: attitude loop gains.
        max_tilt: pitch command limit of the feedback, rad.
    """

    name = "DiffG&C"

    def __init__(
        self,
        config: Quad2DConfig = Quad2DConfig(),
        kp: float = 4.0,
        kd: float = 3.0,
        ki: float = 0.5,
        k_theta: float = 150.0,
        k_q: float = 25.0,
        max_tilt: float = 1.2,
    ) -> None:
        self.config = config
        self.kp, self.kd, self.ki = kp, kd, ki
        self.k_theta, self.k_q, self.max_tilt = k_theta, k_q, max_tilt
        self.plans: list[MinSnapPlan | None] = []
        self._t = np.zeros(0)
        self._integral = np.zeros((0, 2))

    def reset(self, index=None) -> None:
        if index is None:
            self.plans, self._t, self._integral = [], np.zeros(0), np.zeros((0, 2))
            return
        for i in np.arange(len(self.plans))[index].ravel():
            self.plans[i] = None
            self._t[i] = 0.0
            self._integral[i] = 0.0

    def _ensure(self, obs: np.ndarray) -> list[MinSnapPlan]:
        """Plan every row that has no plan; every row's plan."""
        n = len(obs)
        if len(self.plans) != n:
            self.plans, self._t, self._integral = [None] * n, np.zeros(n), np.zeros((n, 2))
        planned: list[MinSnapPlan] = []
        for i, plan in enumerate(self.plans):
            if plan is None:
                plan = self.plans[i] = plan_min_snap(obs[i], self.config)
            planned.append(plan)
        return planned

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=float)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        plans = self._ensure(batch)
        # Every row's reference at its own time since planning, all rows at once.
        coef = np.stack([plan.coef for plan in plans])  # (n, 2, 8)
        tf = np.array([plan.tf for plan in plans])
        s = np.clip(self._t / tf, 0.0, 1.0)
        d = [np.einsum("nk,nak->na", poly_basis(s, k), coef) / tf[:, None] ** k for k in range(5)]
        u = self._track(d, batch, self._t >= tf)
        self._t += self.config.dt
        return u[0] if single else u

    def _track(self, d: list[np.ndarray], state: np.ndarray, after: np.ndarray) -> np.ndarray:
        """Throttles that track reference derivatives ``d[0..4]`` (``(n, 2)`` each, in the frame of
        ``state[:, :2]``), hovering at ``d[0]`` where ``after`` (the plan is over); updates the integral."""
        ref = flatness(d[1], d[2], d[3], d[4], self.config)
        vel_ref = np.where(after[:, None], 0.0, d[1])
        f_ref = np.where(after[:, None], [0.0, self.config.params.gravity], ref["f"])
        q_ref = np.where(after, 0.0, ref["q"])
        qdot_ref = np.where(after, 0.0, ref["qdot"])
        pos_err = d[0] - state[:, :2]
        vel_err = vel_ref - state[:, 2:4]
        self._integral += pos_err * self.config.dt
        f = f_ref + self.kp * pos_err + self.kd * vel_err + self.ki * self._integral
        thrust, theta_des = force_to_attitude(f[:, 0], f[:, 1], self.max_tilt)
        qdot = qdot_ref + self.k_theta * (theta_des - state[:, 4]) + self.k_q * (q_ref - state[:, 5])
        return allocate_throttles(thrust, qdot, self.config.params)
