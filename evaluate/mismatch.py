"""Model mismatch: the robustness suite's cases (:data:`ROBUSTNESS_CASES`) and :func:`perturbed`,
which applies one to a configuration (the suite is :func:`evaluate.suites.robustness`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from quad2d_env.config import Quad2DConfig

__all__ = ["ROBUSTNESS_CASES", "perturbed"]

ROBUSTNESS_CASES: dict[str, dict] = {
    # name: QuadParams factors under "scale", other keys are Quad2DConfig fields.
    "nominal": {},
    "mass +5%": {"scale": {"mass": 1.05}},
    "mass -5%": {"scale": {"mass": 0.95}},
    "mass +10%": {"scale": {"mass": 1.10}},
    "thrust -5%": {"scale": {"thrust_min": 0.95, "thrust_max": 0.95}},
    "thrust +5%": {"scale": {"thrust_min": 1.05, "thrust_max": 1.05}},
    "motor lag 20 ms": {"motor_time_constant": 0.02},
    "motor lag 50 ms": {"motor_time_constant": 0.05},
    # The paper blames part of its reality gap on a biased on-board attitude estimate.
    "pitch bias +3 deg": {"observation_bias": (0.0, 0.0, 0.0, 0.0, 0.0524, 0.0)},
    "pitch bias -3 deg": {"observation_bias": (0.0, 0.0, 0.0, 0.0, -0.0524, 0.0)},
    "delay 36 ms": {"delay": 0.036},
    "all: mass +5%, thrust -5%, lag 20 ms, bias +3 deg, delay 18 ms": {
        "scale": {"mass": 1.05, "thrust_min": 0.95, "thrust_max": 0.95},
        "motor_time_constant": 0.02,
        "observation_bias": (0.0, 0.0, 0.0, 0.0, 0.0524, 0.0),
        "delay": 0.018,
    },
}
"""The robustness suite's cases. The errors are small because the drone has little margin:
the rotors' thrust range is a third of their minimum thrust, so the hover throttle is 0.25.
A 10% lighter drone (or 10% more thrust) could not stop climbing even at zero throttle, and
a uniform 10% thrust loss with a heavier drone would leave no throttle to manoeuvre with."""


def perturbed(config: Quad2DConfig, case: Mapping) -> Quad2DConfig:
    """``config`` with a robustness case applied (``{"scale": {...}, **config fields}``)."""
    case = dict(case)
    scale = case.pop("scale", {})
    unknown = set(case) - {f.name for f in dataclasses.fields(Quad2DConfig)}
    if unknown:
        raise ValueError(f"robustness case names unknown Quad2DConfig fields {sorted(unknown)}")
    return dataclasses.replace(config, params=config.params.scaled(**scale), **case)
