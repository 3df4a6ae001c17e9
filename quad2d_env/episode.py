"""The episode of ``Quad2DTarget-v0``, written once for every view of it.

:class:`Episodes` runs N episodes in one :class:`~quad2d_env.simulator.Simulator`.
The native kernel keeps the clocks (steps, first arrival, the hold clock) and
sets the terminated and truncated flags; this class owns what is left: the
reset-option rules, per-episode seeded sampling of the starting state and of
randomised parameters, and same-step autoreset. The single environment
(N = 1), the Gymnasium vector environment, the SB3 ``VecEnv`` and
:func:`evaluate.rollout.fly_batch` are thin views of it, so they agree on
every flag and every draw.

Seeding: episode stream ``i`` draws from its own generator, made as Gymnasium
makes ``Env.np_random``; the vector views give stream i the seed ``s + i``, so
environment i of a vector seeded with ``s`` flies the episodes of a single
environment reset with seed ``s + i``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from .config import Quad2DConfig, QuadParams
from .simulator import Simulator

__all__ = [
    "Episodes",
    "DroneView",
    "observation_space",
    "action_space",
    "parse_reset_options",
    "seed_list",
    "check_actions",
    "too_fast",
]


def observation_space() -> spaces.Box:
    """One drone's observation: the state relative to the target."""
    return spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32)


def action_space(symmetric: bool = False) -> spaces.Box:
    """One drone's throttles (``symmetric``: SB3's preferred [-1, 1], mapped by (a + 1) / 2)."""
    return spaces.Box(-1.0 if symmetric else 0.0, 1.0, shape=(2,), dtype=np.float32)


def seed_list(seed: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    """Per-environment seeds, Gymnasium's convention: an int s gives s + i, a list gives its items."""
    if seed is None:
        return [None] * n
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(n)]
    if isinstance(seed, bool):
        raise TypeError(f"seed must be an int, a list of {n} seeds or None, got {seed!r}")
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must be an int or a list of {n} seeds (one per environment), got {len(seeds)}")
    for s in seeds:
        if s is not None and (isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0):
            raise ValueError(f"every seed must be a non-negative integer or None, got {s!r}")
    return [None if s is None else int(s) for s in seeds]


def _rows(value: Any, name: str, width: int, n: int, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float) if value is not None else None
    if arr is None or np.iscomplexobj(value) or arr.shape not in ((width,), (n, width)) or not np.all(np.isfinite(arr)):
        shape = f"({width},)" + (f" or ({n}, {width})" if n > 1 else "")
        raise ValueError(f"reset option {name!r} must be {width} finite numbers {what}, shape {shape}; got {value!r}")
    return np.broadcast_to(arr, (n, width)).copy()


def too_fast(states: np.ndarray, config: Quad2DConfig) -> str | None:
    """What is wrong with the fastest of ``states`` (``(k, 6)``) beyond :attr:`Quad2DConfig.max_start_rates`
    (e.g. ``"|vx| = 1e+200 m/s exceeds 2 * flight_box[0] / dt = 6000 m/s"``), or None when none is."""
    rates = np.abs(states[:, [2, 3, 5]]).max(axis=0)
    over = rates > np.asarray(config.max_start_rates)
    if not over.any():
        return None
    k = int(np.argmax(over))
    name, unit = ("vx", "vz", "q")[k], "rad/s" if k == 2 else "m/s"
    return f"|{name}| = {rates[k]:g} {unit} exceeds {config.start_rate_rule(name)}"


