"""Leaderboard: chosen policies over chosen suites, with fixed seeds, ranked.

    python -m evaluate.leaderboard [--policies NAME ...]
                                   [--suites flight-test sigma-grid box delay delay-sweep robustness course]
                                   [--box-n 1000] [--delay-n 100] [--robust-n 100] [--grid 10 6] [--seed 0]
                                   [--course-n 200] [--hold 2.0] [--out outputs/leaderboard] [--workers N] [--write]
                                   [--backend {local,ray}] [--ray-address HOST:PORT]

Writes ``leaderboard.csv`` / ``leaderboard.md`` (the ranked table), one CSV per
suite, and plots into ``--out``; ``--write`` also replaces LEADERBOARD.md at the
top of the repository with the table, the command, the date and the machine
(only the default full run may: every policy, every suite, the default sizes).
The flights run in ``--workers`` processes (default: every core), or with ``--backend ray``
as Ray tasks (``--ray-address``: a cluster's; default: a Ray started here); the tables are
the same for any number and either backend.

The course suite (:mod:`evaluate.course_suite`) runs on request only, ``--suites course``
(``--course-n`` random courses), flown by the course controllers that ``--policies`` names
(:func:`evaluate.registry.course_factories`; default: every one) and held ``--hold`` s at the final
stop. ``python -m evaluate.leaderboard --suites course --write``
replaces LEADERBOARD.md's Courses section, between :data:`COURSE_BEGIN` and
:data:`COURSE_END`, and nothing else in the file; the default full ``--write`` keeps that
section as it is.

Success is arrive and hold: the drone reaches the arrival region and stays in
it for ``--hold`` seconds (``evaluate.suites.HOLD``); "reached once" is the
arrival alone. Ranking: held success on the paper's box (higher first), then
the median arrival time there (lower first); with the box suite off, the mean
flight-test arrival time.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import NoReturn

import numpy as np
import pandas as pd

from expert.executor import add_backend_arguments
from quad2d_env.config import Quad2DConfig

from . import suites as S
from .cells import Cell, Plan, default_workers, run_cells
from .leaderboard_courses import COURSE_BEGIN, COURSE_END, course_section, run_course_suite
from .leaderboard_plots import plot_results
from .leaderboard_tables import (
    board_markdown,
    flight_test_tables,
    markdown,
    rank,
    replace_section,
    robustness_table,
    section_of,
    suite_sections,
    sweep_limit,
)
from .registry import MODELS, available_policies, course_factories, make_factories
from .stability import policy_delay_margin
from .workspace import require_repository

__all__ = [
    "run_leaderboard",
    "rank",
    "SUITES",
    # Re-exported from where they are written: evaluate.leaderboard_tables, _plots and _courses.
    "COURSE_BEGIN",
    "COURSE_END",
    "course_section",
    "flight_test_tables",
    "plot_results",
    "replace_section",
    "robustness_table",
    "run_course_suite",
    "sweep_limit",
]

SUITES = ("flight-test", "sigma-grid", "box", "delay", "delay-sweep", "robustness")
COURSE = "course"
"""The course suite: flown on request (``--suites course``), by the controllers that fly courses."""
BOX_N = 1000
"""Box starts by default: the p95 gap of 200 starts rests on ten flights and moved by up to three points
between seeds."""


def _margin_cell(make, config: Quad2DConfig) -> float:
    try:
        return policy_delay_margin(make(config), config.params)
    except ValueError:
        return np.nan  # unstable at hover without delay, or no smooth Jacobian


def run_leaderboard(
    policies: Mapping[str, Callable],
    suites: tuple[str, ...] = SUITES,
    config: Quad2DConfig = Quad2DConfig(),
    box_n: int = BOX_N,
    delay_n: int = 100,
    grid: tuple[int, int] = (10, 6),
    seed: int = 0,
    reference=None,
    robust_n: int = 100,
    optimal_tf: Mapping[str, pd.DataFrame] | Callable[[int, int], Mapping[str, pd.DataFrame]] | None = None,
    log=print,
    hold: float = S.HOLD,
    workers: int = 1,
    flight_paths: bool = False,
    progress: bool = False,
    backend: str = "local",
    ray_address: str | None = None,
) -> tuple[pd.DataFrame, dict]:
    """Run the suites and return (ranked table, {suite: per-case table}); margins in ``table.attrs``.

    Every (suite, case, policy) flight is a cell (:class:`evaluate.suites.Cell`); all cells run
    together in ``workers`` processes (1: in this one; ``backend="ray"``: on Ray, at ``ray_address``),
    each computed once, and the tables are the same whatever ``workers`` and ``backend`` are.
    ``flight_paths`` also flies the flight test without the
    hold window for its plot (``table.attrs["flight_paths"]``, see :func:`plot_results`).
    """
    unknown = set(suites) - set(SUITES)
    if unknown:
        raise ValueError(f"unknown suites {sorted(unknown)}; available: {list(SUITES)}")
    start = time.perf_counter()
    plans = _plans(policies, suites, config, box_n, delay_n, grid, seed, reference, robust_n, optimal_tf, hold)
    if flight_paths and "flight-test" in suites:
        plans["paths"] = S.flight_path_plan(policies, config)
    everything = dict(policies)
    if "sigma-grid" in plans:
        everything.setdefault("DiffG&C", make_factories(["DiffG&C"])["DiffG&C"])
    cells = [c for plan in plans.values() for c in plan.cells]
    results_all = run_cells(cells, everything, workers, progress=progress, backend=backend, ray_address=ray_address)
    results: dict[str, pd.DataFrame] = {}
    at = 0
    extras: dict = {}
    for suite, plan in plans.items():
        part = results_all[at : at + len(plan.cells)]
        at += len(plan.cells)
        if suite in SUITES:
            results[suite] = plan.assemble(part)
        else:
            extras[suite] = plan.assemble(part)
    log(
        f"  {len(cells)} flights ({', '.join(results)}) in {time.perf_counter() - start:.1f} s"
        f" with {workers} worker{'s' if workers != 1 else ''}"
    )
    margins = extras.get("margins", {})
    table = rank(results, margins)
    table.attrs["margins"] = margins
    if "paths" in extras:
        table.attrs["flight_paths"] = extras["paths"]
    return table, results


def _plans(
    policies: Mapping[str, Callable],
    suites: tuple[str, ...],
    config: Quad2DConfig,
    box_n: int,
    delay_n: int,
    grid: tuple[int, int],
    seed: int,
    reference,
    robust_n: int,
    optimal_tf,
    hold: float,
) -> dict[str, Plan]:
    """The plan of each suite of ``suites`` (see :func:`run_leaderboard`), and the delay margins' when a delay
    suite is flown."""
    plans: dict[str, Plan] = {}
    for suite in suites:
        # Some controllers (the re-solving expert) declare the suites they are cheap enough for.
        chosen = {n: f for n, f in policies.items() if suite in getattr(f, "suites", SUITES)}
        if suite == "flight-test":
            plans[suite] = S.flight_test_plan(chosen, config, reference, hold=hold)
        elif suite == "sigma-grid":
            if "DiffG&C" not in chosen:
                chosen["DiffG&C"] = make_factories(["DiffG&C"])["DiffG&C"]
            plans[suite] = S.sigma_grid_plan(chosen, config, *grid, hold=hold)
        elif suite == "box":
            tf = optimal_tf(box_n, seed) if callable(optimal_tf) else optimal_tf
            plans[suite] = S.paper_box_plan(chosen, config, box_n, seed, tf, hold=hold)
        elif suite == "delay":
            plans[suite] = S.delays_plan(chosen, config, n=delay_n, seed=seed, reference=reference, hold=hold)
        elif suite == "delay-sweep":
            plans[suite] = S.delay_sweep_plan(chosen, config, n=delay_n, seed=seed, hold=hold)
        elif suite == "robustness":
            plans[suite] = S.robustness_plan(chosen, config, n=robust_n, seed=seed, hold=hold)
    if "delay" in suites or "delay-sweep" in suites:
        named = [n for n, make in policies.items() if "delay" in getattr(make, "suites", SUITES)]
        plans["margins"] = Plan(
            [Cell(n, _margin_cell, (config,)) for n in named], lambda values: dict(zip(named, values))
        )
    return plans


def _parser(kind: type[argparse.ArgumentParser] = argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser = kind(
        prog="python -m evaluate.leaderboard", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--policies", nargs="+", default=None, help="default: every shipped controller (with --suites course: by name)"
    )
    parser.add_argument(
        "--suites",
        nargs="+",
        default=list(SUITES),
        choices=[*SUITES, COURSE],
        help=f"default: {' '.join(SUITES)}; {COURSE!r} (Quad2DWaypoints-v0 courses) on request",
    )
    parser.add_argument("--course-n", type=int, default=200, help="random courses of the course suite")
    parser.add_argument("--box-n", type=int, default=BOX_N, help="starts from the paper's box (default %(default)s)")
    parser.add_argument("--delay-n", type=int, default=100)
    parser.add_argument("--robust-n", type=int, default=100, help="box starts per robustness case")
    parser.add_argument("--grid", type=int, nargs=2, default=(10, 6), metavar=("NX", "NZ"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("outputs/leaderboard"))
    parser.add_argument("--models", type=Path, default=None, help="folder of G&CNet files (default: the shipped ones)")
    parser.add_argument("--no-expert", action="store_true", help="skip the expert's references and optimal times")
    parser.add_argument(
        "--hold",
        type=float,
        default=S.HOLD,
        help="hold window [s]: success is arriving and staying this long, at the final stop of a course too"
        " (default %(default)s)",
    )
    parser.add_argument(
        "--write",
        action="store_true",
        help="replace LEADERBOARD.md with this run (only the default full run may; with --suites course alone:"
        " its Courses section only)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=default_workers(),
        help="processes flying the suites (default: every core, %(default)s); the tables do not depend on it",
    )
    add_backend_arguments(parser)
    return parser


def out_folder_problem(out: Path) -> str | None:
    """Why ``out`` cannot be made a folder (it or the nearest existing folder above it is a file), or None."""
    on_disk = next((p for p in (out, *out.parents) if p.exists()), None)
    if on_disk is None or on_disk.is_dir():
        return None
    return f"{out} is a file" if on_disk == out else f"{on_disk} (above {out}) is a file"


def _check_values(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Sizes, seed, hold and folders, each refusal naming its option (``parser.error``)."""
    sizes = {"--box-n": args.box_n, "--delay-n": args.delay_n, "--robust-n": args.robust_n, "--workers": args.workers}
    for option, value in sizes.items():
        if value < 1:
            parser.error(f"{option} must be >= 1, got {value}")
    if min(args.grid) < 1:
        parser.error(f"--grid must be two sizes >= 1, got {args.grid[0]} {args.grid[1]}")
    if args.course_n < 0:
        parser.error(f"--course-n must be >= 0, got {args.course_n}")
    if args.seed < 0:  # numpy's SeedSequence takes non-negative seeds only
        parser.error(f"--seed must be >= 0, got {args.seed}")
    if not (np.isfinite(args.hold) and args.hold >= 0):
        parser.error(f"--hold must be a finite number of seconds >= 0, got {args.hold}")
    problem = out_folder_problem(args.out)
    if problem:
        parser.error(f"--out {args.out}: {problem}; give a folder for the tables and plots")
    if args.models is not None and not args.models.is_dir():
        parser.error(f"--models {args.models}: no such folder")


