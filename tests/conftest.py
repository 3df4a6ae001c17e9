import importlib.util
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

# tests/test_imitation.py needs the imitation install (imitation 1.0.1 pins gymnasium 0.29 and
# SB3 2.2.1); the modern install cannot import it, so it is not collected there (rather than
# skipped). scripts/test.sh runs the suite in both installs, so it always runs once.
collect_ignore = [] if importlib.util.find_spec("imitation") is not None else ["test_imitation.py"]
if collect_ignore and os.environ.get("QUAD2D_FLAVOUR") == "imitation":
    raise RuntimeError("the imitation install cannot import imitation: its tests would not run")


@pytest.fixture
def config() -> Quad2DConfig:
    return Quad2DConfig()


@pytest.fixture
def hover(config) -> np.ndarray:
    u = config.hover_throttle
    return np.array([u, u], dtype=np.float32)
