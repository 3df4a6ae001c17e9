"""What an expert dataset holds: its spec, the seeded draws of each trajectory, the shards' columns.

:class:`DatasetSpec` is everything that determines a dataset's content (the manifest
records it, and its :meth:`~DatasetSpec.content_key` names the dataset). Trajectory
``i``'s initial state and final velocity come from ``(seed, i)`` alone, on streams of
their own, so they do not depend on which worker solves it or when.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from quad2d_env.config import PAPER_INITIAL_BOX, Quad2DConfig, QuadParams
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES

from .multistart import DEFAULT_AGREE, DEFAULT_MIN_STARTS, DEFAULT_STARTS, parse_starts
from .quadrotor_ocp import DEFAULT_TF_BOUNDS, OCP_VERSION, Tolerance

__all__ = [
    "FORMAT",
    "DatasetSpec",
    "final_velocity",
    "initial_state",
    "data_columns",
    "DATA_COLUMNS",
    "FAILURE_COLUMNS",
    "FINAL_VELOCITY_COLUMNS",
    "START_COLUMNS",
]

FORMAT = "quad2d-expert-dataset/1"

_DATA_STREAM, _LIBRARY_STREAM = 0, 1
_FINAL_VELOCITY_STREAM = 3  # 2 is split_ids' permutation


@dataclass(frozen=True)
class DatasetSpec:
    """Everything that determines a dataset's content (the manifest records it)."""

    n: int
    eps: float
    seed: int = 0
    K: int = 81
    shard_size: int = 256
    box: tuple[tuple[float, float], ...] = PAPER_INITIAL_BOX
    tf_bounds: tuple[float, float] = DEFAULT_TF_BOUNDS
    library_size: int = 4096
    params: QuadParams = field(default_factory=QuadParams)
    tolerance: Tolerance = field(default_factory=Tolerance)
    final_speed: tuple[float, float] | None = None
    """Final speed range ``(min, max)``, m/s (a single number is ``(0, max)``); None: at rest."""
    free_attitude: bool = False
    """Leave the final pitch and rate free."""
    starts: tuple[str, ...] = DEFAULT_STARTS
    """The starts every problem is solved from, the cheapest verified kept (:mod:`expert.multistart`)."""
    agree: float | None = DEFAULT_AGREE
    """Stop once two verified starts agree within this relative J (None: try every start)."""
    min_starts: int = DEFAULT_MIN_STARTS
    """Starts always run before the early stop."""

    def __post_init__(self) -> None:
        for name in ("n", "seed", "K", "shard_size", "library_size", "min_starts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"{name} must be an integer, got {v!r}")
        if self.n < 1:
            raise ValueError(f"n must be >= 1, got {self.n}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.K < 3:
            raise ValueError(f"K must be >= 3, got {self.K}")
        if self.shard_size < 1 or self.library_size < 0:
            raise ValueError("shard_size must be >= 1 and library_size >= 0")
        if self.min_starts < 1:
            raise ValueError(f"min_starts must be >= 1, got {self.min_starts}")
        eps = float(self.eps)
        if not (0.0 <= eps <= 1.0):
            raise ValueError(f"eps must lie in [0, 1], got {self.eps!r}")
        lo, hi = (float(v) for v in self.tf_bounds)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"tf_bounds must satisfy 0 < tf_min <= tf_max < inf, got {self.tf_bounds!r}")
        # Validates the box (6 finite pairs, low <= high) with the environment's own rules.
        cfg = Quad2DConfig(params=self.params, initial_box=self.box, flight_box=(1e9, 1e9))
        object.__setattr__(self, "final_speed", _check_final_speed(self.final_speed))
        if not isinstance(self.free_attitude, (bool, np.bool_)):
            raise ValueError(f"free_attitude must be True or False, got {self.free_attitude!r}")
        object.__setattr__(self, "free_attitude", bool(self.free_attitude))
        object.__setattr__(self, "starts", parse_starts(self.starts))
        object.__setattr__(self, "agree", _check_agree(self.agree))
        object.__setattr__(self, "eps", eps)
        object.__setattr__(self, "box", cfg.initial_box)
        object.__setattr__(self, "tf_bounds", (lo, hi))

    @property
    def library_n(self) -> int:
        """Library problems actually solved: ``library_size``, but never more than ``n``."""
        return min(self.library_size, self.n)

    @property
    def n_shards(self) -> int:
        return math.ceil(self.n / self.shard_size)

    def shard_ids(self, shard: int) -> np.ndarray:
        return np.arange(shard * self.shard_size, min((shard + 1) * self.shard_size, self.n))

    def config(self) -> Quad2DConfig:
        """The environment configuration whose simulator verifies every solution."""
        return Quad2DConfig(params=self.params, initial_box=self.box, flight_box=(1e9, 1e9))

    def to_json(self) -> dict:
        d = {
            "n": self.n,
            "eps": self.eps,
            "seed": self.seed,
            "K": self.K,
            "shard_size": self.shard_size,
            "box": [list(b) for b in self.box],
            "tf_bounds": list(self.tf_bounds),
            "library_size": self.library_size,
            "params": dataclasses.asdict(self.params),
            "tolerance": dataclasses.asdict(self.tolerance),
            # What solves each problem: a dataset of another expert version or other starts is another dataset.
            "ocp_version": OCP_VERSION,
            "starts": list(self.starts),
            "agree": self.agree,
            "min_starts": self.min_starts,
        }
        # Only when set: a dataset at rest keeps the spec (and content key) it had before these options.
        if self.final_speed is not None:
            d["final_speed"] = list(self.final_speed)
        if self.free_attitude:
            d["free_attitude"] = True
        return d

    @classmethod
    def from_json(cls, d: dict) -> DatasetSpec:
        fs = d.get("final_speed")
        return cls(
            n=d["n"],
            eps=d["eps"],
            seed=d["seed"],
            K=d["K"],
            shard_size=d["shard_size"],
            box=tuple(tuple(b) for b in d["box"]),
            tf_bounds=tuple(d["tf_bounds"]),
            library_size=d["library_size"],
            params=QuadParams(**d["params"]),
            tolerance=Tolerance(**d["tolerance"]),
            final_speed=None if fs is None else tuple(fs),
            free_attitude=bool(d.get("free_attitude", False)),
            # A manifest from before multi-start (OCP version 1) was solved from the nearest neighbour alone.
            starts=tuple(d.get("starts", _LEGACY_STARTS)),
            agree=d.get("agree") if "starts" in d else None,
            min_starts=d.get("min_starts", DEFAULT_MIN_STARTS if "starts" in d else 1),
        )

    @property
    def has_final_velocity(self) -> bool:
        """Whether trajectories end at a sampled velocity (the shards then have ``vx_f``, ``vz_f``)."""
        return self.final_speed is not None

    def content_key(self) -> str:
        """A hash of the whole spec: a directory holds exactly one dataset."""
        d = self.to_json()
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


_LEGACY_STARTS = ("nearest",)


def _check_agree(value: Any) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v >= 0) or isinstance(value, bool):
        raise ValueError(f"agree must be None (try every start) or a finite relative J >= 0, got {value!r}")
    return v