def _check_write(parser: argparse.ArgumentParser, args: argparse.Namespace, board: list[str]) -> None:
    """``--write`` only for the default full run, or the default course suite alone (``parser.error``)."""
    defaults = parser.parse_args([])
    options = ("policies", "box_n", "delay_n", "robust_n", "grid", "seed", "models", "no_expert", "hold")
    course = ("course_n", "seed", "models", "policies", "hold")
    changed = [] if not board or sorted(board) == sorted(SUITES) else ["--suites"]
    changed += [
        f"--{k.replace('_', '-')}"
        for k in (options if board else ()) + (course if COURSE in args.suites else ())
        if getattr(args, k) != getattr(defaults, k) and not (k == "grid" and list(args.grid) == list(defaults.grid))
    ]
    if changed:
        parser.error(
            f"--write replaces LEADERBOARD.md, which holds the default full run only (and --suites {COURSE}"
            f" its Courses section, with the default courses); drop {sorted(set(changed))} "
            "(or leave out --write and read the tables in --out)"
        )
    try:
        require_repository("--write")
    except RuntimeError as err:
        parser.error(str(err))


def _chosen_policies(
    parser: argparse.ArgumentParser, args: argparse.Namespace, board: list[str]
) -> tuple[dict[str, Callable], dict[str, Callable]]:
    """The board's and the course suite's factories that ``--policies`` names (``parser.error`` otherwise): the
    course controllers are others than the board's, so a name picks from the suites that know it, and must be
    known to one; each suite asked for must keep a controller."""
    models = args.models or MODELS
    known = available_policies(models) if board else {}
    flying = course_factories(models) if COURSE in args.suites else {}
    names = args.policies
    if names is None:
        if args.models is not None and board and not any(n.startswith("G&CNet") for n in known):
            parser.error(f"--models {args.models}: no G&CNet files (gcnet_eps0.2 / gcnet_eps0.5 .safetensors) in it")
        return known, flying
    unknown = [n for n in names if n not in known and n not in flying]
    if unknown:
        where = [f"the suites {board}: {sorted(known)}"] if board else []
        where += [f"the course suite: {sorted(flying)}"] if flying else []
        parser.error(f"--policies: unknown {unknown}; available for " + "; for ".join(where))
    policies = {n: known[n] for n in names if n in known}
    courses = {n: flying[n] for n in names if n in flying}
    if board and not policies:
        parser.error(f"--policies {names}: none of them flies the suites {board}; those do: {sorted(known)}")
    if flying and not courses:
        parser.error(f"--policies {names}: none of them flies courses; the course controllers: {sorted(flying)}")
    return policies, courses


