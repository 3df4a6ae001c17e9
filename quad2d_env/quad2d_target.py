"""``Quad2DTarget-v0``: fly a planar quadrotor to a target and stop there."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from .config import Quad2DConfig, QuadParams, make_config
from .episode import Episodes, action_space, check_actions, observation_space, parse_reset_options
from .simulator import Simulator

if TYPE_CHECKING:
    from .rendering import FrameRenderer

__all__ = ["Quad2DTargetEnv", "SingleDroneView", "make_registered"]

_NO_LIMIT = 2**31 - 1


class SingleDroneView:
    """What both single environments (``Quad2DTarget-v0``, ``Quad2DWaypoints-v0``) read from their
    one-drone :class:`~quad2d_env.simulator.Simulator`: the drone's parameters, state, target in force
    and delay line, and the drawing of the drone, its trail and that target."""

    config: Quad2DConfig
    metadata: dict[str, Any]
    render_mode: str | None
    _sim: Simulator
    _trail: list[tuple[float, float]]
    _renderer: FrameRenderer | None

    @property
    def params(self) -> QuadParams:
        """The physical parameters in force this episode."""
        return self._sim.params[0]

    @property
    def state(self) -> np.ndarray:
        """Absolute state [x, z, vx, vz, theta, q] (copy)."""
        return self._sim.state0.copy()

    @property
    def target(self) -> np.ndarray:
        """Absolute position of the target in force (on a course: the waypoint in force), copy."""
        return self._sim.target0.copy()

    def pending_commands(self) -> np.ndarray:
        """Commands still in the delay line, in the order they reach the rotors: ``(delay_steps, 2)``,
        one per physics step (see :func:`quad2d_env.simulator.carry_forward`)."""
        return self._sim.pending_commands(0)[0]

    @property
    def t(self) -> float:
        """Simulated time since reset, s."""
        raise NotImplementedError

    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "render() was called without a render mode; pass render_mode='rgb_array' or 'human' to gymnasium.make"
            )
            return None
        from .rendering import FrameRenderer

        if self._renderer is None:
            self._renderer = FrameRenderer(
                self.config, human=self.render_mode == "human", fps=self.metadata["render_fps"]
            )
        return self._renderer.draw(
            self._sim.state0, self._sim.target0, self._sim.motor_throttles[0], self._trail, self.t
        )

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class Quad2DTargetEnv(SingleDroneView, gym.Env):
    r"""
    ## Description

    The planar quadrotor of Li, Öztürk, De Wagter, de Croon and Izzo, *Aggressive
    Online Control of a Quadrotor via Deep Network Representations of Optimality
    Principles* (ICRA 2020), eq. "simulation model". Two throttles drive the left
    and right rotor pairs; the drone must reach the target as fast as possible
    and stop there. Every parameter lives in :class:`~quad2d_env.config.Quad2DConfig`
    (keywords of ``gymnasium.make`` override its fields and those of
    :class:`~quad2d_env.config.QuadParams`).

    ## Action Space

    ``Box(0, 1, (2,), float32)``; finite values outside ``throttle_limits`` are
    clipped to them, NaN or infinity raises ``ValueError``.

    | Num | Action | Min | Max | Effect                                         |
    |-----|--------|-----|-----|------------------------------------------------|
    | 0   | u1     | 0   | 1   | left thrust  F1 = F_min + u1 (F_max - F_min)   |
    | 1   | u2     | 0   | 1   | right thrust F2 = F_min + u2 (F_max - F_min)   |

    A command acts ``delay`` seconds after it is issued (resolution: one physics
    step ``dt / substeps``), through an optional first-order motor lag.

    ## Observation Space

    ``Box(-inf, inf, (6,), float32)``: the state relative to the target, which
    is exactly the G&CNet's input. ``observation_bias`` adds a constant sensor
    error (e.g. a biased pitch estimate) to what the policy sees; arrival,
    failure and reward always use the true state (``info["state"]``).

    | Num | Observation      | Unit  | Natural range                      |
    |-----|------------------|-------|------------------------------------|
    | 0   | x - x_t          | m     | +- flight_box[0] (else failure)    |
    | 1   | z - z_t          | m     | +- flight_box[1] (else failure)    |
    | 2   | v_x              | m/s   |                                    |
    | 3   | v_z              | m/s   |                                    |
    | 4   | theta (pitch)    | rad   | +- max_pitch (else failure)        |
    | 5   | q (pitch rate)   | rad/s |                                    |

    ## Rewards

    Per step the negative of the paper's cost ``(1 - eps) t_f + eps int(u1^2 + u2^2) dt``,
    with ``eps = power_weight`` (0 by default: time-optimal), so that the return of
    an arriving episode is ``-J``:

    | Term       | Value per step                                               |
    |------------|--------------------------------------------------------------|
    | time       | ``-(1 - eps) * dt`` unless arrived at the end of the step    |
    | power      | ``-eps * int(u1^2 + u2^2) dt`` over the step (applied throttles) |
    | failure    | ``-failure_penalty`` once, on failure                        |
    | shaping    | ``shaping * (phi_before - shaping_discount * phi_after)``, ``phi = d + shaping_speed * abs(v) + shaping_near * log(1 + d / arrival_radius)``, d the distance to target (potential-based, off by default) |

    ## Starting State

    ``reset()`` draws the relative state uniformly from ``initial_box`` (the
    paper's box: x, z in [-10, 10] m, v_x, v_z in [-5, 5] m/s, theta in
    [-pi/3, pi/3] rad, q in [-0.01, 0.01] rad/s) around ``target``.
    ``reset(options={"state": s, "target": t})`` places the drone exactly at the
    absolute state ``s`` with target ``t``; ``target`` alone draws the relative
    state from the box around it. A state outside ``flight_box`` around its
    target, or with ``abs(theta) > max_pitch``, is refused (``ValueError``). The
    delay line and motors start at ``initial_throttle`` (hover by default). With
    ``param_noise`` the physical parameters are redrawn at every reset.

    ## Episode End

    | Condition   | Kind        | When                                                              |
    |-------------|-------------|-------------------------------------------------------------------|
    | arrival     | terminated  | inside the arrival region (distance <= ``arrival_radius``, speed <= ``arrival_speed``) for ``hold_time`` since entering it; with ``hold_time = 0``, at entry (only if ``terminate_on_arrival``) |
    | failure     | terminated  | abs(x - x_t) > flight_box[0], abs(z - z_t) > flight_box[1], abs(theta) > max_pitch, or a non-finite state |
    | time limit  | truncated   | ``max_episode_time`` of simulated time has passed (``gymnasium.make(..., max_episode_steps=k)`` sets it to ``k * dt``: one limit) |

    Leaving the arrival region restarts the hold clock. The time limit truncates the
    step that reaches it whatever else happens, as gymnasium's ``TimeLimit`` does: a
    hold that completes in that very step is terminated and truncated, one still
    running is truncated only. The episode clocks and flags are kept by the native
    kernel (:mod:`quad2d_env.episode`), the same for the single, vector and SB3 views
    (SB3's ``TimeLimit.truncated`` is truncated and not terminated: bootstrap or not).

    ## Info

    ``state`` (absolute state, float64), ``target``, ``t`` (s), ``arrived`` and
    ``failed`` (this step), ``held`` (the hold is complete), ``arrival_time``
    (first arrival in this episode, or None) and ``hold`` (seconds inside the
    arrival region since entering it, 0 outside).

    ## Arguments

    ``gymnasium.make("Quad2DTarget-v0", render_mode=None, config=None, **overrides)``
    where ``overrides`` name fields of ``Quad2DConfig`` or ``QuadParams``, e.g.
    ``delay=0.018, drag=0.3, throttle_limits=(0.05, 0.95)``.

    A known Gymnasium 1.4 checker bug (upstream; ``CartPole-v1`` does the same): after a
    ``reset(options=...)`` that the environment refused, ``reset(seed=...)`` and then ``step``
    raise ``TypeError`` inside ``PassiveEnvChecker``. Make a new environment after a refused
    reset, or pass ``disable_env_checker=True``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(
        self,
        render_mode: str | None = None,
        config: Quad2DConfig | None = None,
        outer_time_limit: bool = False,
        **overrides: Any,
    ) -> None:
        self.config = make_config(config, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.action_space = action_space()
        self.observation_space = observation_space()
        self.metadata = dict(self.metadata, render_fps=int(round(1.0 / self.config.dt)))
        # Made by gymnasium.make, the TimeLimit wrapper (max_episode_steps) is the one limit.
        self._episodes = Episodes(self.config, 1, max_steps=_NO_LIMIT if outer_time_limit else None)
        self._sim = self._episodes.sim
        self._kernel_step = self._sim.step_env
        # Drone 0's step counter as a memoryview: indexing it gives a Python int, faster than numpy scalars.
        self._steps0 = self._sim.steps.data
        self._dt = self.config.dt
        self._renderer: FrameRenderer | None = None
        self._trail: list[tuple[float, float]] = []

    # ------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated time since reset, s."""
        return self._steps0[0] * self._dt

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        states, targets = parse_reset_options(options, self.config, 1)
        super().reset(seed=seed)
        self._episodes.rngs[0] = self.np_random
        self._episodes.reset(None, states, targets)
        s = self._sim.state0
        self._trail = [(float(s[0]), float(s[1]))]
        if self.render_mode == "human":
            self.render()
        return self._sim.obs0.copy(), self._info()

    def step(self, action):
        try:  # the kernel checks shape, dtype and contiguity; anything else is converted or refused
            reward, terminated, truncated, arrived, failed, held, t, arrival_time, hold = self._kernel_step(action)
        except TypeError:
            reward, terminated, truncated, arrived, failed, held, t, arrival_time, hold = self._kernel_step(
                check_actions(action, 1)
            )
        if self.render_mode is not None:
            s = self._sim.state0
            self._trail.append((float(s[0]), float(s[1])))
            if self.render_mode == "human":
                self.render()
        sim = self._sim
        return (
            sim.obs0.copy(),
            reward,
            terminated,
            truncated,
            {
                "state": sim.state0.copy(),
                "target": sim.target0.copy(),
                "t": t,
                "arrived": arrived,
                "failed": failed,
                "held": held,
                "arrival_time": arrival_time,
                "hold": hold,
            },
        )

    def _info(self) -> dict:
        """The info of a reset: the episode's clocks at zero."""
        sim = self._sim
        return {
            "state": sim.state0.copy(),
            "target": sim.target0.copy(),
            "t": 0.0,
            "arrived": False,
            "failed": False,
            "held": False,
            "arrival_time": None,
            "hold": 0.0,
        }


def make_registered(**kwargs: Any) -> Quad2DTargetEnv:
    """``gymnasium.make("Quad2DTarget-v0")``'s entry point: the episode limit is gymnasium's
    ``max_episode_steps`` (its ``TimeLimit`` wrapper, 2000 steps = 20 s by default), so that
    ``env.spec`` reports the limit in force."""
    if "max_episode_time" in kwargs:
        raise ValueError(
            "gymnasium.make('Quad2DTarget-v0') takes the episode limit as max_episode_steps "
            f"(control periods of dt), not max_episode_time={kwargs['max_episode_time']!r}"
        )
    return Quad2DTargetEnv(outer_time_limit=True, **kwargs)
