"""A generic Hermite-Simpson transcription of a free-final-time optimal-control problem.

The problem, for any CasADi dynamics ``f(x, u)`` (or ``f(x, u, p)``)::

    minimise    M(tf, x(tf), p) + integral_0^tf L(x, u, p) dt
    subject to  x' = f(x, u[, p]),  x(0) = x0,  x(tf) = xf,
                x_lb <= x <= x_ub,  u_lb <= u <= u_ub,  tf_lb <= tf <= tf_ub

is transcribed once on a uniform grid of ``K`` nodes ``t_k = tf * k / (K - 1)``;
``tf`` is itself a decision variable, so the grid stretches with it. The NLP
is built once; ``x0``, ``xf``, ``p`` and all bounds are solve-time data, so
re-solving for a new initial state never rebuilds anything.

Hermite-Simpson, compressed form: the states at the nodes are decision
variables, the midpoint state of segment ``k`` is the Hermite value
``x_mid = (x_k + x_{k+1}) / 2 + h / 8 (f_k - f_{k+1})`` and the defect is
Simpson's rule ``x_{k+1} - x_k - h / 6 (f_k + 4 f_mid + f_{k+1}) = 0``.
Between nodes the transcription defines the control as

* ``control="linear"`` (default): the straight line between node values,
  ``u_mid = (u_k + u_{k+1}) / 2``; it never leaves the bounds.
* ``control="quadratic"``: the parabola through ``u_k``, a free midpoint value
  ``u_mid`` and ``u_{k+1}``; its Bezier control point ``2 u_mid - (u_k + u_{k+1}) / 2``
  is kept within the control bounds, which keeps the whole parabola within them.

Either way the interpolant (:meth:`HSSolution.control_at`) is what the
transcription integrated, so re-integrating it reproduces the node states
(to the accuracy of Simpson's rule): this is what the expert verifies.

Example: plug in another model, a time-optimal double integrator ``x'' = u``::

    import casadi as ca
    from expert.transcription import OCP, HermiteSimpson

    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    f = ca.Function("f", [x, u], [ca.vertcat(x[1], u)])
    ocp = OCP(dynamics=f, u_bounds=([-1.0], [1.0]), tf_bounds=(0.1, 10.0),
              mayer=lambda tf, xf, p: tf)                  # minimise tf
    hs = HermiteSimpson(ocp, K=41)                         # built once
    sol = hs.solve(x0=[1.0, 0.0], xf=[0.0, 0.0])           # solved many times
    assert sol.success and abs(sol.tf - 2.0) < 1e-2        # bang-bang: tf = 2 sqrt(x0)
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

__all__ = ["OCP", "HermiteSimpson", "HSSolution", "Guess", "IPOPT_DEFAULTS", "segment_function"]

Expr = Any  # a CasADi SX expression
Bounds = tuple[Sequence[float], Sequence[float]]

IPOPT_DEFAULTS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "ipopt.tol": 1e-8,
    "ipopt.max_iter": 500,
    "ipopt.mu_strategy": "adaptive",
}
"""IPOPT options used unless overridden: quiet, exact Hessian, MUMPS, adaptive barrier."""


@dataclass(frozen=True)
class OCP:
    """A free-final-time optimal-control problem with fixed initial and final states.

    Args:
        dynamics: ``f(x, u) -> xdot`` or ``f(x, u, p) -> xdot`` (a ``casadi.Function``).
        lagrange: running cost ``L(x, u, p) -> scalar``, a Python callable applied
            to CasADi symbols (None: no running cost).
        mayer: terminal cost ``M(tf, xf, p) -> scalar`` (None: none).
        x_bounds, u_bounds: default ``(lower, upper)`` box bounds (``+-inf`` allowed).
        tf_bounds: default ``(tf_min, tf_max)`` with ``0 < tf_min <= tf_max``.
        n_params: size of the parameter vector ``p``.
    """

    dynamics: ca.Function
    lagrange: Callable[[Expr, Expr, Expr], Expr] | None = None
    mayer: Callable[[Expr, Expr, Expr], Expr] | None = None
    x_bounds: Bounds | None = None
    u_bounds: Bounds | None = None
    tf_bounds: tuple[float, float] = (1e-2, 100.0)
    n_params: int = 0

    @property
    def nx(self) -> int:
        return int(self.dynamics.size1_in(0))

    @property
    def nu(self) -> int:
        return int(self.dynamics.size1_in(1))


@dataclass
class Guess:
    """An initial guess: node values ``x (K, nx)``, ``u (K, nu)``, ``tf``.

    ``u_mid (K-1, nu)`` is used by the quadratic interpolation only; ``lam_g``
    and ``lam_x`` (multipliers of a previous solve) warm-start the dual variables.
    """

    tf: float
    x: np.ndarray
    u: np.ndarray
    u_mid: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    lam_x: np.ndarray | None = None


@dataclass(frozen=True)
class HSSolution:
    """The solution of one transcribed problem, at the nodes and the segment midpoints."""

    t: np.ndarray
    """Node times ``(K,)``, s."""
    x: np.ndarray
    """States at the nodes ``(K, nx)``."""
    u: np.ndarray
    """Controls at the nodes ``(K, nu)``."""
    x_mid: np.ndarray
    """States at the segment midpoints ``(K - 1, nx)`` (the Hermite values)."""
    u_mid: np.ndarray
    """Controls at the segment midpoints ``(K - 1, nu)``."""
    tf: float
    cost: float
    success: bool
    """The solver reported success and every value is finite."""
    status: str
    """The solver's return status, e.g. ``Solve_Succeeded``."""
    iterations: int
    solve_time: float
    """Wall-clock seconds inside the solver call."""
    max_defect: float
    """Largest absolute collocation defect at the solution."""
    control: str = "linear"
    """How the control is interpolated between nodes: ``linear`` or ``quadratic``."""
    lam_g: np.ndarray | None = field(default=None, repr=False)
    lam_x: np.ndarray | None = field(default=None, repr=False)

    @property
    def K(self) -> int:
        return len(self.t)

    def control_at(self, t: np.ndarray | float) -> np.ndarray:
        """The transcription's control at times ``t`` (clamped to [0, tf]), shape ``(len(t), nu)``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        h = self.tf / (self.K - 1)
        tau = np.clip(t, 0.0, self.tf) / h
        k = np.minimum(np.floor(tau).astype(int), self.K - 2)
        s = (tau - k)[:, None]
        u0, um, u1 = self.u[k], self.u_mid[k], self.u[k + 1]
        # Lagrange basis on s in {0, 1/2, 1}; with u_mid = (u0 + u1) / 2 it is the straight line.
        return (2 * (s - 0.5) * (s - 1)) * u0 + (-4 * s * (s - 1)) * um + (2 * s * (s - 0.5)) * u1

    def fine(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t, x, u)`` on the ``2K - 1`` points: nodes and midpoints interleaved."""
        K = self.K
        x = np.empty((2 * K - 1, self.x.shape[1]))
        x[0::2], x[1::2] = self.x, self.x_mid
        u = np.empty((2 * K - 1, self.u.shape[1]))
        u[0::2], u[1::2] = self.u, self.u_mid
        return np.linspace(0.0, self.tf, 2 * K - 1), x, u


