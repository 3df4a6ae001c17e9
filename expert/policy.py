"""The expert as a policy: the optimal control now, from whatever state the drone is in.

:class:`ExpertPolicy` flies ``Quad2DTarget-v0`` by receding-horizon
re-solving: at every call it solves the paper's problem from the observed
(relative) state, warm-started from its previous plan shifted by one control
period (Bellman: the tail of an optimal trajectory is optimal), and returns
the plan's control averaged over the coming period (its midpoint value).
:meth:`ExpertPolicy.label` answers independent queries (e.g. DAgger's
relabelling of states the learner visited) with the node control ``u(0)``,
the quantity the dataset stores.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quad2d_env.config import Quad2DConfig

from .quadrotor_ocp import ExpertResult, Tolerance, get_ocp, solve_one
from .transcription import HSSolution
from .warmstart import Trajectory, tail_guess

__all__ = ["ExpertPolicy", "BatchExpertPolicy"]


class ExpertPolicy:
    """``action = ExpertPolicy(eps=0.2)(obs)``: receding-horizon optimal control.

    Args:
        eps: the cost's power weight (the paper's networks: 0.2 and 0.5).
        K: Hermite-Simpson nodes per re-solve.
        config: the environment configuration (its ``dt`` is the period between
            calls, its ``params`` the model; default ``Quad2DConfig()``).
        library: optional :class:`~expert.warmstart.SolutionLibrary` for cold queries.
        min_horizon: with less than this much of the plan left (s), the policy
            stops re-solving and finishes the plan, then hovers.

    The policy assumes consecutive calls are ``config.dt`` apart within an
    episode; call :meth:`reset` at every episode start. ``last_result`` holds
    the most recent :class:`~expert.quadrotor_ocp.ExpertResult`.
    """

    name = "expert"

    def __init__(
        self,
        eps: float = 0.2,
        K: int = 81,
        config: Quad2DConfig | None = None,
        library: Any = None,
        min_horizon: float = 0.05,
        tolerance: Tolerance | None = None,
    ) -> None:
        self.config = Quad2DConfig() if config is None else config
        if not 0.0 <= float(eps) <= 1.0:
            raise ValueError(f"eps must lie in [0, 1], got {eps!r}")
        self.eps, self.K = float(eps), int(K)
        self.library = library
        self.min_horizon = float(min_horizon)
        self.tolerance = tolerance
        self._near = (Tolerance() if tolerance is None else tolerance).resolve(self.config)
        self.dt = self.config.dt
        self.hover = self.config.params.hover_throttle
        self.name = f"expert(eps={self.eps:g})"
        get_ocp(self.config.params, self.K)  # build the NLP now, not at the first step
        self.reset()

    def reset(self, index=None) -> None:
        """Forget the current plan (call at the start of every episode); ``index`` is for API
        compatibility with batched policies and ignored."""
        self._plan: HSSolution | None = None
        self._since = 0.0  # time elapsed along the plan at the current call, s
        self.last_result: ExpertResult | None = None
        self.solves = 0
        self.failures = 0

    def _solve(self, state: np.ndarray, guess=None) -> ExpertResult:
        self.solves += 1
        return solve_one(
            state, self.eps, self.K, config=self.config, guess=guess, library=self.library, tolerance=self.tolerance
        )

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The throttle ``(2,)`` for one observation, or :meth:`label` for a batch ``(n, 6)``."""
        obs = np.asarray(obs, dtype=float)
        if obs.ndim == 2:
            return self.label(obs)
        if obs.shape != (6,) or not np.all(np.isfinite(obs)):
            raise ValueError(f"observation must be 6 finite numbers, got {obs!r}")
        plan, since = self._plan, self._since
        left = plan.tf - since if plan is not None else 0.0
        if plan is not None and left < self.min_horizon:
            # Arrival is imminent: finish the plan, then hover; re-plan only if we drift away.
            near = np.hypot(obs[0], obs[1]) <= self._near.position and np.hypot(obs[2], obs[3]) <= self._near.speed
            if since < plan.tf or near:
                return self._act(plan, since)
            plan = None
        guess = tail_guess(Trajectory.from_solution(plan), since, obs, self.K) if plan is not None else None
        result = self._solve(obs, guess)
        self.last_result = result
        if result.success:
            self._plan, self._since = result.solution, 0.0
        else:
            self.failures += 1
            if self._plan is None:
                return np.full(2, self.hover, dtype=np.float32)
        assert self._plan is not None  # a successful result carries its solution
        return self._act(self._plan, self._since)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The project's policy interface (``policies.base``): same as calling the policy."""
        return self(obs)

    def _act(self, plan: HSSolution, since: float) -> np.ndarray:
        self._since = since + self.dt
        if since >= plan.tf:
            return np.full(2, self.hover, dtype=np.float32)
        u = plan.control_at(min(since + self.dt / 2, plan.tf))[0]
        return np.clip(u, 0.0, 1.0).astype(np.float32)

    def label(self, states: np.ndarray) -> np.ndarray:
        """Optimal node controls ``u(0)`` for independent states ``(n, 6)``; NaN where none was accepted."""
        states = np.atleast_2d(np.asarray(states, dtype=float))
        out = np.full((len(states), 2), np.nan)
        for i, s in enumerate(states):
            if not np.all(np.isfinite(s)):
                continue
            r = self._solve(s)
            if r.success:
                out[i] = np.clip(r.u[0], 0.0, 1.0)
        return out


class BatchExpertPolicy:
    """One receding-horizon :class:`ExpertPolicy` per row, for batched closed-loop rollouts.

    ``act((n, 6)) -> (n, 2)`` re-solves every row from its own previous plan
    (unlike :meth:`ExpertPolicy.label`, which answers independent queries).
    """

    def __init__(self, eps: float = 0.2, K: int = 81, config: Quad2DConfig | None = None, **kwargs: Any) -> None:
        self.eps, self.K, self.config, self.kwargs = float(eps), int(K), config, kwargs
        self.name = f"expert(eps={self.eps:g})"
        self.rows: list[ExpertPolicy] = []

    def reset(self, index=None) -> None:
        if index is None:
            self.rows = []
            return
        for i in np.arange(len(self.rows))[index].ravel():
            self.rows[i].reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=float)
        batch = obs[None] if obs.ndim == 1 else obs
        while len(self.rows) < len(batch):
            self.rows.append(ExpertPolicy(self.eps, self.K, self.config, **self.kwargs))
        u = np.stack([row(o) for row, o in zip(self.rows, batch)]).astype(np.float64)
        return u[0] if obs.ndim == 1 else u

    __call__ = act