def parse_reset_options(
    options: Mapping | None, config: Quad2DConfig, n: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The one rule for ``reset(options=...)``: ``state`` (absolute) and/or ``target``, per drone or shared.

    ``target`` alone draws the relative state from the box around it. A state
    that would fail at once (outside ``flight_box`` around its target, or pitch
    beyond ``max_pitch``) is refused, and so is one faster than ``config.max_start_rates``. Returns (states, targets), each None when absent.
    """
    options = {} if options is None else dict(options)
    unknown = set(options) - {"state", "target"}
    if unknown:
        raise ValueError(f"reset options may hold 'state' and 'target', got unknown {sorted(unknown)}")
    targets = _rows(options["target"], "target", 2, n, "(x_t, z_t)") if "target" in options else None
    states = _rows(options["state"], "state", 6, n, "[x, z, vx, vz, theta, q]") if "state" in options else None
    if states is not None:
        tg = targets if targets is not None else np.broadcast_to(np.asarray(config.target), (n, 2))
        rel = np.abs(states[:, :2] - tg)
        if np.any(rel > np.asarray(config.flight_box)):
            raise ValueError(
                f"reset option 'state' puts the drone outside flight_box={config.flight_box} around "
                f"its target (|x - x_t|, |z - z_t| up to {rel.max(axis=0).round(3).tolist()})"
            )
        if np.any(np.abs(states[:, 4]) > config.max_pitch):
            raise ValueError(
                f"reset option 'state' has |theta| > max_pitch={config.max_pitch:g} rad "
                f"(got {np.abs(states[:, 4]).max():g}); wrap theta into [-pi, pi]"
            )
        fast = too_fast(states, config)
        if fast is not None:  # the observation would overflow float32, or the drone cross the box in a step
            raise ValueError(f"reset option 'state' is not a physical start: {fast}")
    return states, targets


def check_actions(actions: Any, n: int) -> np.ndarray:
    """``actions`` as a float array of shape (n, 2) ((2,) also when n = 1); anything else is refused."""
    arr = actions if isinstance(actions, np.ndarray) else np.asarray(actions)
    ok = arr.shape == (n, 2) or (n == 1 and arr.shape == (2,))
    if not ok or arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        want = "(2,)" if n == 1 else f"({n}, 2)"
        raise ValueError(f"action must be real throttles of shape {want}, got shape {arr.shape} dtype {arr.dtype}")
    if arr.dtype != np.float32 and arr.dtype != np.float64:
        arr = arr.astype(np.float64)
    return np.ascontiguousarray(arr)


class Episodes:
    """N episodes of the task stepped together: the one owner of the episode logic.

    Args:
        config: the environment configuration.
        num_envs: number of drones.
        autoreset: reset finished drones in the step that ended their episode
            (same-step autoreset, as SB3 and Gymnasium's ``SAME_STEP`` do).
        max_steps: the step limit, ``config.max_episode_steps`` by default.
    """

    def __init__(
        self, config: Quad2DConfig, num_envs: int, autoreset: bool = False, max_steps: int | None = None
    ) -> None:
        self.config = config
        self.sim = Simulator(config, num_envs, max_steps=max_steps)
        self.num_envs = n = self.sim.num_envs
        self.autoreset = autoreset
        self.rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n)]
        self._box = np.asarray(config.initial_box)
        self._lo = self._box[:, 0].astype(float)
        self._span = self._box[:, 1] - self._box[:, 0]
        self._target = np.asarray(config.target, dtype=float)
        self._target_rows = np.tile(self._target, (n, 1))  # contiguous (k, 2) slices for resets
        self._all = np.arange(n)
        self._kernel_step = self.sim.advance

    # -- seeding and reset -------------------------------------------------
    def seed(self, seeds: Sequence[int | None]) -> None:
        """Give stream i the generator of ``seeds[i]`` (None: fresh entropy)."""
        if len(seeds) != self.num_envs:
            raise ValueError(f"need {self.num_envs} seeds, got {len(seeds)}")
        self.rngs = [seeding.np_random(s)[0] for s in seeds]

    def reset(
        self, idx: np.ndarray | None = None, states: np.ndarray | None = None, targets: np.ndarray | None = None
    ) -> None:
        """Start new episodes for drones ``idx`` (all by default); random states unless given."""
        idx = self._all if idx is None else np.asarray(idx)
        k = len(idx)
        if k == 0:
            return
        targets = self._target_rows[:k] if targets is None else np.asarray(targets, float)
        if states is None:
            states, params = self._draw(idx, targets)
        else:
            params = [self.config.sample_params(self.rngs[i]) for i in idx] if self.config.param_noise else None
        self.sim.reset(idx, states, targets, params)

    def _draw(self, idx: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, list[QuadParams] | None]:
        """Starting states (absolute, around ``targets``) and parameters of drones ``idx``, from their streams."""
        params: list[QuadParams] | None = [] if self.config.param_noise else None
        # lo + span * U is exactly what Generator.uniform(lo, hi) computes (same draws,
        # same rounding), without its argument handling: this loop is the per-reset cost.
        states = np.empty((len(idx), 6))
        rngs = self.rngs
        for j, i in enumerate(idx.tolist()):
            rng = rngs[i]
            states[j] = rng.random(6)
            if params is not None:
                params.append(self.config.sample_params(rng))
        states *= self._span
        states += self._lo
        states[:, :2] += targets
        return states, params

    def _autoreset(self, idx: np.ndarray) -> None:
        """reset(idx) for the drones a step finished: idx is int64 and every array is already
        what the kernel takes, so without parameter noise it goes to the kernel directly."""
        targets = self._target_rows[: len(idx)]
        states, params = self._draw(idx, targets)
        if params is None:
            self.sim.place(idx, states, targets)
        else:
            self.sim.reset(idx, states, targets, params)

    # -- stepping ------------------------------------------------------------
    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """One control period for every drone.

        Returns (obs, reward, terminated, truncated, info). ``info`` holds per-drone
        arrays of the step just taken, before any autoreset: ``t``, ``arrived``,
        ``failed``, ``held``, ``arrival_time`` (nan before the first arrival) and
        ``hold`` (seconds inside the region since entering it). With autoreset,
        ``final_obs`` and ``final_state`` hold the last observation and absolute
        state of the episodes that ended (zero rows elsewhere) and ``done`` their mask.
        """
        sim = self.sim
        try:  # the kernel checks shape, dtype and contiguity; anything else is converted or refused
            ndone = self._kernel_step(actions)
        except TypeError:
            ndone = self._kernel_step(check_actions(actions, self.num_envs))
        # Fresh arrays every step: nothing returned aliases a buffer the next step overwrites. One
        # copy per outcome block; its rows are the arrays returned (indexed: unpacking an array
        # iterates it, several times slower). The blocks are copied before any autoreset clears them.
        f = sim.outcome_float.copy()
        reward, t, arrival_time, hold = f[0], f[1], f[2], f[3]
        b = sim.outcome_bool.copy()
        terminated, truncated, arrived, failed, held, done = b[0], b[1], b[2], b[3], b[4], b[5]
        info = {"t": t, "arrived": arrived, "failed": failed, "held": held, "arrival_time": arrival_time, "hold": hold}
        if self.autoreset:
            if ndone:
                idx = done.nonzero()[0]
                final_obs = np.zeros((self.num_envs, 6), dtype=np.float32)
                final_obs[idx] = sim.obs[idx]
                final_state = np.zeros((self.num_envs, 6))
                final_state[idx] = sim.states_of(idx)
                info["final_obs"], info["final_state"] = final_obs, final_state
                self._autoreset(idx)  # the kernel's obs of these drones is now their next episode's
            info["done"] = done
        return sim.obs.copy(), reward, terminated, truncated, info

    def outcome(self) -> dict[str, np.ndarray]:
        """The per-drone flags and clocks of the last step (see :meth:`step`), copied."""
        f, b = self.sim.outcome_float.copy(), self.sim.outcome_bool.copy()
        t, arrival_time, hold, arrived, failed, held = f[1], f[2], f[3], b[2], b[3], b[4]
        return {"t": t, "arrived": arrived, "failed": failed, "held": held, "arrival_time": arrival_time, "hold": hold}

    def view(self, i: int) -> DroneView:
        """Drone i as an object with the single environment's read-only attributes."""
        return DroneView(self, i)


class DroneView:
    """One drone of an :class:`Episodes` batch: what ``get_attr`` / ``env_method`` reach per environment."""

    def __init__(self, episodes: Episodes, index: int) -> None:
        self._e, self._i = episodes, index
        self.config = episodes.config

    @property
    def params(self) -> QuadParams:
        return self._e.sim.params[self._i]

    @property
    def state(self) -> np.ndarray:
        return self._e.sim.states_of([self._i])[0]

    @property
    def target(self) -> np.ndarray:
        return self._e.sim.targets[self._i]

    @property
    def t(self) -> float:
        return float(self._e.sim.steps[self._i] * self.config.dt)

    @property
    def np_random(self) -> np.random.Generator:
        return self._e.rngs[self._i]

    def pending_commands(self) -> np.ndarray:
        return self._e.sim.pending_commands(self._i)[0]
