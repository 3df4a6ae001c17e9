"""Action rescaling for RL libraries that expect actions in [-1, 1] (Stable-Baselines3's advice).

The environment's actions are the paper's throttles in [0, 1]; these wrappers
present ``a`` in [-1, 1] and send ``u = (a + 1) / 2``, so ``-1`` is zero
throttle and ``+1`` full throttle, exactly.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["SymmetricActions", "to_throttle", "to_symmetric"]


def to_throttle(action: np.ndarray) -> np.ndarray:
    """[-1, 1] -> [0, 1] throttles."""
    return (np.asarray(action, dtype=np.float64) + 1.0) * 0.5


def to_symmetric(throttle: np.ndarray) -> np.ndarray:
    """[0, 1] throttles -> [-1, 1]."""
    return np.asarray(throttle, dtype=np.float64) * 2.0 - 1.0


class SymmetricActions(gym.ActionWrapper):
    """``Box(-1, 1, (2,))`` actions for ``Quad2DTarget-v0`` (or any env with [0, 1] throttles)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        box = env.action_space
        if not (isinstance(box, spaces.Box) and np.all(box.low == 0.0) and np.all(box.high == 1.0)):
            raise ValueError(f"SymmetricActions expects a Box(0, 1) action space, got {box}")
        self.action_space = spaces.Box(-1.0, 1.0, shape=box.shape, dtype=np.float32)

    def action(self, action: np.ndarray) -> np.ndarray:
        return to_throttle(action)
