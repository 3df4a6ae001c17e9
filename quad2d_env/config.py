"""The single source of truth for every physical and task parameter.

:class:`QuadParams` holds the planar quadrotor of Li et al., section II.A;
:class:`Quad2DConfig` holds everything else the environment needs (control
period, integrator, delay, throttle limits, task geometry, reward weights).
The simulator, the CasADi model, the expert and the policies all read these
objects; no other module restates a physical constant.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["QuadParams", "Quad2DConfig", "PAPER_INITIAL_BOX", "make_config", "RK4_STABILITY", "MAX_CLOCK_STEPS"]

RK4_STABILITY = 2.785293563405289
"""Where classical RK4 stops damping y' = -beta y: beta h at the real root of |R(-beta h)| = 1, with
RK4's growth factor R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 (the root of z^3 + 4 z^2 + 12 z + 24).
With ``drag * physics_dt`` at or above it the integrated velocity grows without bound instead of
decaying, so such a drag is refused."""

MAX_CLOCK_STEPS = 2**31 - 2
"""The most control periods an episode limit or hold may last: the native kernel counts steps in int32,
and 2**31 - 1 stands for "no limit" (the single environments under gymnasium's TimeLimit)."""


def _check_finite(owner: str, name: str, value: Any) -> None:
    values = np.asarray(value, dtype=float).ravel()
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{owner}.{name} must be finite, got {value!r}")


def _check_positive(owner: str, name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{owner}.{name} must be > 0, got {value!r}")


@dataclass(frozen=True)
class QuadParams:
    """Physical parameters of the planar quadrotor (paper, eq. "simulation model").

    Per-side thrust is ``F_i = thrust_min + u_i * (thrust_max - thrust_min)``
    for throttle ``u_i`` in [0, 1]; ``u1`` is the left and ``u2`` the right rotor pair.
    """

    mass: float = 0.389
    """m, kg."""
    inertia: float = 0.001242
    """I_xx, moment of inertia about the body x axis, kg m^2."""
    arm_length: float = 0.08
    """L, m."""
    thrust_min: float = 1.76
    """Per-side thrust at zero throttle, N (the paper's underline F)."""
    thrust_max: float = 2.35
    """Per-side thrust at full throttle, N (the paper's overline F)."""
    drag: float = 0.5
    """beta, linear drag coefficient, 1/s."""
    gravity: float = 9.81
    """g_0, m/s^2."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _check_finite("QuadParams", f.name, getattr(self, f.name))
        for name in ("mass", "inertia", "arm_length", "gravity"):
            _check_positive("QuadParams", name, getattr(self, name))
        if self.thrust_min < 0:
            raise ValueError(f"QuadParams.thrust_min must be >= 0, got {self.thrust_min!r}")
        if not self.thrust_min < self.thrust_max:
            raise ValueError(
                "QuadParams.thrust_min must be < QuadParams.thrust_max, got "
                f"thrust_min={self.thrust_min!r}, thrust_max={self.thrust_max!r}"
            )
        if self.drag < 0:
            raise ValueError(f"QuadParams.drag must be >= 0, got {self.drag!r}")

    @property
    def thrust_range(self) -> float:
        """Delta F = thrust_max - thrust_min, N."""
        return self.thrust_max - self.thrust_min

    @property
    def hover_throttle(self) -> float:
        """Throttle on both sides that balances gravity: (m g / 2 - F_min) / Delta F."""
        return (0.5 * self.mass * self.gravity - self.thrust_min) / self.thrust_range

    def scaled(self, **factors: float) -> QuadParams:
        """A copy with named parameters multiplied by the given factors."""
        unknown = set(factors) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"unknown QuadParams field(s): {sorted(unknown)}")
        return dataclasses.replace(self, **{k: getattr(self, k) * v for k, v in factors.items()})


# The paper's sampling box for initial states relative to the target (section II.B).
PAPER_INITIAL_BOX: tuple[tuple[float, float], ...] = (
    (-10.0, 10.0),  # x - x_t, m
    (-10.0, 10.0),  # z - z_t, m
    (-5.0, 5.0),  # v_x, m/s
    (-5.0, 5.0),  # v_z, m/s
    (-math.pi / 3, math.pi / 3),  # theta, rad
    (-0.01, 0.01),  # q, rad/s
)


@dataclass(frozen=True)
class Quad2DConfig:
    """Everything ``Quad2DTarget-v0`` needs; the defaults are the paper's set-up.

    Any field (and any :class:`QuadParams` field, e.g. ``drag=0.3``) can be
    passed as a keyword to ``gymnasium.make("Quad2DTarget-v0", ...)``.
    """

    params: QuadParams = field(default_factory=QuadParams)
    """The drone's physical parameters."""

    # --- time stepping -------------------------------------------------
    dt: float = 0.01
    """Control period, s: one ``env.step`` advances the simulation by ``dt``."""
    substeps: int = 5
    """Classical RK4 steps per control period; the physics step is ``dt / substeps``. RK4 damps the
    drag only while ``drag * dt / substeps < 2.785`` (:data:`RK4_STABILITY`): a stiffer drag is refused."""
    delay: float = 0.0
    """Actuation delay tau, s: a command acts ``delay`` after it is issued.
    Must be a whole number of physics steps (the paper's 18 and 36 ms are, at the default 2 ms)."""
    motor_time_constant: float = 0.0
    """First-order motor lag, s; 0 means the throttle acts instantly. The simulator integrates the lag
    in closed form (the command is constant over a physics step), so any value > 0 is stable."""
    throttle_limits: tuple[float, float] = (0.0, 1.0)
    """Commands are clipped to this sub-range of [0, 1] before they enter the delay line."""
    initial_throttle: float | None = None
    """Throttle assumed in the delay line (and motors) at reset; None means hover."""

    # --- task ------------------------------------------------------------
    target: tuple[float, float] = (0.0, 0.0)
    """Default absolute target position (x_t, z_t), m."""
    initial_box: tuple[tuple[float, float], ...] = PAPER_INITIAL_BOX
    """Bounds of the uniform initial relative state [x-x_t, z-z_t, v_x, v_z, theta, q]."""
    arrival_radius: float = 0.1
    """Arrived when the distance to the target is at most this, m ..."""
    arrival_speed: float = 0.1
    """... and the speed is at most this, m/s."""
    terminate_on_arrival: bool = True
    """End the episode on arrival; if False the drone must keep hovering until truncation."""
    flight_box: tuple[float, float] = (30.0, 30.0)
    """Failure when |x - x_t| or |z - z_t| exceeds these half-widths, m."""
    max_pitch: float = 2 * math.pi
    """Failure when |theta| exceeds this, rad (default: tumbling through a full turn).
    Not pi/2: the rotors cannot push with less than 92% of the weight, so the fastest way
    down points the thrust sideways or below the horizon, and many optimal trajectories
    tilt past 90 degrees (about a fifth at eps = 0.2, up to 3.9 rad)."""
    max_episode_time: float = 20.0
    """Truncation after this much simulated time, s (``gymnasium.make``'s ``max_episode_steps``
    sets it to ``max_episode_steps * dt``, so that there is one limit)."""
    hold_time: float = 0.0
    """Arrival ends the episode only once the drone has stayed inside the arrival region this
    long, s (rounded up to whole control periods); leaving the region restarts the clock.
    0: the episode ends at the first arrival."""

    # --- reward ----------------------------------------------------------
    power_weight: float = 0.0
    """epsilon of the paper's cost (1 - eps) t_f + eps * int(u1^2 + u2^2) dt."""
    failure_penalty: float = 20.0
    """Subtracted once when the drone fails (by default: the cost of a whole episode)."""
    shaping: float = 0.0
    """Weight of potential-based shaping (0: off): the reward gains ``shaping * (phi_before - phi_after)``
    with ``phi = d + shaping_speed * |v| + shaping_near * log(1 + d / arrival_radius)``, d the
    distance to the target. Potential-based, so the optimal policy is unchanged."""
    shaping_speed: float = 0.0
    """Speed term of the shaping potential, m per m/s: rewards slowing down too."""
    shaping_near: float = 0.0
    """Weight of the log term of the potential, whose slope grows to ``shaping_near / arrival_radius``
    at the target: the last few tenths of a metre pay as much as metres far away."""
    shaping_discount: float = 1.0
    """gamma of the shaping term ``shaping * (phi - gamma * phi')``: set it to the learner's discount
    so that shaping leaves its optimal policy unchanged (Ng et al., 1999). The price: a per-step
    bonus ``(1 - gamma) * phi`` for being far away, which can drown the time cost (see ``train/rl.py``
    for what that did to PPO). With gamma = 1 and a discounting learner, shaping is not exactly
    invariant: it favours early progress, and a speed term taxes accelerating now and refunds braking
    later, discounted."""

    # --- sensing ----------------------------------------------------------
    observation_bias: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    """Constant error added to each observation [x, z, v_x, v_z, theta, q] (the policy's view only;
    arrival, failure and reward use the true state). E.g. a pitch-estimate bias of 0.05 rad:
    ``observation_bias=(0, 0, 0, 0, 0.05, 0)``."""

    # --- domain randomisation ---------------------------------------------
    param_noise: Mapping[str, float] = field(default_factory=dict)
    """Per-episode randomisation: {QuadParams field: relative half-width}, e.g. {"mass": 0.1}
    draws mass uniformly in [0.9 m, 1.1 m] at each reset."""

    def __post_init__(self) -> None:
        owner = "Quad2DConfig"
        if not isinstance(self.params, QuadParams):
            raise ValueError(f"{owner}.params must be a QuadParams, got {type(self.params).__name__}")
        for name in (
            "dt",
            "delay",
            "motor_time_constant",
            "arrival_radius",
            "arrival_speed",
            "max_pitch",
            "max_episode_time",
            "hold_time",
            "power_weight",
            "failure_penalty",
            "shaping",
            "shaping_speed",
            "shaping_near",
            "shaping_discount",
            "throttle_limits",
            "target",
            "initial_box",
            "flight_box",
            "observation_bias",
        ):
            _check_finite(owner, name, getattr(self, name))
        _check_positive(owner, "dt", self.dt)
        if not isinstance(self.substeps, (int, np.integer)) or isinstance(self.substeps, bool) or self.substeps < 1:
            raise ValueError(f"{owner}.substeps must be an integer >= 1, got {self.substeps!r}")
        if self.delay < 0:
            raise ValueError(f"{owner}.delay must be >= 0 s, got {self.delay!r}")
        ratio = self.delay / self.physics_dt
        # float32 inputs (np.float32(0.036)) are off by ~1e-7 relative: tolerate that, not more.
        if abs(ratio - round(ratio)) > 1e-4:
            raise ValueError(
                f"{owner}.delay={self.delay!r} s is not a whole number of physics steps "
                f"(dt / substeps = {self.physics_dt!r} s); change delay or substeps"
            )
        if self.motor_time_constant < 0:
            raise ValueError(f"{owner}.motor_time_constant must be >= 0 s, got {self.motor_time_constant!r}")
        if len(self.throttle_limits) != 2:
            raise ValueError(f"{owner}.throttle_limits must be a pair (low, high), got {self.throttle_limits!r}")
        lo, hi = self.throttle_limits
        if not (0.0 <= lo < hi <= 1.0):
            raise ValueError(f"{owner}.throttle_limits must satisfy 0 <= low < high <= 1, got {self.throttle_limits!r}")
        if self.initial_throttle is not None:
            _check_finite(owner, "initial_throttle", self.initial_throttle)
            if not 0.0 <= self.initial_throttle <= 1.0:
                raise ValueError(f"{owner}.initial_throttle must lie in [0, 1], got {self.initial_throttle!r}")
        if len(self.target) != 2:
            raise ValueError(f"{owner}.target must be (x_t, z_t), got {self.target!r}")
        for name in ("arrival_radius", "arrival_speed", "max_pitch", "max_episode_time"):
            _check_positive(owner, name, getattr(self, name))
        self._check_clocks()
        box = self._checked_boxes()
        if self.hold_time < 0:
            raise ValueError(f"{owner}.hold_time must be >= 0 s, got {self.hold_time!r}")
        if not 0.0 <= self.power_weight <= 1.0:
            raise ValueError(f"{owner}.power_weight (epsilon) must lie in [0, 1], got {self.power_weight!r}")
        if min(self.failure_penalty, self.shaping, self.shaping_speed, self.shaping_near) < 0:
            raise ValueError(f"{owner}.failure_penalty, shaping, shaping_speed and shaping_near must be >= 0")
        if not 0.0 < self.shaping_discount <= 1.0:
            raise ValueError(f"{owner}.shaping_discount must lie in (0, 1], got {self.shaping_discount!r}")
        if len(self.observation_bias) != 6:
            raise ValueError(
                f"{owner}.observation_bias must hold 6 values [x, z, vx, vz, theta, q], got {self.observation_bias!r}"
            )
        self._check_param_noise()
        self._check_drag()
        # Store immutable copies so a frozen config cannot change under the simulator.
        object.__setattr__(self, "throttle_limits", (float(lo), float(hi)))
        object.__setattr__(self, "target", tuple(float(v) for v in self.target))
        object.__setattr__(self, "initial_box", tuple((float(a), float(b)) for a, b in box))
        object.__setattr__(self, "flight_box", tuple(float(v) for v in self.flight_box))
        object.__setattr__(self, "observation_bias", tuple(float(v) for v in self.observation_bias))
        object.__setattr__(self, "param_noise", dict(self.param_noise))

    def _checked_boxes(self) -> np.ndarray:
        """``initial_box`` as a ``(6, 2)`` array, checked: low <= high, positions inside ``flight_box``
        (a positive pair), rates within :attr:`max_start_rates`."""
        owner = "Quad2DConfig"
        box = np.asarray(self.initial_box, dtype=float)
        if box.shape != (6, 2) or np.any(box[:, 0] > box[:, 1]):
            raise ValueError(
                f"{owner}.initial_box must be 6 (low, high) pairs with low <= high, got {self.initial_box!r}"
            )
        if len(self.flight_box) != 2 or min(self.flight_box) <= 0:
            raise ValueError(f"{owner}.flight_box must be two positive half-widths, got {self.flight_box!r}")
        if np.any(np.abs(box[:2]).max(axis=1) > np.asarray(self.flight_box)):
            raise ValueError(f"{owner}.initial_box reaches outside flight_box={self.flight_box!r}")
        fast = np.abs(box[[2, 3, 5]]).max(axis=1) > np.asarray(self.max_start_rates)
        if np.any(fast):
            name = ("vx", "vz", "q")[int(np.argmax(fast))]
            raise ValueError(
                f"{owner}.initial_box draws |{name}| beyond {self.start_rate_rule(name)} (not a physical start)"
            )
        return box

    def _check_param_noise(self) -> None:
        """Each randomised field a QuadParams field, each relative half-width in [0, 1) (a positive draw)."""
        names = {f.name for f in dataclasses.fields(QuadParams)}
        for key, width in dict(self.param_noise).items():
            if key not in names:
                raise ValueError(
                    f"Quad2DConfig.param_noise has unknown QuadParams field {key!r}; known: {sorted(names)}"
                )
            _check_finite("Quad2DConfig", f"param_noise[{key!r}]", width)
            if not 0.0 <= width < 1.0:
                raise ValueError(f"Quad2DConfig.param_noise[{key!r}] must lie in [0, 1), got {width!r}")

    def _check_clocks(self) -> None:
        """Refuse a limit or hold the kernel's int32 step clocks cannot count (it would wrap)."""
        for name, steps in (("max_episode_time", self.max_episode_steps), ("hold_time", self.hold_steps)):
            if steps > MAX_CLOCK_STEPS:
                raise ValueError(
                    f"Quad2DConfig.{name}={getattr(self, name)!r} s is {steps} control periods of dt={self.dt!r} s; "
                    f"the simulator counts them in int32, so it must be at most {MAX_CLOCK_STEPS * self.dt:.6g} s "
                    f"({MAX_CLOCK_STEPS} periods)"
                )

    def _check_drag(self) -> None:
        """Refuse a drag the RK4 step cannot damp (see :data:`RK4_STABILITY`), randomised drag included."""
        widest = self.params.drag * (1.0 + dict(self.param_noise).get("drag", 0.0))
        if widest >= self.max_drag:
            noise = f" with param_noise['drag'] (up to {widest:.6g} 1/s)" if "drag" in self.param_noise else ""
            raise ValueError(
                f"QuadParams.drag={self.params.drag!r} 1/s{noise} is too stiff for RK4 at "
                f"physics_dt={self.physics_dt!r} s: drag * physics_dt must be < {RK4_STABILITY:.4f}, i.e. drag < "
                f"{self.max_drag:.6g} 1/s; raise substeps or lower drag"
            )

    @property
    def max_start_rates(self) -> tuple[float, float, float]:
        """The largest |vx|, |vz| (m/s) and |q| (rad/s) a start may have: ``2 * flight_box / dt`` and
        ``2 * max_pitch / dt``, rates that cross the whole flight box or pitch range within one control
        step. Nothing faster is a physical start; unchecked, 1e200 m/s made an infinite observation."""
        return (2 * self.flight_box[0] / self.dt, 2 * self.flight_box[1] / self.dt, 2 * self.max_pitch / self.dt)

    def start_rate_rule(self, name: str) -> str:
        """The bound of :attr:`max_start_rates` on state ``name`` (``vx``, ``vz`` or ``q``), in words."""
        k = ("vx", "vz", "q").index(name)
        unit, limit = ("rad/s", "2 * max_pitch / dt") if name == "q" else ("m/s", f"2 * flight_box[{k}] / dt")
        return f"{limit} = {self.max_start_rates[k]:g} {unit}"

    @property
    def max_drag(self) -> float:
        """The drag, 1/s, at which the RK4 step stops damping the velocity: ``RK4_STABILITY / physics_dt``."""
        return RK4_STABILITY / self.physics_dt

    @property
    def physics_dt(self) -> float:
        """The RK4 step, s."""
        return self.dt / self.substeps

    @property
    def delay_steps(self) -> int:
        """The delay in physics steps."""
        return int(round(self.delay / self.physics_dt))

    @property
    def max_episode_steps(self) -> int:
        """The step limit: ``max_episode_time`` in control periods."""
        return int(math.ceil(self.max_episode_time / self.dt - 1e-9))

    @property
    def hold_steps(self) -> int:
        """``hold_time`` in control periods (rounded up)."""
        return int(math.ceil(self.hold_time / self.dt - 1e-9))

    @property
    def hover_throttle(self) -> float:
        return self.params.hover_throttle

    def sample_params(self, rng: np.random.Generator) -> QuadParams:
        """The drone for one episode: ``params`` with each ``param_noise`` field scaled uniformly."""
        factors = {k: rng.uniform(1.0 - w, 1.0 + w) for k, w in sorted(self.param_noise.items())}
        return self.params.scaled(**factors)

    @property
    def reset_throttle(self) -> float:
        """The throttle the delay line and motors hold at reset."""
        return self.hover_throttle if self.initial_throttle is None else float(self.initial_throttle)


def make_config(config: Quad2DConfig | None = None, **overrides: Any) -> Quad2DConfig:
    """Build a config from an optional base and keyword overrides.

    Keywords may name a :class:`Quad2DConfig` field or a :class:`QuadParams`
    field (``mass``, ``drag``, ...); anything else raises ``ValueError``.
    """
    base = config if config is not None else Quad2DConfig()
    if not isinstance(base, Quad2DConfig):
        raise ValueError(f"config must be a Quad2DConfig, got {type(base).__name__}")
    cfg_names = {f.name for f in dataclasses.fields(Quad2DConfig)}
    par_names = {f.name for f in dataclasses.fields(QuadParams)}
    cfg_kw = {k: v for k, v in overrides.items() if k in cfg_names}
    par_kw = {k: v for k, v in overrides.items() if k in par_names}
    unknown = set(overrides) - cfg_names - par_names
    if unknown:
        raise ValueError(f"unknown Quad2DTarget-v0 option(s) {sorted(unknown)}; valid: {sorted(cfg_names | par_names)}")
    if par_kw:
        cfg_kw["params"] = dataclasses.replace(cfg_kw.get("params", base.params), **par_kw)
    return dataclasses.replace(base, **cfg_kw) if cfg_kw else base