def _check_final_speed(value: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        arr = np.array([np.nan])
    if arr.size == 1:
        arr = np.array([0.0, arr[0]])
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or arr[0] < 0 or arr[0] > arr[1]:
        raise ValueError(f"final_speed must be MAX or (MIN, MAX) with 0 <= MIN <= MAX finite, m/s, got {value!r}")
    return float(arr[0]), float(arr[1])


def final_velocity(seed: int, traj_id: int, speed: Sequence[float], stream: int = _DATA_STREAM) -> np.ndarray:
    """The final velocity ``(vx_f, vz_f)`` of trajectory ``traj_id``, from ``(seed, id)`` alone.

    Speed uniform in ``speed = (min, max)``, direction uniform in [0, 2 pi) from +x towards +z.
    """
    rng = np.random.default_rng(
        np.random.SeedSequence(int(seed), spawn_key=(_FINAL_VELOCITY_STREAM, int(stream), int(traj_id)))
    )
    v = rng.uniform(float(speed[0]), float(speed[1]))
    a = rng.uniform(0.0, 2 * math.pi)
    return np.array([v * math.cos(a), v * math.sin(a)])


def _final_velocities(
    spec: DatasetSpec, ids: Sequence[int] | np.ndarray, stream: int = _DATA_STREAM
) -> np.ndarray | None:
    if spec.final_speed is None:
        return None
    return np.stack([final_velocity(spec.seed, i, spec.final_speed, stream) for i in ids]).reshape(-1, 2)


def initial_state(
    seed: int, traj_id: int, box: Sequence[Sequence[float]] = PAPER_INITIAL_BOX, stream: int = _DATA_STREAM
) -> np.ndarray:
    """The initial state of trajectory ``traj_id``: uniform in ``box``, from ``(seed, id)`` alone."""
    b = np.asarray(box, dtype=float)
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(stream), int(traj_id))))
    return rng.uniform(b[:, 0], b[:, 1])


DATA_COLUMNS = [
    "traj_id",
    "node",
    "t",
    *STATE_NAMES,
    *CONTROL_NAMES,
    "tf",
    "eps",
    "cost",
    "status",
    "rung",
    "iterations",
]
START_COLUMNS = ["start", "cost_spread", "starts_run", "starts_failed"]
"""After :data:`DATA_COLUMNS`: the winning start, the relative spread of J over the verified starts,
how many starts were run (fewer than apply: the early stop) and how many of them failed."""
FAILURE_COLUMNS = ["traj_id", *(f"{n}0" for n in STATE_NAMES), "eps", "cause", "status", "attempts", "rungs"]
FINAL_VELOCITY_COLUMNS = ["vx_f", "vz_f"]


def data_columns(spec: DatasetSpec) -> list[str]:
    """The columns of ``spec``'s data shards: :data:`DATA_COLUMNS`, ``vx_f, vz_f`` if it has them, :data:`START_COLUMNS`."""
    return DATA_COLUMNS + (FINAL_VELOCITY_COLUMNS if spec.has_final_velocity else []) + START_COLUMNS


def _failure_columns(spec: DatasetSpec) -> list[str]:
    return FAILURE_COLUMNS + FINAL_VELOCITY_COLUMNS if spec.has_final_velocity else FAILURE_COLUMNS


def _empty_data(columns: list[str] = DATA_COLUMNS) -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=t) for c, t in _dtypes(columns).items()})


def _dtypes(cols: list[str]) -> dict[str, str]:
    ints = {"traj_id": "int64", "node": "int32", "iterations": "int32", "attempts": "int32"}
    ints.update(starts_run="int32", starts_failed="int32")
    strs = {"status", "rung", "cause", "rungs", "start"}
    return {c: ints.get(c, "object" if c in strs else "float64") for c in cols}
