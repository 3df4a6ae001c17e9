"""Record lag-free flights of the native kernel, as the reference of test_integrator.py.

    .venv-modern/bin/python tests/reference/record_lag_free_flights.py

writes ``tests/reference/lag_free_flights.npz``: the states of open-loop flights without motor
lag (``motor_time_constant = 0``), which must stay bit-identical when the motor-lag integrator
changes; :func:`flights` draws what is flown from fixed seeds, so the file holds only states. The stored file was recorded at the commit it names (``commit``), before
the motor lag was integrated in closed form, with the in-tree build of the kernel
(``pip install -e .``: ``-march=native``, so FMA and vector sin/cos of that machine; a
portable build, or another CPU, may differ in the last bit). Rerunning it records what the
current code computes.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
# Each case: (name, config overrides, drones, control steps, every how many steps a state is kept).
# 1 drone: the single environment's path; 263: more than one SIMD block (256) and a partial
# last vector (the batch path).
CASES: tuple[tuple[str, dict, int, int, int], ...] = (
    ("default", {}, 1, 300, 1),
    ("delay_drag", {"delay": 0.018, "drag": 0.3}, 1, 300, 1),
    ("batch", {"delay": 0.006, "mass": 0.45, "throttle_limits": (0.05, 0.95)}, 263, 100, 10),
)


def flights() -> dict[str, np.ndarray]:
    """The states of each case after every ``keep``-th control step, ``(steps // keep, n, 6)``."""
    sys.path.insert(0, str(ROOT))
    from quad2d_env import Simulator, make_config

    out: dict[str, np.ndarray] = {}
    for k, (name, overrides, n, steps, keep) in enumerate(CASES):
        rng = np.random.default_rng(100 + k)
        cfg = make_config(flight_box=(1e3, 1e3), max_pitch=1e3, **overrides)
        starts = rng.uniform(-1, 1, (n, 6)) * [10, 10, 5, 5, 1, 0.01]
        targets = rng.uniform(-3, 3, (n, 2))
        actions = rng.uniform(-0.2, 1.2, (steps, n, 2))
        sim = Simulator(cfg, n)
        sim.reset(slice(None), starts, targets)
        states = []
        for j in range(steps):
            sim.step(np.ascontiguousarray(actions[j]))
            if (j + 1) % keep == 0:
                states.append(sim.states)
        out[name] = np.array(states)
    return out


def main() -> None:
    out: dict[str, Any] = dict(flights())  # Any: numpy's savez stub would match a value to allow_pickle
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    out["commit"] = np.array(commit)
    np.savez_compressed(Path(__file__).with_name("lag_free_flights.npz"), **out)


if __name__ == "__main__":
    main()
