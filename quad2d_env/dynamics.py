"""The paper's equations of motion, as pure NumPy and as a CasADi function.

State ``x = [x, z, v_x, v_z, theta, q]``, control ``u = [u1, u2]`` in [0, 1]:

    v_x' = -(u_sum dF/m + 2 F_min/m) sin(theta) - beta v_x
    v_z' =  (u_sum dF/m + 2 F_min/m) cos(theta) - g - beta v_z
    q'   =  L dF / I_xx (u2 - u1)

Both versions read :class:`~quad2d_env.config.QuadParams`; the native
simulator (``_sim.c``) implements the same right-hand side and the tests
check that all three agree.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .config import QuadParams

__all__ = ["STATE_NAMES", "CONTROL_NAMES", "dynamics", "casadi_dynamics", "hover_state"]

STATE_NAMES = ("x", "z", "vx", "vz", "theta", "q")
CONTROL_NAMES = ("u1", "u2")


def _rhs(vx, vz, theta, q, u1, u2, params: QuadParams, sin, cos) -> tuple:
    """The right-hand side, written once for any array-like backend (NumPy, CasADi)."""
    dF = params.thrust_range
    thrust = (u1 + u2) * (dF / params.mass) + 2.0 * params.thrust_min / params.mass
    return (
        vx,
        vz,
        -thrust * sin(theta) - params.drag * vx,
        thrust * cos(theta) - params.gravity - params.drag * vz,
        q,
        params.arm_length * dF / params.inertia * (u2 - u1),
    )


def dynamics(state: np.ndarray, control: np.ndarray, params: QuadParams = QuadParams()) -> np.ndarray:
    """dx/dt for states ``(..., 6)`` and controls ``(..., 2)`` (broadcasting)."""
    state = np.asarray(state, dtype=float)
    control = np.asarray(control, dtype=float)
    shape = np.broadcast_shapes(state.shape[:-1], control.shape[:-1]) + (6,)
    terms = _rhs(
        state[..., 2],
        state[..., 3],
        state[..., 4],
        state[..., 5],
        control[..., 0],
        control[..., 1],
        params,
        np.sin,
        np.cos,
    )
    out = np.empty(shape)
    for k, term in enumerate(terms):
        out[..., k] = term
    return out


def casadi_dynamics(params: QuadParams = QuadParams(), name: str = "quad2d_f") -> ca.Function:
    """The same right-hand side as a CasADi ``Function f(x[6], u[2]) -> xdot[6]``.

    Symbolic, so it can be differentiated and embedded in any transcription
    (the expert's Hermite-Simpson collocation, an MPC, ...).
    """
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    xdot = ca.vertcat(*_rhs(x[2], x[3], x[4], x[5], u[0], u[1], params, ca.sin, ca.cos))
    return ca.Function(name, [x, u], [xdot], ["x", "u"], ["xdot"])


def hover_state(x: float = 0.0, z: float = 0.0) -> np.ndarray:
    """The equilibrium at position (x, z): at rest, level."""
    return np.array([x, z, 0.0, 0.0, 0.0, 0.0])
