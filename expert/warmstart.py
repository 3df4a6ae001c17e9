"""Initial guesses from solved trajectories: the tail of an optimal trajectory is optimal.

By Bellman's principle the remainder of an optimal trajectory from any of its
states is the optimal trajectory from that state. So a solved problem is a
warm start for every problem that starts near one of its states:
:func:`tail_guess` resamples the remainder onto a fresh grid (primal and dual
values), and :class:`SolutionLibrary` finds, for a new initial state, the
nearest node state over a set of solved trajectories.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .transcription import Guess, HSSolution

__all__ = ["Trajectory", "tail_guess", "SolutionLibrary", "STATE_SCALE"]

STATE_SCALE = np.array([20.0, 20.0, 10.0, 10.0, 2.0, 4.0])
"""Distance scale per state component for nearest-neighbour search (~ the paper's box widths;
the pitch rate, nearly zero in the box but not along trajectories, gets a few rad/s)."""


@dataclass(frozen=True)
class Trajectory:
    """The arrays of one solved trajectory needed to warm-start another solve."""

    tf: float
    x: np.ndarray
    """Node states ``(K, 6)``."""
    u: np.ndarray
    """Node controls ``(K, 2)`` (piecewise-linear interpolation)."""
    lam_g: np.ndarray
    """Defect multipliers ``(K - 1, 6)`` (approximate costates at the segment midpoints)."""
    lam_u: np.ndarray
    """Control-bound multipliers ``(K, 2)``."""

    @classmethod
    def from_solution(cls, sol: HSSolution) -> Trajectory:
        K, nx, nu = sol.K, sol.x.shape[1], sol.u.shape[1]
        if sol.lam_g is None or sol.lam_x is None or sol.lam_x.size != 1 + K * (nx + nu):
            lam_g, lam_u = np.zeros((K - 1, nx)), np.zeros((K, nu))
        else:
            lam_g = sol.lam_g[: (K - 1) * nx].reshape(K - 1, nx)
            lam_u = sol.lam_x[1 + K * nx :].reshape(K, nu)
        return cls(tf=float(sol.tf), x=np.array(sol.x), u=np.array(sol.u), lam_g=lam_g, lam_u=lam_u)

    @property
    def K(self) -> int:
        return len(self.x)


def _interp(t_new: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Every column of ``y (len(t), c)`` interpolated linearly at ``t_new`` (clamped to ``t``'s ends).

    One bracket search for all columns: a guess resamples 16 columns, and ``np.interp``
    column by column was ~1 ms of every warm start.
    """
    j = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, len(t) - 2)
    w = np.clip((t_new - t[j]) / (t[j + 1] - t[j]), 0.0, 1.0)[:, None]
    return y[j] * (1.0 - w) + y[j + 1] * w


def tail_guess(
    traj: Trajectory, t0: float, x0: ArrayLike, K: int, with_duals: bool = True, xf: ArrayLike | None = None
) -> Guess:
    """The remainder of ``traj`` after time ``t0``, on ``K`` nodes, started at ``x0``.

    States and controls are resampled linearly in time; the state offset
    ``x0 - x(t0)`` is blended out linearly so the guess still ends at the
    target. With ``xf`` the offset ``xf - x(tf)`` is blended in too, so the
    guess ends at ``xf`` (a tail that ends elsewhere, e.g. at another final
    velocity). Defect multipliers (costates) are resampled as they are; bound
    multipliers scale with the segment length.
    """
    Kt = traj.K
    t = np.linspace(0.0, traj.tf, Kt)
    t0 = float(np.clip(t0, 0.0, traj.tf))
    T = traj.tf - t0
    if T <= 1e-6:
        raise ValueError(f"no time left after t0={t0} (tf={traj.tf})")
    s = np.linspace(0.0, 1.0, K)
    t_new = t0 + T * s
    x = _interp(t_new, t, traj.x)
    x += (np.asarray(x0, float) - x[0]) * (1.0 - s)[:, None]
    if xf is not None:
        x += (np.asarray(xf, float) - x[-1]) * s[:, None]
    u = _interp(t_new, t, traj.u)
    guess = Guess(tf=T, x=x, u=u)
    if with_duals:
        t_seg = (t[:-1] + t[1:]) / 2
        t_seg_new = (t_new[:-1] + t_new[1:]) / 2
        lam_g = _interp(t_seg_new, t_seg, traj.lam_g)
        lam_u = _interp(t_new, t, traj.lam_u) * (T / traj.tf)
        lam_x = np.concatenate([[0.0], np.zeros(K * traj.x.shape[1]), lam_u.ravel()])
        guess.lam_g, guess.lam_x = lam_g.ravel(), lam_x
    return guess


