"""A generic Hermite-Simpson transcription of a free-final-time optimal-control problem.

The problem, for any CasADi dynamics ``f(x, u)`` (or ``f(x, u, p)``)::

    minimise    M(tf, x(tf), p) + integral_0^tf L(x, u, p) dt
    subject to  x' = f(x, u[, p]),  x(0) = x0,  x(tf) = xf,
                x_lb <= x <= x_ub,  u_lb <= u <= u_ub,  tf_lb <= tf <= tf_ub

is transcribed once on a uniform grid of ``K`` nodes ``t_k = tf * k / (K - 1)``
(Hermite-Simpson, separated form: states and controls at the nodes *and* at
the segment midpoints are decision variables). The final time is itself a
decision variable, so the grid stretches with it. The NLP is built once;
``x0``, ``xf``, ``p`` and all bounds are solve-time data, so re-solving
for a new initial state never rebuilds anything.

Inside segment ``k`` the transcription defines the control as the quadratic
through ``(t_k, u_k)``, ``(t_k + h/2, u_mid_k)``, ``(t_{k+1}, u_{k+1})`` and the
state as the cubic Hermite interpolant; :meth:`HSSolution.control_at` and
:meth:`HSSolution.state_at` evaluate them.

Example: a time-optimal double integrator (any model plugs in the same way)::

    import casadi as ca
    from expert.transcription import OCP, HermiteSimpson

    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    f = ca.Function("f", [x, u], [ca.vertcat(x[1], u)])          # x'' = u
    ocp = OCP(dynamics=f, u_bounds=([-1.0], [1.0]), tf_bounds=(0.1, 10.0),
              mayer=lambda tf, xf, p: tf)                          # minimise tf
    hs = HermiteSimpson(ocp, K=41)
    sol = hs.solve(x0=[1.0, 0.0], xf=[0.0, 0.0])
    assert sol.success and abs(sol.tf - 2.0) < 1e-3                # bang-bang, tf = 2 sqrt(x0)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import casadi as ca
import numpy as np

__all__ = ["OCP", "HermiteSimpson", "HSSolution", "Guess", "IPOPT_DEFAULTS"]

Expr = Any  # a CasADi SX/MX expression
Bounds = tuple[Sequence[float], Sequence[float]]

IPOPT_DEFAULTS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "ipopt.tol": 1e-8,
    "ipopt.max_iter": 500,
    "ipopt.mu_strategy": "adaptive",
}
"""IPOPT options used unless overridden (exact Hessian, MUMPS, quiet)."""


@dataclass(frozen=True)
class OCP:
    """A free-final-time optimal-control problem with fixed initial and final states.

    Args:
        dynamics: ``f(x, u) -> xdot`` or ``f(x, u, p) -> xdot`` (a ``casadi.Function``).
        lagrange: running cost ``L(x, u, p) -> scalar`` (a Python callable on CasADi
            symbols, or None for no running cost).
        mayer: terminal cost ``M(tf, xf, p) -> scalar`` (callable, or None).
        x_bounds, u_bounds: default ``(lower, upper)`` box bounds (``+-inf`` allowed).
        tf_bounds: default ``(tf_min, tf_max)``, both > 0.
        n_params: size of the parameter vector ``p`` fed to L, M (and f).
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
    """An initial guess: node values ``x (K, nx)``, ``u (K, nu)``, optional midpoints, ``tf``."""

    tf: float
    x: np.ndarray
    u: np.ndarray
    x_mid: np.ndarray | None = None
    u_mid: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    lam_x: np.ndarray | None = None


