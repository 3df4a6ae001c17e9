"""Delay stability margin of a policy at hover, from the linearised closed loop (paper, section III.A).

With the actuation delayed by tau, the loop linearised at the closed-loop
equilibrium is ``x' = A x + B K x(t - tau)`` (A, B from the CasADi model, K the
policy's Jacobian). It loses stability at the smallest tau for which a
characteristic root reaches the imaginary axis, s = j w:
``det(I - e^{-j w tau} G(j w)) = 0`` with ``G = K (j w I - A)^{-1} B``, i.e.
when an eigenvalue of G(j w) has modulus 1 and ``w tau`` equals its phase.

K and the equilibrium come from central differences (step 1e-6), so the
policy must be smooth to far below that step: a float32 network's rounding
(about 1e-7) would be amplified to a few per cent of K, and differ with the
machine's float32 kernels. A policy with a ``float64()`` method (SB3's, see
:class:`policies.base.SB3Policy`) is therefore linearised through its float64
copy; the NumPy networks already compute in float64.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from quad2d_env.config import QuadParams
from quad2d_env.dynamics import casadi_dynamics, dynamics

__all__ = ["delay_margin_linear", "hover_equilibrium", "policy_delay_margin"]


def _sorted_moduli(A, B, K, w):
    G = K @ np.linalg.solve(1j * w * np.eye(len(A)) - A, B)
    lam = np.linalg.eigvals(G)
    return lam[np.argsort(-np.abs(lam))]


def delay_margin_linear(
    A: np.ndarray, B: np.ndarray, K: np.ndarray, w_range: tuple[float, float] = (1e-3, 1e4), points: int = 4000
) -> float:
    """Smallest delay that destabilises ``x' = A x + B K x(t - tau)``; inf if none.

    Raises ``ValueError`` if the loop is unstable already without delay.
    """
    A, B, K = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, K))
    poles = np.linalg.eigvals(A + B @ K)
    if np.max(poles.real) >= 0:
        raise ValueError(f"the closed loop is unstable without delay (poles {np.round(poles, 4)})")
    ws = np.geomspace(*w_range, points)
    moduli = np.array([np.abs(_sorted_moduli(A, B, K, w)) for w in ws]) - 1.0  # (points, m)
    best = np.inf
    for branch in range(moduli.shape[1]):
        g = moduli[:, branch]
        for k in np.flatnonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0):
            w = brentq(
                lambda v, branch=branch: np.abs(_sorted_moduli(A, B, K, v))[branch] - 1.0, ws[k], ws[k + 1], xtol=1e-12
            )
            phase = np.angle(_sorted_moduli(A, B, K, w)[branch])
            # e^{-j w tau} lambda = 1  <=>  w tau = arg(lambda) (mod 2 pi)
            best = min(best, np.mod(phase, 2 * np.pi) / w)
    return float(best)


def _jacobian(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(fn(x + e), dtype=float) - np.asarray(fn(x - e), dtype=float)) / (2 * h))
    return np.stack(cols, axis=1)


def hover_equilibrium(
    policy: Callable[[np.ndarray], np.ndarray], params: QuadParams = QuadParams(), iterations: int = 50
) -> np.ndarray:
    """The closed loop's rest point near the target (relative state), by Newton on f(x, pi(x)) = 0.

    A learned policy does not hover exactly at the origin; position offsets and
    a small pitch make up the difference. Velocities and pitch rate are zero.
    """

    def residual(v):  # v = (ex, ez, theta)
        x = np.array([v[0], v[1], 0.0, 0.0, v[2], 0.0])
        return dynamics(x, np.asarray(policy(x), dtype=float), params)[[2, 3, 5]]

    v = np.zeros(3)
    for _ in range(iterations):
        r = residual(v)
        if np.max(np.abs(r)) < 1e-10:
            break
        v = v - np.linalg.lstsq(_jacobian(residual, v), r, rcond=None)[0]
    return np.array([v[0], v[1], 0.0, 0.0, v[2], 0.0])


def policy_delay_margin(policy: Callable[[np.ndarray], np.ndarray], params: QuadParams = QuadParams()) -> float:
    """Delay margin (s) of ``policy`` at its hover equilibrium on the paper's model.

    Uses ``policy.float64()`` instead of ``policy`` where it exists and returns a policy.
    """
    exact = getattr(policy, "float64", None)
    policy = (exact() if callable(exact) else None) or policy
    x_eq = hover_equilibrium(policy, params)
    u_eq = np.asarray(policy(x_eq), dtype=float)
    f = casadi_dynamics(params)
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    jac = ca.Function("linearisation", [x, u], [ca.jacobian(f(x, u), x), ca.jacobian(f(x, u), u)])
    A, B = (np.asarray(M) for M in jac(x_eq, u_eq))
    K = _jacobian(lambda s: np.asarray(policy(s), dtype=float), x_eq)
    return delay_margin_linear(A, B, K)
