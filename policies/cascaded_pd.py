"""A cascaded PD controller: position -> (thrust, pitch) -> attitude -> throttles.

Not from the paper: a transparent reference that flies ``Quad2DTarget-v0`` with
no data or solver, used by the demo and as a sanity baseline. It inverts the
same model the simulator integrates (read from :class:`QuadParams`), so its
only errors come from saturation and the gains.
"""

from __future__ import annotations

import numpy as np

from quad2d_env.config import QuadParams

from .base import Policy, allocate_throttles

__all__ = ["CascadedPD", "force_to_attitude"]


def force_to_attitude(fx: np.ndarray, fz: np.ndarray, max_tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """Collective specific thrust and pitch that produce the specific force (fx, fz).

    From the model, ``-T sin(theta) = fx`` and ``T cos(theta) = fz``; the pitch is
    limited to ``max_tilt`` and upward thrust is kept positive.
    """
    theta = np.clip(np.arctan2(-fx, np.maximum(fz, 1e-3)), -max_tilt, max_tilt)
    return np.hypot(fx, fz), theta


class CascadedPD(Policy):
    """``u = CascadedPD()(obs)`` for one observation ``(6,)`` or a batch ``(n, 6)``.

    Args:
        params: the model inverted for feed-forward (gravity, drag, thrust map).
        kp, kd: position loop gains, 1/s^2 and 1/s.
        k_theta, k_q: attitude loop gains, 1/s^2 and 1/s.
        max_tilt: largest commanded pitch, rad.
    """

    name = "cascaded-pd"

    def __init__(
        self,
        params: QuadParams = QuadParams(),
        kp: float = 1.2,
        kd: float = 1.8,
        k_theta: float = 120.0,
        k_q: float = 22.0,
        max_tilt: float = np.pi / 3,
    ) -> None:
        self.params, self.kp, self.kd = params, kp, kd
        self.k_theta, self.k_q, self.max_tilt = k_theta, k_q, max_tilt

    def act(self, obs: np.ndarray) -> np.ndarray:
        p = self.params
        ex, ez, vx, vz, theta, q = np.moveaxis(np.asarray(obs, dtype=float), -1, 0)
        # Desired specific force: PD on position plus drag and gravity compensation.
        fx = -self.kp * ex - self.kd * vx + p.drag * vx
        fz = -self.kp * ez - self.kd * vz + p.drag * vz + p.gravity
        thrust, theta_des = force_to_attitude(fx, fz, self.max_tilt)
        qdot = self.k_theta * (theta_des - theta) - self.k_q * q
        return allocate_throttles(thrust, qdot, p)