@dataclass(frozen=True)
class HSSolution:
    """The solution of one transcribed problem (node and midpoint values)."""

    t: np.ndarray
    """Node times ``(K,)``, s."""
    x: np.ndarray
    """States at the nodes ``(K, nx)``."""
    u: np.ndarray
    """Controls at the nodes ``(K, nu)``."""
    x_mid: np.ndarray
    """States at the segment midpoints ``(K - 1, nx)``."""
    u_mid: np.ndarray
    """Controls at the segment midpoints ``(K - 1, nu)``."""
    tf: float
    cost: float
    success: bool
    """IPOPT reported ``Solve_Succeeded`` (or ``Solved_To_Acceptable_Level`` if allowed)."""
    status: str
    """IPOPT's return status."""
    iterations: int
    solve_time: float
    """Wall-clock seconds inside the solver call."""
    max_defect: float
    """Largest absolute constraint violation reported by the solver."""
    lam_g: np.ndarray = field(repr=False, default=None)
    lam_x: np.ndarray = field(repr=False, default=None)

    @property
    def K(self) -> int:
        return len(self.t)

    def control_at(self, t: np.ndarray | float) -> np.ndarray:
        """The transcription's control at times ``t``: quadratic through node, midpoint, node."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k, s = self._segment(t)
        u0, um, u1 = self.u[k], self.u_mid[k], self.u[k + 1]
        s = s[:, None]
        # Lagrange basis on s in {0, 1/2, 1}.
        return (2 * (s - 0.5) * (s - 1)) * u0 + (-4 * s * (s - 1)) * um + (2 * s * (s - 0.5)) * u1

    def _segment(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = self.tf / (self.K - 1)
        tau = np.clip(t, 0.0, self.tf) / h
        k = np.minimum(np.floor(tau).astype(int), self.K - 2)
        return k, tau - k


def _bounds(spec: Bounds | None, n: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    if spec is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    lo, hi = (np.broadcast_to(np.asarray(b, dtype=float), (n,)).copy() for b in spec)
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
        raise ValueError(f"{name} must be (lower, upper) with lower <= upper, got {spec!r}")
    return lo, hi


class HermiteSimpson:
    """The NLP of an :class:`OCP` on ``K`` Hermite-Simpson nodes, built once.

    Decision vector ``w = [tf, X (K x nx), U (K x nu), Um ((K-1) x nu)]`` (row-major
    blocks), plus ``Xm ((K-1) x nx)`` in the separated form
    (row-major blocks); the NLP parameter is ``p``. Initial and final states are
    imposed as equal lower and upper bounds on the first and last node, which
    IPOPT removes from the problem.

    Args:
        ocp: the problem.
        K: number of grid nodes (>= 2); ``K - 1`` segments.
        solver: a CasADi ``nlpsol`` plugin (``"ipopt"`` by default).
        options: solver options, merged over :data:`IPOPT_DEFAULTS` for IPOPT.
        accept_acceptable: count IPOPT's ``Solved_To_Acceptable_Level`` as success.
    """

    def __init__(self, ocp: OCP, K: int = 81, solver: str = "ipopt",
                 options: dict[str, Any] | None = None, accept_acceptable: bool = False,
                 compressed: bool = True) -> None:
        if not isinstance(K, (int, np.integer)) or K < 2:
            raise ValueError(f"K must be an integer >= 2, got {K!r}")
        self.ocp = ocp
        self.K = K = int(K)
        nx, nu, n_p = ocp.nx, ocp.nu, ocp.n_params
        self.nx, self.nu, self.n_params = nx, nu, n_p
        self.accept_acceptable = accept_acceptable
        self.compressed = compressed
        f = ocp.dynamics
        with_p = f.n_in() >= 3

        # One segment's defects and Simpson quadrature, mapped over the K - 1 segments.
        xa, xb, xm = ca.SX.sym("xa", nx), ca.SX.sym("xb", nx), ca.SX.sym("xm", nx)
        ua, ub, um = ca.SX.sym("ua", nu), ca.SX.sym("ub", nu), ca.SX.sym("um", nu)
        hs, ps = ca.SX.sym("h"), ca.SX.sym("p", n_p)

        def rhs(x, u):
            return f(x, u, ps) if with_p else f(x, u)

        fa, fb = rhs(xa, ua), rhs(xb, ub)
        xm_hermite = (xa + xb) / 2 + hs / 8 * (fa - fb)
        if compressed:
            xm = xm_hermite
        fm = rhs(xm, um)
        simpson_defect = xb - xa - hs / 6 * (fa + 4 * fm + fb)
        defect = simpson_defect if compressed else ca.vertcat(xm - xm_hermite, simpson_defect)
        if ocp.lagrange is not None:
            L = lambda x, u: ocp.lagrange(x, u, ps)  # noqa: E731
            quad = hs / 6 * (L(xa, ua) + 4 * L(xm, um) + L(xb, ub))
        else:
            quad = ca.SX(0)
        seg_in = [xa, xb, ua, ub, um, hs, ps] + ([] if compressed else [xm])
        seg = ca.Function("hs_segment", seg_in, [defect, quad, xm])
        self._segment = seg
        segs = seg.map(K - 1)

        n_mid = 0 if compressed else (K - 1) * nx
        w = ca.SX.sym("w", 1 + K * nx + K * nu + (K - 1) * nu + n_mid)
        p = ca.SX.sym("p", n_p)
        tf = w[0]
        o = 1
        X = ca.reshape(w[o:o + K * nx], nx, K); o += K * nx
        U = ca.reshape(w[o:o + K * nu], nu, K); o += K * nu
        Um = ca.reshape(w[o:o + (K - 1) * nu], nu, K - 1); o += (K - 1) * nu
        extra = [] if compressed else [ca.reshape(w[o:o + n_mid], nx, K - 1)]
        h = tf / (K - 1)
        defects, quads, _ = segs(X[:, :-1], X[:, 1:], U[:, :-1], U[:, 1:], Um, h, p, *extra)
        # Interleave per segment (mid then Simpson) so the constraint Jacobian is banded.
        g = ca.vec(defects)
        J = ca.sum2(quads)
        if ocp.mayer is not None:
            J = J + ocp.mayer(tf, X[:, -1], p)
        self._nw = w.numel()
        self._ng = g.numel()
        opts = dict(IPOPT_DEFAULTS) if solver == "ipopt" else {}
        opts["expand"] = True
        opts.update(options or {})
        self.solver_name = solver
        self.solver = ca.nlpsol("hermite_simpson", solver, {"x": w, "p": p, "f": J, "g": g}, opts)
        self._x_bounds = _bounds(ocp.x_bounds, nx, "x_bounds")
        self._u_bounds = _bounds(ocp.u_bounds, nu, "u_bounds")
        self.tf_bounds = tuple(float(v) for v in ocp.tf_bounds)

    # -- packing ---------------------------------------------------------
    def pack(self, tf: float, x: np.ndarray, u: np.ndarray, u_mid: np.ndarray,
             x_mid: np.ndarray | None = None) -> np.ndarray:
        """Decision vector ``[tf, X, U, Um(, Xm)]`` from blocks (inverse of :meth:`unpack`)."""
        parts = [[tf], np.ravel(x), np.ravel(u), np.ravel(u_mid)]
        if not self.compressed:
            parts.append(np.ravel(x_mid))
        return np.concatenate(parts)

    def unpack(self, w: np.ndarray, p: np.ndarray | None = None
               ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(tf, x, u, x_mid, u_mid)`` from a decision vector (midpoint states via Hermite if compressed)."""
        K, nx, nu = self.K, self.nx, self.nu
        w = np.asarray(w, dtype=float).ravel()
        o = 1
        x = w[o:o + K * nx].reshape(K, nx); o += K * nx
        u = w[o:o + K * nu].reshape(K, nu); o += K * nu
        um = w[o:o + (K - 1) * nu].reshape(K - 1, nu); o += (K - 1) * nu
        if self.compressed:
            pp = np.zeros(self.n_params) if p is None else p
            h = w[0] / (K - 1)
            xm = np.array(self._segment.map(K - 1)(x[:-1].T, x[1:].T, u[:-1].T, u[1:].T, um.T, h, pp)[2]).T
        else:
            xm = w[o:o + (K - 1) * nx].reshape(K - 1, nx)
        return float(w[0]), x, u, xm, um

    def linear_guess(self, x0: np.ndarray, xf: np.ndarray, tf: float, u: np.ndarray) -> Guess:
        """States on the straight line from ``x0`` to ``xf``, constant control ``u``."""
        s = np.linspace(0.0, 1.0, self.K)[:, None]
        x = (1 - s) * np.asarray(x0, float) + s * np.asarray(xf, float)
        uu = np.broadcast_to(np.asarray(u, float), (self.K, self.nu)).copy()
        return Guess(tf=float(tf), x=x, u=uu)

    def _complete(self, guess: Guess) -> np.ndarray:
        x = np.asarray(guess.x, float).reshape(self.K, self.nx)
        u = np.asarray(guess.u, float).reshape(self.K, self.nu)
        xm = (x[:-1] + x[1:]) / 2 if guess.x_mid is None else np.asarray(guess.x_mid, float)
        um = (u[:-1] + u[1:]) / 2 if guess.u_mid is None else np.asarray(guess.u_mid, float)
        return self.pack(guess.tf, x, u, um, xm)

    # -- solving ---------------------------------------------------------
    def solve(self, x0: Sequence[float], xf: Sequence[float], p: Sequence[float] = (),
              guess: Guess | None = None, tf_bounds: tuple[float, float] | None = None,
              x_bounds: Bounds | None = None, u_bounds: Bounds | None = None) -> HSSolution:
        """Solve from ``x0`` to ``xf`` with parameters ``p``; no rebuild.

        ``guess`` defaults to :meth:`linear_guess` with ``tf`` mid-range and
        mid-range controls. Bounds default to the :class:`OCP`'s.

        Raises:
            ValueError: non-finite or wrongly sized ``x0``/``xf``/``p``, or empty bounds.
        """
        K, nx, nu = self.K, self.nx, self.nu
        x0 = _vector(x0, nx, "x0")
        xf = _vector(xf, nx, "xf")
        p = _vector(p, self.n_params, "p")
        tf_lo, tf_hi = self.tf_bounds if tf_bounds is None else (float(tf_bounds[0]), float(tf_bounds[1]))
        if not (np.isfinite(tf_lo) and np.isfinite(tf_hi) and 0 < tf_lo <= tf_hi):
            raise ValueError(f"tf_bounds must satisfy 0 < tf_min <= tf_max < inf, got {(tf_lo, tf_hi)!r}")
        xlo, xhi = self._x_bounds if x_bounds is None else _bounds(x_bounds, nx, "x_bounds")
        ulo, uhi = self._u_bounds if u_bounds is None else _bounds(u_bounds, nu, "u_bounds")
        for name, v in (("x0", x0), ("xf", xf)):
            if np.any(v < xlo) or np.any(v > xhi):
                raise ValueError(f"{name}={v.tolist()} lies outside the state bounds")
        Xlo = np.tile(xlo, (K, 1)); Xhi = np.tile(xhi, (K, 1))
        Xlo[0] = Xhi[0] = x0
        Xlo[-1] = Xhi[-1] = xf
        lbw = self.pack(tf_lo, Xlo, np.tile(ulo, (K, 1)), np.tile(ulo, (K - 1, 1)), np.tile(xlo, (K - 1, 1)))
        ubw = self.pack(tf_hi, Xhi, np.tile(uhi, (K, 1)), np.tile(uhi, (K - 1, 1)), np.tile(xhi, (K - 1, 1)))
        if guess is None:
            umid = np.where(np.isfinite(ulo + uhi), (ulo + uhi) / 2, 0.0)
            guess = self.linear_guess(x0, xf, np.sqrt(tf_lo * tf_hi), umid)
        w0 = np.clip(self._complete(guess), lbw, ubw)
        args = dict(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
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
        tf, x, u, xm, um = self.unpack(wopt, p)
        g = np.asarray(out["g"]).ravel()
        finite = bool(np.all(np.isfinite(wopt)))
        iters = stats.get("iter_count")
        if iters is None:
            iters = len(stats.get("iterations", {}).get("obj", [])) if isinstance(stats.get("iterations"), dict) else -1
        return HSSolution(
            t=tf * np.linspace(0.0, 1.0, K), x=x, u=u, x_mid=xm, u_mid=um, tf=tf,
            cost=float(out["f"]), success=ok and finite, status=status, iterations=int(iters),
            solve_time=elapsed, max_defect=float(np.max(np.abs(g))) if g.size else 0.0,
            lam_g=np.asarray(out["lam_g"]).ravel(), lam_x=np.asarray(out["lam_x"]).ravel(),
        )


def _vector(v: Sequence[float], n: int, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float).ravel()
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got shape {np.shape(v)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr
