"""DAgger on courses for the goal-conditioned G&CNet: label the states it flies through (issue 24).

    python -m train.course_dagger --model data/models/goal_c --courses 100 --seed 30000 \\
        --states 600 --eps 0.2 --plan-radius 0.3 --out data/course_dagger_r1
    python -m train.bc --data data/course_eps0.2 data/course_dagger_r1 ... --goal --init data/models/goal_c ...

Behaviour cloning on optimal courses (:mod:`expert.course_data`) sees only states on
them; flown, the network drifts off and is asked about states it never saw. One round
here:

1. flies the network as :class:`~policies.waypoint_policy.WaypointPolicy` with the
   multi-phase expert's pass velocities and points (planned within ``--plan-radius``)
   over ``random_course(seed + i)``, ``i < --courses``, half the courses at each of
   ``--delays`` (seeds apart from every evaluation seed: the suite's 0-199, the
   validation 1000-1019), and writes each flight's outcome to ``OUT/flights.csv``;
2. draws ``--states`` of the visited states (every ``--every``-th control step of the
   live flights, uniformly, seeded) to ``OUT/starts.parquet``: the course, the waypoint
   in force and the absolute state;
3. solves the rest of each course from each drawn state with the multi-phase expert
   (:func:`expert.course_data.make_course_data` with those starts): ``OUT`` is then a
   course dataset whose rows are the optimal way on from where the network went, for
   ``train.bc --data``.

A killed run, started again with the same command, keeps the flights and starts
already written and solves only the chunks not yet written. The run records its settings
(every option but ``--workers``, the model by the sha256 of its files) in
``OUT/settings.json`` before it flies: a rerun with other settings is refused, naming
them, since it would label the old flights under the new options (delete ``OUT`` to
start afresh).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from evaluate.course_suite import fly_courses
from expert.course_data import CourseDataSpec, make_course_data
from expert.course_policy import expert_planner
from expert.dataset_files import _write_parquet
from policies.gcnet import GCNetPolicy
from policies.model_files import model_files, sha256_file
from policies.waypoint_policy import WaypointPolicy
from quad2d_env.config import Quad2DConfig
from quad2d_env.course_episode import CourseEpisodes
from quad2d_env.courses import Course, random_course
from quad2d_env.dynamics import STATE_NAMES
from train.run_settings import SETTINGS_FILE, RerunRefused, check_settings, read_settings, record_settings

__all__ = ["visit_courses", "draw_starts", "main"]


def visit_courses(
    policy: WaypointPolicy, config: Quad2DConfig, courses: Sequence[Course], seeds: Sequence[int], every: int
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Fly ``policy`` over ``courses`` in one batch: the visited states (every ``every``-th step) and the outcomes."""
    visits = []

    def record(step: int, episodes: CourseEpisodes, live: np.ndarray) -> None:
        if step % every:
            return
        idx = np.flatnonzero(live)
        states = episodes.sim.states[idx]
        visits.append(
            pd.DataFrame(
                {
                    "seed": np.asarray(seeds)[idx],
                    "gate": episodes.gate[idx],
                    "t": episodes.sim.t[idx],
                    **{name: states[:, j] for j, name in enumerate(STATE_NAMES)},
                }
            )
        )

    flown = fly_courses(policy, config, courses, on_step=record)
    outcomes = flown[["completed", "failed", "course_time"]].assign(seed=list(seeds), delay=config.delay)
    return pd.concat(visits, ignore_index=True), outcomes[["seed", "delay", "completed", "failed", "course_time"]]


