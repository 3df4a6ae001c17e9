import os
import tempfile

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame's "human" window without a screen
os.environ.setdefault("MPLBACKEND", "Agg")
# Expert solves cached by the evaluation go to a throw-away folder, not the repository.
os.environ.setdefault("QUAD2D_CACHE", tempfile.mkdtemp(prefix="quad2d-cache-"))

import quad2d_env  # noqa: E402,F401  (registers the environment)
from quad2d_env import Quad2DConfig  # noqa: E402


@pytest.fixture
def config() -> Quad2DConfig:
    return Quad2DConfig()


@pytest.fixture
def hover(config) -> np.ndarray:
    u = config.hover_throttle
    return np.array([u, u], dtype=np.float32)
