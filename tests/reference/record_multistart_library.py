"""Record tests/reference/multistart_library.npz: a library that leads the single start astray (issue 31).

    .venv-modern/bin/python tests/reference/record_multistart_library.py

The issue's two reproductions (eps 0.2): from these starts the nearest library neighbour of
the issue's dataset led IPOPT to a slower local optimum (3.611 s and 4.014 s) where a cold
solve finds 3.012 s and 3.431 s. That library is not at hand, so this script finds such a
neighbour the way it arises: it solves 64 box starts of the dataset's library stream (seed 0,
cold), then tries the tails of their trajectories from a sweep of nodes, in a fixed order, as
warm starts of each reproduction, until one lands (verified) on an optimum at least 0.3 s
slower than the cold solve. Each slower solution, a trajectory from the reproduction's own
start, is one trajectory of the recorded library: its nearest neighbour is then exactly that
slower optimum, as the issue's was.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from expert.dataset_spec import _LIBRARY_STREAM, initial_state  # noqa: E402
from expert.quadrotor_ocp import get_ocp, solve_one, verify  # noqa: E402
from expert.warmstart import SolutionLibrary, Trajectory, tail_guess  # noqa: E402

REPRODUCTIONS = ([1.101, 6.292, 2.055, 3.032, -0.008, 0.008], [4.988, 9.144, 3.181, 4.411, 0.286, 0.005])
EPS, K, SLOWER = 0.2, 81, 0.3
OUT = Path(__file__).with_name("multistart_library.npz")


def slower_optimum(x0: np.ndarray, sources: list[Trajectory]) -> Trajectory:
    """The first tail (trajectory by trajectory, node 0, 4, 8, ...) that IPOPT takes to a slower verified optimum."""
    ocp = get_ocp(K=K)
    fast = solve_one(x0, EPS, K, starts="cold").tf
    for j, tr in enumerate(sources):
        for m in range(0, tr.K - 10, 4):
            sol = ocp.solve(x0, EPS, guess=tail_guess(tr, tr.tf * m / (tr.K - 1), x0, K))
            if sol.success and sol.tf > fast + SLOWER and verify(sol).ok:
                print(f"{x0.tolist()}: cold {fast:.3f} s; the tail of source {j} from node {m}: {sol.tf:.3f} s")
                return Trajectory.from_solution(sol)
    raise RuntimeError(f"no tail of the sources leads {x0.tolist()} to an optimum {SLOWER} s slower")


def main() -> None:
    sources = []
    for j in range(64):
        r = solve_one(initial_state(0, j, stream=_LIBRARY_STREAM), EPS, K, starts="cold")
        if r.success:
            sources.append(Trajectory.from_solution(r.solution))
    library = SolutionLibrary([slower_optimum(np.array(x0), sources) for x0 in REPRODUCTIONS], EPS)
    library.save(OUT)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
