"""Loading what ``python -m train.rl`` saves: an SB3 model flown as a :class:`~policies.base.SB3Policy`.

A run folder holds ``model.zip`` (the chosen checkpoint) and ``summary.json``, whose
``algo`` names the algorithm and whose ``obs_norm`` holds the observation scaling the
policy was trained with.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .base import SB3Policy

__all__ = ["ALGOS", "load_rl_policy"]


def _algos() -> dict[str, Any]:
    from stable_baselines3 import PPO, SAC

    return {"ppo": PPO, "sac": SAC}


ALGOS = ("ppo", "sac")
"""The algorithms ``train.rl`` trains and this module loads."""


def algo_class(algo: str) -> Any:
    """The stable-baselines3 class of ``algo`` (one of :data:`ALGOS`)."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {sorted(ALGOS)}, got {algo!r}")
    return _algos()[algo]


def load_rl_policy(out: str | Path, name: str | None = None) -> SB3Policy:
    """The deterministic policy saved by ``python -m train.rl --out out``.

    Raises ``FileNotFoundError`` for a folder without a finished run and ``ValueError``
    for a summary that names an unknown algorithm.
    """
    out = Path(out)
    summary_file = out / "summary.json"
    if not summary_file.is_file() or not (out / "model.zip").is_file():
        raise FileNotFoundError(f"no finished RL run at {out} (expected summary.json and model.zip)")
    summary = json.loads(summary_file.read_text())
    algo = summary.get("algo")
    if algo not in ALGOS:
        raise ValueError(f"{summary_file} names algo {algo!r}; expected one of {sorted(ALGOS)}")
    model = algo_class(algo).load(out / "model.zip", device="cpu")
    norm = summary.get("obs_norm") or {}
    return SB3Policy(model, name or f"{algo.upper()}", action_range=(-1.0, 1.0), **norm)