class SolutionLibrary:
    """Solved trajectories indexed by all their node states (a k-d tree).

    ``library.guess(x0, K)`` is the tail, from its nearest node state, of the
    trajectory passing closest to ``x0`` (in the metric :data:`STATE_SCALE`).
    Node states too close to the end (fewer than ``min_tail`` segments left)
    are not indexed: their tails are too short to resample well.
    """

    def __init__(self, trajectories: Sequence[Trajectory], eps: float, min_tail: int = 8) -> None:
        from scipy.spatial import cKDTree

        if not trajectories:
            raise ValueError("a SolutionLibrary needs at least one trajectory")
        self.trajectories = list(trajectories)
        self.eps = float(eps)
        self.min_tail = int(min_tail)
        pts, refs = [], []
        for j, tr in enumerate(self.trajectories):
            last = max(1, tr.K - self.min_tail)
            pts.append(tr.x[:last] / STATE_SCALE)
            refs.append(np.stack([np.full(last, j), np.arange(last)], axis=1))
        self._refs = np.concatenate(refs)
        self._tree = cKDTree(np.concatenate(pts))

    def __len__(self) -> int:
        return len(self.trajectories)

    def nearest(self, x0: ArrayLike, k: int = 1) -> list[tuple[int, int, float]]:
        """The ``k`` nearest ``(trajectory index, node, scaled distance)``, distinct trajectories."""
        q = np.asarray(x0, float) / STATE_SCALE
        n_query = min(len(self._refs), 8 * k)
        dist, idx = self._tree.query(q, k=n_query)
        dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
        out, seen = [], set()
        for d, i in zip(dist, idx):
            j, m = (int(v) for v in self._refs[i])
            if j not in seen:
                seen.add(j)
                out.append((j, m, float(d)))
            if len(out) == k:
                break
        return out

    def guess(self, x0: ArrayLike, K: int, rank: int = 0, xf: ArrayLike | None = None) -> Guess:
        """Warm start from the ``rank``-th nearest trajectory (0: the nearest), ending at ``xf`` if given."""
        hits = self.nearest(x0, rank + 1)
        j, m, _ = hits[min(rank, len(hits) - 1)]
        tr = self.trajectories[j]
        if xf is None:
            return tail_guess(tr, tr.tf * m / (tr.K - 1), x0, K)
        return tail_guess(tr, tr.tf * m / (tr.K - 1), x0, K, xf=xf)

    # -- persistence -------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The library as plain arrays (what :meth:`save` writes and :meth:`from_arrays` reads)."""
        tr = self.trajectories
        return {
            "eps": np.array(self.eps),
            "min_tail": np.array(self.min_tail),
            "tf": np.array([t.tf for t in tr]),
            "x": np.stack([t.x for t in tr]),
            "u": np.stack([t.u for t in tr]),
            "lam_g": np.stack([t.lam_g for t in tr]),
            "lam_u": np.stack([t.lam_u for t in tr]),
        }

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> SolutionLibrary:
        trajs = [
            Trajectory(float(tf), np.array(x), np.array(u), np.array(lg), np.array(lu))
            for tf, x, u, lg, lu in zip(a["tf"], a["x"], a["u"], a["lam_g"], a["lam_u"])
        ]
        return cls(trajs, float(a["eps"]), int(a["min_tail"]))

    def save(self, path: str | Path) -> None:
        """Write to ``path`` (``.npz``) atomically."""
        import os

        path = Path(path)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.npz")
        np.savez(tmp, **self.to_arrays())  # type: ignore[arg-type]  # numpy's stub: **kwds checked against allow_pickle
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | Path) -> SolutionLibrary:
        with np.load(path) as z:
            return cls.from_arrays({k: z[k] for k in z.files})
