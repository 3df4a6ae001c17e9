"""Which goal-conditioned G&CNet to ship: candidates flown on validation courses.

    python benchmarks/compare_course_nets.py NAME=PATH [NAME=PATH ...] [--seed 1000] [--n 20] [--workers 2]

Each candidate (a G&CNet of 8 inputs, ``PATH.safetensors`` + ``PATH.json``) flies
``random_course(seed + i)``, ``i < --n``, at 0 and 18 ms of delay, as
:class:`~policies.waypoint_policy.WaypointPolicy` with the multi-phase expert's pass
velocities and points (planned within :data:`evaluate.registry.PLAN_RADIUS`) and with
the closed-form pass velocities; the shipped G&CNet flown gate to gate is the reference.
The default seeds 1000-1019 are validation courses: the leaderboard's course suite flies
the named courses and seeds 0-199, so choosing here does not fit the table that reports
the result. ``--named`` adds the named courses (to look at, not to choose on).

Per candidate, planner, delay and kind: completion %, mean and largest gap to the
multi-phase optimum, % of courses faster than DiffG&C (:func:`evaluate.course_suite.course_summary`),
printed and written to ``outputs/compare_course_nets.csv``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> pd.DataFrame:
    from evaluate.course_suite import course_suite, course_summary
    from evaluate.registry import PLAN_RADIUS, course_factories
    from expert.course_policy import expert_planner
    from policies.gcnet import GCNetPolicy
    from policies.waypoint_policy import ClosedFormPassVelocities, WaypointPolicy
    from quad2d_env.config import Quad2DConfig

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("candidates", nargs="+", metavar="NAME=PATH")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--n", type=int, default=20)
    parser.add_argument("--named", action="store_true", help="also fly the named courses")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "compare_course_nets.csv")
    args = parser.parse_args(argv)
    if any("=" not in c for c in args.candidates):
        parser.error(f"candidates must be NAME=PATH, got {args.candidates}")
    planner = expert_planner(0.2, plan_radius=PLAN_RADIUS)  # shared: each course is solved once
    factories = {}
    for item in args.candidates:
        name, path = item.split("=", 1)
        network = GCNetPolicy.load(path, name)
        if network.config.inputs != 8:
            parser.error(f"{name}: {path} is not a goal-conditioned G&CNet (inputs {network.config.inputs}, not 8)")
        factories[f"{name} + expert"] = lambda cfg, n=network: WaypointPolicy(n, planner, dt=cfg.dt)
        factories[f"{name} + closed form"] = lambda cfg, n=network: WaypointPolicy(
            n, lambda c: ClosedFormPassVelocities(c, cfg.params), dt=cfg.dt
        )
    reference = "G&CNet(eps=0.2), gate to gate"
    factories[reference] = course_factories()[reference]
    rows = course_suite(
        factories, Quad2DConfig(), n_random=args.n, seed=args.seed, named=args.named, workers=args.workers
    )
    summary = course_summary(rows)
    summary.insert(summary.columns.get_loc("delay"), "delay_ms", (1000 * summary.pop("delay")).round(1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    summary.to_csv(args.out, index=False)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(summary.to_string(index=False, float_format=lambda v: f"{v:.1f}"))
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