def draw_starts(visits: pd.DataFrame, n: int, seed: int, per_course: bool = False) -> pd.DataFrame:
    """``n`` visited states drawn without replacement (all if fewer), seeded, in visit order.

    Uniformly over all visits, or (``per_course``) the same number from each course's flight,
    so that a long flight that circles a missed gate does not outweigh the courses flown well.
    """
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
    if not per_course:
        take = rng.permutation(len(visits))[: min(n, len(visits))]
        return visits.iloc[np.sort(take)].reset_index(drop=True)
    groups = [np.flatnonzero(visits["seed"].to_numpy() == s) for s in np.unique(visits["seed"])]
    each = max(1, n // len(groups))
    take = np.concatenate([rng.permutation(g)[:each] for g in groups])
    return visits.iloc[np.sort(take)].reset_index(drop=True)


def _checked(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[GCNetPolicy, list[Quad2DConfig]]:
    """Every option checked before any work (each used to fail as a traceback, some after the flights):
    the network to fly and the flight config of each delay."""
    for name, value in (("--courses", args.courses), ("--states", args.states), ("--every", args.every)):
        if value < 1:
            parser.error(f"{name} must be >= 1, got {value}")
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0 (course i is random_course(seed + i)), got {args.seed}")
    if not 0.0 <= args.eps <= 1.0:
        parser.error(f"--eps must lie in [0, 1] (the cost's power weight), got {args.eps}")
    if not (math.isfinite(args.plan_radius) and args.plan_radius > 0):
        parser.error(f"--plan-radius must be a number > 0 m, got {args.plan_radius}")
    if len(args.delays) > args.courses:  # the courses split evenly among the delays: each needs one
        parser.error(f"--delays: {len(args.delays)} delays need at least as many --courses, got {args.courses}")
    configs = []
    for delay in args.delays:
        if not math.isfinite(delay):
            parser.error(f"--delays must be finite numbers of seconds, got {delay}")
        try:
            configs.append(dataclasses.replace(Quad2DConfig(), delay=delay, max_episode_time=90.0))
        except ValueError as exc:
            parser.error(f"--delays {delay}: {exc}")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out} is a file; give a folder")
    try:
        network = GCNetPolicy.load(args.model, "goal")
    except (OSError, ValueError) as exc:
        parser.error(f"--model {args.model}: {exc}")
    if network.config.inputs != len(STATE_NAMES) + 2:
        parser.error(
            f"--model {args.model} reads {network.config.inputs} inputs, not the state and the goal velocity"
            " (8): fly a goal-conditioned network (python -m train.bc --goal)"
        )
    return network, configs


def _digest(hashes: list[str]) -> str:
    return hashlib.sha256(" ".join(hashes).encode()).hexdigest()[:16]


def _settings(args: argparse.Namespace) -> dict:
    """What the flights, the starts and their labels depend on, keyed by option (all but ``--workers``)."""
    return {
        "--model (a digest of its files)": _digest([sha256_file(f) for f in model_files(args.model)]),
        "--courses": args.courses,
        "--seed": args.seed,
        "--states": args.states,
        "--every": args.every,
        "--per-course": args.per_course,
        "--eps": args.eps,
        "--plan-radius": args.plan_radius,
        "--delays": list(args.delays),
    }


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], prog="python -m train.course_dagger")
    parser.add_argument("--model", type=Path, required=True, help="the goal-conditioned G&CNet to fly")
    parser.add_argument("--courses", type=int, default=100)
    parser.add_argument("--seed", type=int, default=30_000, help="course i is random_course(seed + i)")
    parser.add_argument("--states", type=int, default=600, help="visited states to label")
    parser.add_argument("--every", type=int, default=5, help="record every k-th control step")
    parser.add_argument(
        "--per-course", action="store_true", help="draw the same number of states from each course's flight"
    )
    parser.add_argument("--eps", type=float, default=0.2)
    parser.add_argument("--plan-radius", type=float, default=0.3)
    parser.add_argument("--delays", type=float, nargs="+", default=[0.0, 0.018], help="s; the courses split evenly")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    network, configs = _checked(parser, args)
    settings, settings_path = _settings(args), args.out / SETTINGS_FILE
    starts_path, flights_path = args.out / "starts.parquet", args.out / "flights.csv"
    try:  # before anything is written: a rerun with other options would label the old flights
        recorded = check_settings(
            read_settings(settings_path),
            settings,
            f"--out {args.out}: its flights and starts",
            f"Rerun with those, or delete {args.out} to start afresh",
        )
    except RerunRefused as exc:
        parser.error(str(exc))
    args.out.mkdir(parents=True, exist_ok=True)
    if not recorded and starts_path.exists():
        print(f"{args.out} records no settings (a run from before they were recorded): resuming", file=sys.stderr)
    elif not recorded:
        record_settings(settings_path, settings)
    if not starts_path.exists():
        planner = expert_planner(args.eps, plan_radius=args.plan_radius)
        seeds = np.arange(args.seed, args.seed + args.courses)
        visits, outcomes = [], []
        for k, config in enumerate(tqdm(configs, desc="flying")):
            part = seeds[k :: len(configs)]
            courses = [random_course(int(s)) for s in part]
            policy = WaypointPolicy(network, planner, dt=config.dt)
            v, o = visit_courses(policy, config, courses, part.tolist(), args.every)
            visits.append(v)
            outcomes.append(o)
        flights = pd.concat(outcomes, ignore_index=True)
        flights.to_csv(flights_path, index=False)
        _write_parquet(
            starts_path, draw_starts(pd.concat(visits, ignore_index=True), args.states, args.seed, args.per_course)
        )
    flights = pd.read_csv(flights_path)
    print(
        f"flown: {len(flights)} courses, completed {100 * flights['completed'].mean():.1f} %, "
        f"mean course time {flights['course_time'].mean():.2f} s"
    )
    starts = pd.read_parquet(starts_path)
    spec = CourseDataSpec(
        courses=len(starts),
        eps=args.eps,
        seed=args.seed,
        plan_radius=args.plan_radius,
        chunk=25,
        starts=str(starts_path),
    )
    manifest = make_course_data(spec, args.out, workers=args.workers)
    print(json.dumps(manifest["counts"]))
    return manifest


if __name__ == "__main__":
    main(sys.argv[1:])