def _bounds(spec: Bounds | None, n: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    if spec is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    if len(spec) != 2:
        raise ValueError(f"{name} must be a pair (lower, upper), got {spec!r}")
    lo, hi = (np.broadcast_to(np.asarray(b, dtype=float), (n,)).copy() for b in spec)
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
        raise ValueError(f"{name} must be (lower, upper) with lower <= upper, got {spec!r}")
    return lo, hi


def _vector(v: ArrayLike, n: int, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float).ravel()
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got shape {np.shape(v)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def segment_function(ocp: OCP, control: str = "linear") -> ca.Function:
    """One Hermite-Simpson segment of ``ocp`` as a CasADi function.

    Inputs ``(xa, xb, ua, ub, h, p[, um])`` (``um`` only for ``control="quadratic"``);
    outputs ``(defect, quadrature of L, x_mid, u_mid, middle Bezier point)``.
    :class:`HermiteSimpson` maps it over its grid; a multi-phase transcription
    (:mod:`expert.course_ocp`) maps it over several grids, one ``h`` per phase.
    """
    nx, nu, n_p = ocp.nx, ocp.nu, ocp.n_params
    quadratic = control == "quadratic"
    f = ocp.dynamics
    with_p = f.n_in() >= 3

    # One segment: Hermite midpoint, Simpson defect and Simpson quadrature of L.
    xa, xb = ca.SX.sym("xa", nx), ca.SX.sym("xb", nx)
    ua, ub, um_free = ca.SX.sym("ua", nu), ca.SX.sym("ub", nu), ca.SX.sym("um", nu)
    hs, ps = ca.SX.sym("h"), ca.SX.sym("p", n_p)
    um = um_free if quadratic else (ua + ub) / 2

    def rhs(x, u):
        return f(x, u, ps) if with_p else f(x, u)

    fa, fb = rhs(xa, ua), rhs(xb, ub)
    xm = (xa + xb) / 2 + hs / 8 * (fa - fb)
    defect = xb - xa - hs / 6 * (fa + 4 * rhs(xm, um) + fb)
    if ocp.lagrange is not None:
        quad = hs / 6 * (ocp.lagrange(xa, ua, ps) + 4 * ocp.lagrange(xm, um, ps) + ocp.lagrange(xb, ub, ps))
    else:
        quad = ca.SX(0)
    bezier = 2 * um - (ua + ub) / 2  # middle Bezier point: inside the box => parabola inside
    seg_in = [xa, xb, ua, ub, hs, ps] + ([um_free] if quadratic else [])
    return ca.Function("hs_segment", seg_in, [defect, quad, xm, um, bezier])


def _indices(idx: Sequence[int], n: int, name: str) -> np.ndarray:
    arr = np.asarray(idx)
    if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer) or np.any(arr < 0) or np.any(arr >= n):
        raise ValueError(f"{name} must be state indices in [0, {n}), got {idx!r}")
    return arr


class HermiteSimpson:
    """The NLP of an :class:`OCP` on ``K`` Hermite-Simpson nodes, built once.

    Decision vector ``w = [tf, X (K x nx), U (K x nu)]`` (row-major blocks),
    followed by ``Um ((K-1) x nu)`` for the quadratic interpolation; the NLP
    parameter is ``p``. The initial and final states are imposed as equal
    bounds on the first and last node (IPOPT removes fixed variables).

    Args:
        ocp: the problem.
        K: number of grid nodes (>= 2), i.e. ``K - 1`` segments.
        control: ``"linear"`` or ``"quadratic"`` interpolation between nodes.
        solver: a CasADi ``nlpsol`` plugin (``"ipopt"`` by default).
        options: solver options, merged over :data:`IPOPT_DEFAULTS` for IPOPT.
        accept_acceptable: count IPOPT's ``Solved_To_Acceptable_Level`` as success.
    """

    def __init__(
        self,
        ocp: OCP,
        K: int = 81,
        control: str = "linear",
        solver: str = "ipopt",
        options: dict[str, Any] | None = None,
        accept_acceptable: bool = False,
    ) -> None:
        if isinstance(K, bool) or not isinstance(K, (int, np.integer)) or K < 2:
            raise ValueError(f"K must be an integer >= 2, got {K!r}")
        if control not in ("linear", "quadratic"):
            raise ValueError(f"control must be 'linear' or 'quadratic', got {control!r}")
        self.ocp = ocp
        self.K = K = int(K)
        self.control = control
        nx, nu, n_p = ocp.nx, ocp.nu, ocp.n_params
        self.nx, self.nu, self.n_params = nx, nu, n_p
        self.accept_acceptable = accept_acceptable
        quadratic = control == "quadratic"
        self._segment = segment_function(ocp, control)
        segs = self._segment.map(K - 1)

        self._n_um = (K - 1) * nu if quadratic else 0
        w = ca.SX.sym("w", 1 + K * nx + K * nu + self._n_um)
        p = ca.SX.sym("p", n_p)
        tf = w[0]
        X = ca.reshape(w[1 : 1 + K * nx], nx, K)
        U = ca.reshape(w[1 + K * nx : 1 + K * (nx + nu)], nu, K)
        extra = [ca.reshape(w[1 + K * (nx + nu) :], nu, K - 1)] if quadratic else []
        defects, quads, Xm, Um, beziers = segs(X[:, :-1], X[:, 1:], U[:, :-1], U[:, 1:], tf / (K - 1), p, *extra)
        self._midpoints = ca.Function("hs_midpoints", [w, p], [Xm.T, Um.T])
        # Segment-major constraint order keeps the Jacobian banded.
        g = [ca.vec(defects)] + ([ca.vec(beziers)] if quadratic else [])
        J = ca.sum2(quads)
        if ocp.mayer is not None:
            J = J + ocp.mayer(tf, X[:, -1], p)
        self._nw, self._n_defect = w.numel(), int(defects.numel())
        opts = dict(IPOPT_DEFAULTS) if solver == "ipopt" else {}
        opts["expand"] = True
        opts.update(options or {})
        self.solver_name = solver
        self.solver = ca.nlpsol("hermite_simpson", solver, {"x": w, "p": p, "f": J, "g": ca.vertcat(*g)}, opts)
        self._x_bounds = _bounds(ocp.x_bounds, nx, "x_bounds")
        self._u_bounds = _bounds(ocp.u_bounds, nu, "u_bounds")
        self.tf_bounds = (float(ocp.tf_bounds[0]), float(ocp.tf_bounds[1]))

    # -- packing ---------------------------------------------------------
    @property
    def n_decision(self) -> int:
        return self._nw

    def pack(self, tf: float, x: np.ndarray, u: np.ndarray, u_mid: np.ndarray | None = None) -> np.ndarray:
        """Decision vector from blocks (the inverse of :meth:`unpack`)."""
        parts: list[ArrayLike] = [[tf], np.ravel(x), np.ravel(u)]
        if self.control == "quadratic":
            uu = np.reshape(u, (self.K, self.nu))
            parts.append(np.ravel((uu[:-1] + uu[1:]) / 2 if u_mid is None else u_mid))
        return np.concatenate(parts)

    def unpack(
        self, w: np.ndarray, p: np.ndarray | None = None
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(tf, x, u, x_mid, u_mid)`` from a decision vector (midpoints by the transcription)."""
        K, nx, nu = self.K, self.nx, self.nu
        w = np.asarray(w, dtype=float).ravel()
        x = w[1 : 1 + K * nx].reshape(K, nx)
        u = w[1 + K * nx : 1 + K * (nx + nu)].reshape(K, nu)
        xm, um = self._midpoints(w, np.zeros(self.n_params) if p is None else p)
        return float(w[0]), x, u, np.array(xm), np.array(um)

    def linear_guess(self, x0: ArrayLike, xf: ArrayLike, tf: float, u: ArrayLike) -> Guess:
        """States on the straight line from ``x0`` to ``xf``, constant control ``u``."""
        s = np.linspace(0.0, 1.0, self.K)[:, None]
        x = (1 - s) * np.asarray(x0, float) + s * np.asarray(xf, float)
        return Guess(tf=float(tf), x=x, u=np.broadcast_to(np.asarray(u, float), (self.K, self.nu)).copy())

    # -- solving ---------------------------------------------------------
    def solve(
        self,
        x0: ArrayLike,
        xf: ArrayLike,
        p: ArrayLike = (),
        guess: Guess | None = None,
        tf_bounds: tuple[float, float] | None = None,
        x_bounds: Bounds | None = None,
        u_bounds: Bounds | None = None,
        free_final: Sequence[int] = (),
    ) -> HSSolution:
        """Solve from ``x0`` to ``xf`` with parameters ``p``; nothing is rebuilt.

        ``guess`` defaults to :meth:`linear_guess` with the geometric mean of the
        ``tf`` bounds and mid-range controls; bounds default to the :class:`OCP`'s.
        ``free_final`` lists state indices whose final value is left free (within
        the state bounds) instead of fixed to ``xf``; ``xf`` then only shapes the default guess.

        Raises:
            ValueError: non-finite or wrongly sized ``x0``, ``xf`` or ``p``; ``x0`` or
                ``xf`` outside the state bounds; empty or non-positive ``tf`` bounds.
        """
        K, nx, nu = self.K, self.nx, self.nu
        x0_vec, xf_vec = _vector(x0, nx, "x0"), _vector(xf, nx, "xf")
        p_vec = _vector(p, self.n_params, "p")
        tf_lo, tf_hi = self.tf_bounds if tf_bounds is None else (float(tf_bounds[0]), float(tf_bounds[1]))
        if not (np.isfinite(tf_lo) and np.isfinite(tf_hi) and 0 < tf_lo <= tf_hi):
            raise ValueError(f"tf_bounds must satisfy 0 < tf_min <= tf_max < inf, got {(tf_lo, tf_hi)!r}")
        xlo, xhi = self._x_bounds if x_bounds is None else _bounds(x_bounds, nx, "x_bounds")
        ulo, uhi = self._u_bounds if u_bounds is None else _bounds(u_bounds, nu, "u_bounds")
        for name, v in (("x0", x0_vec), ("xf", xf_vec)):
            if np.any(v < xlo) or np.any(v > xhi):
                raise ValueError(f"{name}={v.tolist()} lies outside the state bounds")
        Xlo, Xhi = np.tile(xlo, (K, 1)), np.tile(xhi, (K, 1))
        Xlo[0] = Xhi[0] = x0_vec
        Xlo[-1] = Xhi[-1] = xf_vec
        if len(free_final):
            free = _indices(free_final, nx, "free_final")
            Xlo[-1, free], Xhi[-1, free] = xlo[free], xhi[free]
        Ulo, Uhi = np.tile(ulo, (K, 1)), np.tile(uhi, (K, 1))
        lbw = self.pack(tf_lo, Xlo, Ulo, Ulo[1:])
        ubw = self.pack(tf_hi, Xhi, Uhi, Uhi[1:])
        lbg, ubg = np.zeros(self._n_defect), np.zeros(self._n_defect)
        if self.control == "quadratic":
            lbg = np.concatenate([lbg, np.tile(ulo, K - 1)])
            ubg = np.concatenate([ubg, np.tile(uhi, K - 1)])
        if guess is None:
            finite = np.isfinite(ulo) & np.isfinite(uhi)
            u_mid_range = np.where(finite, (np.where(finite, ulo, 0.0) + np.where(finite, uhi, 0.0)) / 2, 0.0)
            guess = self.linear_guess(x0_vec, xf_vec, np.sqrt(tf_lo * tf_hi), u_mid_range)
        w0 = self.pack(guess.tf, np.reshape(guess.x, (K, nx)), np.reshape(guess.u, (K, nu)), guess.u_mid)
        w0 = np.clip(w0, lbw, ubw)
        args = dict(x0=w0, p=p_vec, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        if guess.lam_g is not None and guess.lam_x is not None:
            args.update(lam_g0=guess.lam_g, lam_x0=guess.lam_x)
        start = time.perf_counter()
        out = self.solver(**args)
        elapsed = time.perf_counter() - start
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        ok = bool(stats.get("success", False))
        if status == "Solved_To_Acceptable_Level":
            ok = self.accept_acceptable
        wopt = np.asarray(out["x"]).ravel()
        g = np.asarray(out["g"]).ravel()[: self._n_defect]
        tf, x, u, xm, um = self.unpack(wopt, p_vec)
        finite = bool(np.all(np.isfinite(wopt)))
        return HSSolution(
            t=tf * np.linspace(0.0, 1.0, K),
            x=x,
            u=u,
            x_mid=xm,
            u_mid=um,
            tf=tf,
            cost=float(out["f"]),
            success=ok and finite,
            status=status,
            iterations=int(stats.get("iter_count", -1)),
            solve_time=elapsed,
            max_defect=float(np.max(np.abs(g))) if g.size else 0.0,
            control=self.control,
            lam_g=np.asarray(out["lam_g"]).ravel(),
            lam_x=np.asarray(out["lam_x"]).ravel(),
        )
