"""Waypoint courses of ``Quad2DWaypoints-v0``: plain data, for the environment, the experts and the plots.

A :class:`Course` is a start state and a list of waypoints. Every waypoint but the
last is a gate: a circle of ``radius`` around its position that the drone must fly
through. The last waypoint is a stop: the drone must arrive there at rest and hold,
as in ``Quad2DTarget-v0`` (the arrival region and hold time of the environment's
:class:`~quad2d_env.config.Quad2DConfig`; ``radius`` does not apply to it).

Named courses (:data:`NAMED_COURSES`, :func:`named_course`) are fixed;
:func:`random_course` draws one from a stated distribution, the same course for the
same seed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike

from .config import Quad2DConfig
from .dynamics import hover_state

__all__ = ["NAMED_COURSES", "Course", "named_course", "random_course"]


@dataclass(frozen=True, eq=False)
class Course:
    """A start state and the waypoints to fly through, in order (absolute coordinates, m).

    Attributes:
        name: what the course is called (named courses: their key in :data:`NAMED_COURSES`).
        gates: ``(M, 2)`` float64 waypoint positions ``(x, z)``, M >= 1, read-only. Rows
            ``0 .. M-2`` are gates, passed within ``radius``; row ``M-1`` is the stop.
        radius: the gates' radius, m.
        start: ``(6,)`` float64 absolute start state ``[x, z, vx, vz, theta, q]``, read-only.

    Consecutive waypoints must lie more than ``2 * radius`` apart, so that the gates do
    not overlap and passing one never counts as passing the next.
    """

    name: str
    gates: np.ndarray
    radius: float
    start: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Course.name must be a non-empty string, got {self.name!r}")
        gates = _real_array(self.name, "gates", self.gates)
        if gates.ndim != 2 or gates.shape[1] != 2 or len(gates) < 1 or not np.all(np.isfinite(gates)):
            raise ValueError(
                f"course {self.name!r}: gates must be a finite (M, 2) array of (x, z) "
                f"with M >= 1, got shape {gates.shape}"
            )
        radius_value = _real_array(self.name, "radius", self.radius)
        radius = float(radius_value) if radius_value.ndim == 0 else math.nan  # one number, not a list of one
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"course {self.name!r}: radius must be a finite number > 0 m, got {self.radius!r}")
        start = _real_array(self.name, "start", self.start)
        if start.shape != (6,) or not np.all(np.isfinite(start)):
            raise ValueError(
                f"course {self.name!r}: start must be 6 finite numbers [x, z, vx, vz, theta, q], got {self.start!r}"
            )
        legs = np.linalg.norm(np.diff(gates, axis=0), axis=1)
        if np.any(legs <= 2 * radius):
            k = int(np.argmax(legs <= 2 * radius))
            raise ValueError(
                f"course {self.name!r}: waypoints {k} and {k + 1} are {legs[k]:.3g} m apart, "
                f"not more than 2 * radius = {2 * radius:.3g} m (the gates would overlap)"
            )
        gates.flags.writeable = False
        start.flags.writeable = False
        object.__setattr__(self, "gates", gates)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "radius", radius)

    @property
    def num_waypoints(self) -> int:
        """M: the gates and the final stop."""
        return len(self.gates)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Course):
            return NotImplemented
        return (
            self.name == other.name
            and self.radius == other.radius
            and np.array_equal(self.gates, other.gates)
            and np.array_equal(self.start, other.start)
        )

    # Mutable-looking arrays inside: compare, do not hash. mypy cannot express an unhashable class
    # (python/mypy#4266); typeshed declares list and dict the same way.
    __hash__ = None  # type: ignore[assignment]


def _real_array(name: str, field: str, value: ArrayLike) -> np.ndarray:
    """``value`` as a float64 array, or ``ValueError`` naming the course and the field.

    numpy would drop the imaginary part of complex numbers (with a warning) or raise TypeError;
    a waypoint, radius or start state is a real quantity.
    """
    if np.iscomplexobj(value):
        raise ValueError(f"course {name!r}: {field} must be real, got complex {value!r}")
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"course {name!r}: {field} must be real numbers, got {value!r}") from None


def _named(name: str, start_xz: tuple[float, float], gates: list[tuple[float, float]], radius: float = 0.5) -> Course:
    return Course(name, np.array(gates), radius, hover_state(*start_xz))


# Fixed courses, inside +-10 m of the origin (the paper's initial-position box, well inside the
# default 30 m flight box), each starting at rest: they are the evaluation set, so never change them.
NAMED_COURSES: Mapping[str, Course] = MappingProxyType(
    {
        c.name: c
        for c in (
            # Weave left to right through gates alternating 2 m above and below the line, stop at the end.
            _named("slalom", (-10.0, 0.0), [(-6.0, 2.0), (-2.0, -2.0), (2.0, 2.0), (6.0, -2.0), (10.0, 0.0)]),
            # Climb 13 m over an arc and dive back down to stop at the starting height.
            _named(
                "climb_dive",
                (-9.0, -6.0),
                [(-6.0, -2.0), (-3.0, 4.0), (0.0, 7.0), (3.0, 4.0), (6.0, -2.0), (9.0, -6.0)],
            ),
            # Long horizontal legs with reversals: the drone must turn back at every gate.
            _named("zigzag", (-6.0, -6.0), [(6.0, -3.0), (-6.0, 0.0), (6.0, 3.0), (-6.0, 6.0)]),
        )
    }
)
"""The named courses by name: ``slalom``, ``climb_dive``, ``zigzag`` (read-only)."""


def named_course(name: str) -> Course:
    """The named course ``name``; an unknown name raises ``ValueError`` listing the known ones."""
    try:
        return NAMED_COURSES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown course {name!r}; named courses: {sorted(NAMED_COURSES)}") from None


_Number = TypeVar("_Number", int, float)


def _pair(value: tuple[_Number, _Number], what: str, integer: bool = False) -> tuple[_Number, _Number]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ValueError(f"random_course: {what} must be a pair (low, high), got {value!r}") from None
    if integer and not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in (lo, hi)):
        raise ValueError(f"random_course: {what} must be two integers, got {value!r}")
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise ValueError(f"random_course: {what} must satisfy 0 < low <= high, got {value!r}")
    return lo, hi


def random_course(
    rng_or_seed: np.random.Generator | int,
    *,
    num_waypoints: tuple[int, int] = (3, 6),
    spacing: tuple[float, float] = (3.0, 8.0),
    margin: float = 20.0,
    radius: float = 0.5,
    config: Quad2DConfig | None = None,
    max_tries: int = 1000,
) -> Course:
    """A course drawn from this distribution (the same course for the same seed or generator state):

    - the area: ``flight_box`` around ``target`` of ``config`` (default :class:`Quad2DConfig`)
      shrunk by ``margin`` on every side; by default +-10 m around the origin. Every
      waypoint and the start lie in it, so none is further than ``flight_box`` from the
      next as long as ``margin >= flight_box / 2``;
    - the start: uniform in the area, at rest and level;
    - M, the number of waypoints (gates and the final stop): uniform over the integers of
      ``num_waypoints`` (both ends included);
    - each waypoint after the start: the previous point (the start for the first) plus a
      leg of length uniform in ``spacing`` (m) in a direction uniform in [-pi, pi), redrawn
      (direction and length) until the waypoint lies in the area;
    - gate ``radius`` (m), the same for all gates.

    ``rng_or_seed``: a ``numpy.random.Generator`` (advanced by the draw) or a non-negative
    int seed (``numpy.random.default_rng(seed)``; the course is then named ``random-<seed>``).
    ``max_tries``: draws of each leg before giving up (an integer >= 1).
    """
    if isinstance(max_tries, bool) or not isinstance(max_tries, (int, np.integer)) or max_tries < 1:
        raise ValueError(f"random_course: max_tries must be an integer >= 1 (draws per waypoint), got {max_tries!r}")
    if isinstance(rng_or_seed, np.random.Generator):
        rng, name = rng_or_seed, "random"
    elif isinstance(rng_or_seed, (int, np.integer)) and not isinstance(rng_or_seed, bool) and rng_or_seed >= 0:
        rng, name = np.random.default_rng(int(rng_or_seed)), f"random-{int(rng_or_seed)}"
    else:
        raise ValueError(
            f"random_course: rng_or_seed must be a numpy Generator or a non-negative int, got {rng_or_seed!r}"
        )
    m_lo, m_hi = _pair(num_waypoints, "num_waypoints", integer=True)
    s_lo, s_hi = _pair(spacing, "spacing")
    config = Quad2DConfig() if config is None else config
    half = np.asarray(config.flight_box) - margin
    if not (math.isfinite(margin) and margin >= 0 and np.all(half > 0)):
        raise ValueError(
            f"random_course: margin must be >= 0 m and leave an area inside "
            f"flight_box={config.flight_box}, got {margin!r}"
        )
    if s_hi > 2 * half.min():
        raise ValueError(
            f"random_course: spacing up to {s_hi} m does not fit the area of half-widths "
            f"{half.tolist()} m (flight_box - margin); lower spacing or margin"
        )
    if not s_lo > 2 * radius:
        raise ValueError(
            f"random_course: spacing must exceed 2 * radius = {2 * radius} m so that gates "
            f"do not overlap, got spacing={spacing!r}"
        )
    centre = np.asarray(config.target)
    start = centre + rng.uniform(-half, half)
    count = int(rng.integers(m_lo, m_hi + 1))
    gates = np.empty((count, 2))
    prev = start
    for k in range(count):
        for _ in range(max_tries):
            angle, length = rng.uniform(-math.pi, math.pi), rng.uniform(s_lo, s_hi)
            point = prev + length * np.array([math.cos(angle), math.sin(angle)])
            if np.all(np.abs(point - centre) <= half):
                break
        else:  # unreachable for the checked arguments (a leg along an axis always fits); a guard, not a rule
            raise RuntimeError(f"random_course: no waypoint {k} inside the area after {max_tries} draws")
        gates[k] = prev = point
    return Course(name, gates, radius, hover_state(*start))
