"""A cascaded PD controller: position -> (thrust, pitch) -> attitude -> throttles.

Not from the paper: a transparent reference that flies ``Quad2DTarget-v0`` with
no data or solver, used by the demo and as a sanity baseline. It inverts the
same model the simulator integrates (read from :class:`QuadParams`), so its
only errors come from saturation and the gains.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quad2d_env.config import QuadParams

__all__ = ["CascadedPD"]


@dataclass(frozen=True)
class CascadedPD:
    """``u = CascadedPD()(obs)`` for one observation ``(6,)`` or a batch ``(n, 6)``.

    Args:
        params: the model inverted for feed-forward (gravity, drag, thrust map).
        kp, kd: position loop gains, 1/s^2 and 1/s.
        k_theta, k_q: attitude loop gains, 1/s^2 and 1/s.
        max_tilt: largest commanded pitch, rad.
    """

    params: QuadParams = QuadParams()
    kp: float = 1.2
    kd: float = 1.8
    k_theta: float = 120.0
    k_q: float = 22.0
    max_tilt: float = np.pi / 3

    name = "cascaded-pd"

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        p = self.params
        obs = np.asarray(obs, dtype=float)
        ex, ez, vx, vz, theta, q = np.moveaxis(obs, -1, 0)
        # Desired specific force: PD on position plus gravity and drag compensation.
        fx = -self.kp * ex - self.kd * vx + p.drag * vx
        fz = -self.kp * ez - self.kd * vz + p.drag * vz + p.gravity
        theta_des = np.clip(np.arctan2(-fx, np.maximum(fz, 1e-3)), -self.max_tilt, self.max_tilt)
        thrust = np.hypot(fx, fz)  # per unit mass
        u_sum = (thrust - 2.0 * p.thrust_min / p.mass) * p.mass / p.thrust_range
        qdot_des = self.k_theta * (theta_des - theta) - self.k_q * q
        u_diff = qdot_des * p.inertia / (p.arm_length * p.thrust_range)  # u2 - u1
        u_sum = np.clip(u_sum, 0.0, 2.0)
        # Attitude first: keep the differential, let the collective saturate.
        u_diff = np.clip(u_diff, -1.0, 1.0)
        u_sum = np.clip(u_sum, np.abs(u_diff), 2.0 - np.abs(u_diff))
        u = np.stack([(u_sum - u_diff) / 2.0, (u_sum + u_diff) / 2.0], axis=-1)
        return np.clip(u, 0.0, 1.0).astype(np.float32)
