"""``Quad2DTarget-v0``: fly a planar quadrotor to a target and stop there."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .config import Quad2DConfig, QuadParams, make_config
from .simulator import ARRIVED, FAILED, Simulator

__all__ = ["Quad2DTargetEnv"]


class Quad2DTargetEnv(gym.Env):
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
    absolute state ``s`` with target ``t`` (either key alone is allowed). The
    delay line and motors start at ``initial_throttle`` (hover by default). With
    ``param_noise`` the physical parameters are redrawn at every reset.

    ## Episode End

    | Condition   | Kind        | When                                                              |
    |-------------|-------------|-------------------------------------------------------------------|
    | arrival     | terminated  | distance <= ``arrival_radius`` and speed <= ``arrival_speed`` (only if ``terminate_on_arrival``) |
    | failure     | terminated  | abs(x - x_t) > flight_box[0], abs(z - z_t) > flight_box[1], abs(theta) > max_pitch, or a non-finite state |
    | time limit  | truncated   | ``max_episode_time`` of simulated time has passed                 |

    ## Info

    ``state`` (absolute state, float64), ``target``, ``t`` (s), ``arrived`` and
    ``failed`` (this step), ``arrival_time`` (first arrival in this episode, or None).

    ## Arguments

    ``gymnasium.make("Quad2DTarget-v0", render_mode=None, config=None, **overrides)``
    where ``overrides`` name fields of ``Quad2DConfig`` or ``QuadParams``, e.g.
    ``delay=0.018, drag=0.3, throttle_limits=(0.05, 0.95)``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(self, render_mode: str | None = None, config: Quad2DConfig | None = None,
                 **overrides: Any) -> None:
        self.config = make_config(config, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.action_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32)
        self.metadata = dict(self.metadata, render_fps=int(round(1.0 / self.config.dt)))
        self._sim = Simulator(self.config, 1)
        self._steps = 0
        self._arrival_time: float | None = None
        self._max_steps = self.config.max_episode_steps
        self._terminate_on_arrival = self.config.terminate_on_arrival
        self._renderer = None
        self._trail: list[tuple[float, float]] = []

    # ------------------------------------------------------------------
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
        """Absolute target position (copy)."""
        return self._sim.target0.copy()

    def pending_commands(self) -> np.ndarray:
        """Commands still in the delay line, in the order they reach the rotors: ``(delay_steps, 2)``,
        one per physics step (see :func:`quad2d_env.simulator.carry_forward`)."""
        return self._sim.pending_commands(0)[0]

    @property
    def t(self) -> float:
        """Simulated time since reset, s."""
        return self._steps * self.config.dt

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = {} if options is None else dict(options)
        unknown = set(options) - {"state", "target"}
        if unknown:
            raise ValueError(f"reset options may hold 'state' and 'target', got unknown {sorted(unknown)}")
        target = np.asarray(options.get("target", self.config.target), dtype=float)
        if target.shape != (2,) or not np.all(np.isfinite(target)):
            raise ValueError(f"reset option 'target' must be 2 finite numbers (x_t, z_t), got {options.get('target')!r}")
        if "state" in options:
            state = np.asarray(options["state"], dtype=float)
            if state.shape != (6,) or not np.all(np.isfinite(state)):
                raise ValueError(
                    "reset option 'state' must be 6 finite numbers [x, z, vx, vz, theta, q], "
                    f"got {options['state']!r}"
                )
        else:
            box = np.asarray(self.config.initial_box)
            state = self.np_random.uniform(box[:, 0], box[:, 1])
            state[:2] += target
        params = [self.config.sample_params(self.np_random)] if self.config.param_noise else None
        self._sim.reset(0, state, target, params)
        self._steps = 0
        self._arrival_time = None
        self._trail = [(state[0], state[1])]
        if self.render_mode == "human":
            self.render()
        return self._sim.obs0.copy(), self._info(False, False)

    def step(self, action):
        reward, flags = self._sim.step(action)
        self._steps += 1
        arrived = bool(flags & ARRIVED)
        failed = bool(flags & FAILED)
        if arrived and self._arrival_time is None:
            self._arrival_time = self._steps * self.config.dt
        terminated = failed or (arrived and self._terminate_on_arrival)
        truncated = not terminated and self._steps >= self._max_steps
        if self.render_mode is not None:
            s = self._sim.state0
            self._trail.append((float(s[0]), float(s[1])))
            if self.render_mode == "human":
                self.render()
        return self._sim.obs0.copy(), reward, terminated, truncated, self._info(arrived, failed)

    def _info(self, arrived: bool, failed: bool) -> dict:
        return {
            "state": self._sim.state0.copy(),
            "target": self._sim.target0.copy(),
            "t": self._steps * self.config.dt,
            "arrived": arrived,
            "failed": failed,
            "arrival_time": self._arrival_time,
        }

    # ------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "render() was called without a render mode; pass render_mode='rgb_array' or 'human' to gymnasium.make"
            )
            return None
        from .rendering import FrameRenderer

        if self._renderer is None:
            self._renderer = FrameRenderer(self.config, human=self.render_mode == "human",
                                           fps=self.metadata["render_fps"])
        return self._renderer.draw(self._sim.state0, self._sim.target0, self._sim.motor_throttles[0],
                                   self._trail, self.t)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