def _checked(
    parser: argparse.ArgumentParser, argv: list[str] | None
) -> tuple[argparse.Namespace, dict[str, Callable], dict[str, Callable]]:
    """The parsed ``argv``, the board's and the course suite's factories; every refusal before any work."""
    args = parser.parse_args(argv)
    _check_values(parser, args)
    board = [s for s in args.suites if s != COURSE]
    if args.write:
        _check_write(parser, args, board)
    policies, courses = _chosen_policies(parser, args, board)
    return args, policies, courses


class _Refusal(Exception):
    """What :func:`main` would refuse, raised by :class:`_Refusing` instead of exiting."""


class _Refusing(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise _Refusal(message)


def argv_problem(argv: list[str]) -> str | None:
    """The refusal ``main(argv)`` would print, naming the option, or None; nothing is run or written
    (``evaluate.main`` asks before its own work, so that a bad option of its last step stops it at once)."""
    try:
        _checked(_parser(_Refusing), argv)
    except _Refusal as refusal:
        return str(refusal)
    return None


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = _parser()
    args, policies, courses = _checked(parser, argv)
    board = [s for s in args.suites if s != COURSE]
    reference = optimal_tf = None
    where = {"backend": args.backend, "ray_address": args.ray_address}
    if not args.no_expert:
        from .references import optimal_tf_for_box, reference_trajectory

        reference = reference_trajectory

        def optimal_tf(n, seed):
            return optimal_tf_for_box(policies, n, seed, workers=args.workers, **where)

    args.out.mkdir(parents=True, exist_ok=True)
    command = ("python -m evaluate.leaderboard " + " ".join(argv if argv is not None else sys.argv[1:])).strip()
    course_block = None
    if COURSE in args.suites:
        body, summary = _courses(args, courses, command)
        if body is not None:
            course_block = f"{COURSE_BEGIN}\n{body}\n{COURSE_END}"
        if not board:
            if body is not None:
                path = require_repository("evaluate.leaderboard --write") / "LEADERBOARD.md"
                old = path.read_text() if path.is_file() else "# Leaderboard\n"
                path.write_text(replace_section(old, COURSE_BEGIN, COURSE_END, body))
                print(f"wrote the Courses section of {path}")
            return summary
    args.suites = board
    print(f"leaderboard: {list(policies)} on {args.suites}")
    table, results = run_leaderboard(
        policies,
        tuple(args.suites),
        box_n=args.box_n,
        delay_n=args.delay_n,
        grid=tuple(args.grid),
        seed=args.seed,
        reference=reference,
        optimal_tf=optimal_tf,
        robust_n=args.robust_n,
        hold=args.hold,
        workers=args.workers,
        flight_paths=True,
        progress=True,
        **where,
    )
    table.to_csv(args.out / "leaderboard.csv", index=False)
    (args.out / "leaderboard.md").write_text(markdown(table) + "\n")
    for suite, frame in results.items():
        frame.to_csv(args.out / f"{suite}.csv", index=False)
    plots = plot_results(
        results, policies, Quad2DConfig(), args.out, table.attrs.get("margins"), table.attrs.get("flight_paths")
    )
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(table.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print(f"\ntables and plots in {args.out}/: " + ", ".join(p.name for p in plots))
    extra = suite_sections(results, args.robust_n)
    if extra:
        print("\n" + "\n".join(extra))
    if args.write:
        _write_board(args, table, plots, extra, command, course_block)
    return table


def _courses(
    args: argparse.Namespace, courses: Mapping[str, Callable], command: str
) -> tuple[str | None, pd.DataFrame]:
    """The course suite of :func:`main`: its Courses section's body (None without ``--write``) and summary."""
    course_results, summary, seconds = run_course_suite(
        args.out, courses, args.course_n, args.seed, args.workers, args.hold, args.backend, args.ray_address
    )
    if not args.write:
        return None, summary
    return course_section(course_results, command, args.seed, args.out, seconds, args.workers), summary


def _write_board(
    args: argparse.Namespace,
    table: pd.DataFrame,
    plots: list[Path],
    extra: list[str],
    command: str,
    course_block: str | None,
) -> None:
    """LEADERBOARD.md of the default run and its plots in docs/leaderboard; the Courses section is ``course_block``
    (this run's), else the file's own (it has its own command)."""
    import shutil

    root = require_repository("evaluate.leaderboard --write")
    docs = root / "docs" / "leaderboard"
    docs.mkdir(parents=True, exist_ok=True)
    for plot in plots:
        shutil.copy(plot, docs / plot.name)
    extra = extra + ["## Plots", "", *[f"![{p.stem}](docs/leaderboard/{p.name})" for p in plots], ""]
    path = root / "LEADERBOARD.md"
    if course_block is None and path.is_file():
        course_block = section_of(path.read_text(), COURSE_BEGIN, COURSE_END)
    text = board_markdown(
        table, extra, command, seed=args.seed, out=args.out, hold=args.hold, box_n=args.box_n, delay_n=args.delay_n
    )
    if course_block is not None:
        text = replace_section(text, COURSE_BEGIN, COURSE_END, course_block[len(COURSE_BEGIN) : -len(COURSE_END)])
    path.write_text(text)


if __name__ == "__main__":
    main()
