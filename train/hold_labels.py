"""Hold-phase labels: near the target, the G&CNet learns a delay-robust hover regulator.

The optimal controls of the time/power problem are nearly bang-bang up to the
final node, so a network that imitates them exactly has a high gain at hover and
a small delay margin: flown past its arrival with a real actuation delay, it
cannot stay at the target. This module replaces the labels of the pairs close to
hover by a blend of the expert's control and a linear-quadratic regulator
designed on the paper's model for a large delay margin:

    u_label(x) = w(x) u_LQR(x) + (1 - w(x)) u_expert(x)

``w`` is 1 inside an inner box around hover (the regulator alone), 0 outside
the outer box (the expert alone) and a smoothstep in between, over the
normalised radius ``rho = |x / scales|``. :func:`hold_pairs` adds states drawn
uniformly inside the inner box, labelled by the regulator, so that the network
sees the whole hold region and not only the expert's final approach.

The pairs far from the target, where the manoeuvre happens, keep the expert's
labels; what the network does near hover is what it then does in flight for
the whole hold window.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import casadi as ca
import numpy as np
import pandas as pd
import scipy.linalg

from quad2d_env.config import QuadParams
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES, casadi_dynamics

__all__ = ["HoldLabels", "HoverRegulator", "hold_weight", "relabel", "hold_pairs", "linearise_hover"]


@dataclass(frozen=True)
class HoldLabels:
    """How the hold-phase labels are made (recorded in the model's metadata)."""

    q: tuple[float, ...] = (1.0, 1.0, 0.3, 0.3, 0.01, 0.01)
    """LQR state weights for x z vx vz theta q (relative to the target)."""
    r: float = 3.0
    """LQR control weight (each throttle); larger: lower gains, larger delay margin."""
    scales: tuple[float, ...] = (0.1, 0.1, 0.1, 0.1, 0.1, 0.5)
    """Per-state scale of the normalised radius rho (the arrival region is rho <= ~1 in x z vx vz)."""
    inner: float = 1.0
    """rho up to which the regulator alone gives the label."""
    outer: float = 3.0
    """rho from which the expert alone gives the label."""
    synthetic: int = 0
    """States drawn uniformly in the inner box (labelled by the regulator) added to the training split."""

    def __post_init__(self) -> None:
        if len(self.q) != 6 or min(self.q) <= 0 or not np.all(np.isfinite(self.q)):
            raise ValueError(f"HoldLabels.q must be 6 positive weights, got {self.q!r}")
        if not (np.isfinite(self.r) and self.r > 0):
            raise ValueError(f"HoldLabels.r must be positive, got {self.r!r}")
        if len(self.scales) != 6 or min(self.scales) <= 0:
            raise ValueError(f"HoldLabels.scales must be 6 positive scales, got {self.scales!r}")
        if not 0 < self.inner < self.outer:
            raise ValueError(f"HoldLabels needs 0 < inner < outer, got {self.inner!r}, {self.outer!r}")
        if self.synthetic < 0:
            raise ValueError(f"HoldLabels.synthetic must be >= 0, got {self.synthetic!r}")

    def as_dict(self) -> dict:
        return asdict(self)


def linearise_hover(params: QuadParams) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the paper's model at hover (the CasADi model, as the stability analysis uses)."""
    f = casadi_dynamics(params)
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    jac = ca.Function("hover_linearisation", [x, u], [ca.jacobian(f(x, u), x), ca.jacobian(f(x, u), u)])
    A, B = jac(np.zeros(6), np.full(2, params.hover_throttle))
    return np.asarray(A), np.asarray(B)


class HoverRegulator:
    """``u = clip(u_hover + K x, 0, 1)``, K the LQR gain of :class:`HoldLabels` on the linearised model."""

    def __init__(self, labels: HoldLabels = HoldLabels(), params: QuadParams = QuadParams()) -> None:
        A, B = linearise_hover(params)
        Q, R = np.diag(labels.q), labels.r * np.eye(2)
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
        self.A, self.B = A, B
        self.K = -np.linalg.solve(R, B.T @ P)
        self.u_hover = params.hover_throttle

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return np.clip(self.u_hover + x @ self.K.T, 0.0, 1.0)


def hold_weight(x: np.ndarray, labels: HoldLabels) -> np.ndarray:
    """The regulator's share of each label: 1 for rho <= inner, 0 for rho >= outer, smoothstep between."""
    rho = np.linalg.norm(np.asarray(x, dtype=float) / np.asarray(labels.scales), axis=-1)
    s = np.clip((labels.outer - rho) / (labels.outer - labels.inner), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def relabel(frame: pd.DataFrame, labels: HoldLabels, regulator: HoverRegulator) -> pd.DataFrame:
    """``frame`` with the controls of the pairs near hover blended into the regulator's."""
    x = frame[list(STATE_NAMES)].to_numpy(np.float64)
    w = hold_weight(x, labels)
    near = w > 0
    out = frame.copy()
    if near.any():
        u = frame.loc[near, list(CONTROL_NAMES)].to_numpy(np.float64)
        blended = w[near, None] * regulator(x[near]) + (1.0 - w[near, None]) * u
        out.loc[near, list(CONTROL_NAMES)] = blended.astype(out[CONTROL_NAMES[0]].dtype)
    return out


def hold_pairs(labels: HoldLabels, regulator: HoverRegulator, seed: int) -> pd.DataFrame:
    """``labels.synthetic`` states drawn uniformly in the inner ball (rho <= inner), labelled by the regulator."""
    rng = np.random.default_rng(seed)
    half = labels.inner * np.asarray(labels.scales)
    kept: list[np.ndarray] = []
    count = 0
    while count < labels.synthetic:  # rejection from the enclosing box: the 6-ball fills 8 % of it
        x = rng.uniform(-half, half, size=(16 * labels.synthetic + 64, 6))
        x = x[np.linalg.norm(x / np.asarray(labels.scales), axis=1) <= labels.inner]
        kept.append(x)
        count += len(x)
    x = np.concatenate(kept)[: labels.synthetic]
    u = regulator(x).astype(np.float32)
    frame = pd.DataFrame(x, columns=list(STATE_NAMES))
    for j, name in enumerate(CONTROL_NAMES):
        frame[name] = u[:, j]
    return frame
