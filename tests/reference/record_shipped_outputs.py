"""Record what the shipped networks compute on fixed states, as the reference of test_shipped_outputs.py.

    .venv-modern/bin/python tests/reference/record_shipped_outputs.py

writes ``tests/reference/shipped_outputs.npz``: the states, and for each shipped
network its ``act`` of the whole batch and of each state alone (a policy may
evaluate one state by another path). It was first recorded at commit
7f8138aa3874e58b7a2faff9ef250610cfc4dd6d, with the loaders and evaluators of that
commit (``policies.gcnet.GCNetPolicy``, ``policies.imitation_policy.ImitationPolicy``),
before they shared one evaluator; rerunning it records what the current code computes.
Rerun when a shipped network changes (last: the G&CNet(eps=0.2) of the multi-start labels,
2026-12-22; every other network's outputs were unchanged by the rerun, bit for bit).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
GCNETS = ("gcnet_eps0.2", "gcnet_eps0.5")
IMITATION = ("bc_imitation_eps0.2", "dagger_eps0.2", "dagger_robust_eps0.2", "dagger_delay_eps0.2")


def states() -> np.ndarray:
    """Box states of the evaluation (metres, m/s, rad, rad/s), near-target ones, and far ones that saturate."""
    rng = np.random.default_rng(23)
    box = rng.uniform(-1, 1, size=(40, 6)) * [10, 10, 5, 5, 1.05, 3]
    near = rng.uniform(-1, 1, size=(12, 6)) * [0.05, 0.05, 0.1, 0.1, 0.02, 0.1]
    far = rng.uniform(-1, 1, size=(12, 6)) * [200, 200, 50, 50, 3, 30]
    return np.concatenate([np.zeros((1, 6)), box, near, far])


def main() -> None:
    sys.path.insert(0, str(ROOT))
    from policies.gcnet import GCNetPolicy
    from policies.imitation_policy import ImitationPolicy

    obs = states()
    out: dict[str, np.ndarray] = {"states": obs}
    for names, cls in ((GCNETS, GCNetPolicy), (IMITATION, ImitationPolicy)):
        for name in names:
            policy = cls.load(ROOT / "policies" / "models" / name)
            out[f"{name}/batch"] = policy.act(obs)
            out[f"{name}/one"] = np.stack([policy.act(s) for s in obs])
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    out["commit"] = np.array(commit)
    np.savez(Path(__file__).with_name("shipped_outputs.npz"), **out)


if __name__ == "__main__":
    main()
