"""The cold start's guess for many problems at once: the PD flights of a whole shard in one batch.

The ``cold`` start (:mod:`expert.multistart`) begins from the flight of the cascaded PD
controller (:meth:`~expert.quadrotor_ocp.QuadrotorOCP.pd_rollout`). Flown one drone at a
time that is ~50 ms of Python per problem, as much as the solve; flown for all problems of
a shard together in the batched simulator it costs about one problem's time in all. Each
drone's flight, stop and resampling are those of the one-drone code, number for number
(the controller and the simulator act on every drone alone), so a prefetched guess is the
guess the cold start would have computed.
"""

from __future__ import annotations

import numpy as np

from policies.cascaded_pd import CascadedPD
from quad2d_env.simulator import Simulator

from .quadrotor_ocp import QuadrotorOCP, _rollout_config, rollout_guess
from .transcription import Guess

__all__ = ["pd_rollouts", "prefetch_pd_rollouts"]

_NEAR = 0.05
"""The one-drone flight stops within 0.05 m and 0.05 m/s of the target (as ``QuadrotorOCP._pd_rollout``)."""


def pd_rollouts(ocp: QuadrotorOCP, states: np.ndarray, max_time: float = 15.0) -> list[Guess]:
    """The PD flight of each initial state ``(n, 6)``, resampled onto ``ocp.K`` nodes, in one batch."""
    x0 = np.atleast_2d(np.asarray(states, dtype=float))
    n = len(x0)
    if n == 0:
        return []
    cfg = _rollout_config(ocp.params)
    pd = CascadedPD(ocp.params)
    sim = Simulator(cfg, n)
    sim.reset(slice(None), x0, np.zeros((n, 2)))
    xs, us = [x0], []
    stop = np.full(n, -1)  # the step after which each drone's flight ends (-1: still flying)
    hover = np.full(2, ocp.params.hover_throttle)
    for k in range(int(max_time / cfg.dt)):
        u = np.array(pd(xs[-1]), dtype=float)
        u[stop >= 0] = hover  # a finished (or diverged) drone flies on harmlessly: its flight is cut
        sim.step(np.ascontiguousarray(u))
        s = sim.states
        us.append(u)
        xs.append(s)
        with np.errstate(invalid="ignore"):
            ended = ~np.all(np.isfinite(s), axis=1) | (
                (np.hypot(s[:, 0], s[:, 1]) < _NEAR) & (np.hypot(s[:, 2], s[:, 3]) < _NEAR)
            )
        stop[(stop < 0) & ended] = k
        if np.all(stop >= 0):
            break
    X, U = np.stack(xs, axis=1), np.stack(us, axis=1)  # (n, steps + 1, 6), (n, steps, 2)
    last = np.where(stop >= 0, stop, len(us) - 1)
    return [rollout_guess(X[i, : last[i] + 2], U[i, : last[i] + 1], cfg.dt, ocp.K) for i in range(n)]


def prefetch_pd_rollouts(ocp: QuadrotorOCP, states: np.ndarray, max_time: float = 15.0) -> None:
    """Compute the PD flights of ``states`` now, for the cold starts of their solves to use once each."""
    ocp.rollouts.clear()  # what an earlier shard left unused
    for x, g in zip(np.atleast_2d(np.asarray(states, dtype=float)), pd_rollouts(ocp, states, max_time)):
        ocp.rollouts[(x.tobytes(), float(max_time))] = g
