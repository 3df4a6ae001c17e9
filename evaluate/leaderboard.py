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
import datetime as dt
import os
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
from .machine import machine_line
from .registry import MODELS, available_policies, course_factories, make_factories
from .stability import policy_delay_margin
from .workspace import require_repository

__all__ = ["run_leaderboard", "rank", "SUITES"]

SUITES = ("flight-test", "sigma-grid", "box", "delay", "delay-sweep", "robustness")
COURSE = "course"
"""The course suite: flown on request (``--suites course``), by the controllers that fly courses."""
BOX_N = 1000
"""Box starts by default: the p95 gap of 200 starts rests on ten flights and moved by up to three points
between seeds."""


def rank(results: Mapping[str, pd.DataFrame], margins: Mapping[str, float] | None = None) -> pd.DataFrame:
    """One row per policy from the suite tables, ranked."""
    per: dict[str, dict] = {}

    def row(name):
        return per.setdefault(name, {"policy": name})

    if "box" in results:
        for name, g in results["box"].groupby("policy", sort=False):
            r = row(name)
            r["box success %"] = 100.0 * g.success.mean()
            r["box reached once %"] = 100.0 * g.reached.mean() if "reached" in g else np.nan
            r["box median t [s]"] = g.arrival_time.median()
            gaps = g.gap.dropna()
            r["box median gap %"] = 100.0 * gaps.median() if len(gaps) else np.nan
            r["box p95 gap %"] = 100.0 * gaps.quantile(0.95) if len(gaps) else np.nan
            gaps_tf = g.gap_tf.dropna() if "gap_tf" in g else gaps
            r["box median gap to t_f %"] = 100.0 * gaps_tf.median() if len(gaps_tf) else np.nan
    if "flight-test" in results:
        for name, g in results["flight-test"].groupby("policy", sort=False):
            r = row(name)
            r["flight-test success %"] = 100.0 * g.success.mean()
            r["flight-test mean t [s]"] = g.arrival_time.mean()
            r["flight-test tracking error [m]"] = g.tracking_error.mean()
    if "sigma-grid" in results:
        for name, g in results["sigma-grid"].groupby("policy", sort=False):
            r = row(name)
            r["grid success %"] = 100.0 * g.success.mean()
            r["grid mean sigma %"] = 100.0 * g.sigma.mean()
            r["grid min sigma %"] = 100.0 * g.sigma.min()
    if "delay" in results:
        d = results["delay"]
        for (name, tau), g in d[d.suite == "box"].groupby(["policy", "delay_ms"], sort=False):
            row(name)[f"delay suite: box success % @{tau} ms"] = 100.0 * g.success.mean()
    if "delay-sweep" in results:
        for name, g in results["delay-sweep"].groupby("policy", sort=False):
            row(name)["sweep: held >= 98 % up to [ms]"] = sweep_limit(g)
    if "robustness" in results:
        for name, g in results["robustness"].groupby("policy", sort=False):
            per_case = g.groupby("case", sort=False).success.mean() * 100.0
            r = row(name)
            r["robustness mean success %"] = per_case.mean()
            r["robustness worst success %"] = per_case.min()
    for name, tau in (margins or {}).items():
        row(name)["delay margin [ms]"] = 1000.0 * tau
    table = pd.DataFrame(list(per.values()))
    if "box success %" in table:
        table = table.sort_values(["box success %", "box median t [s]"], ascending=[False, True])
    elif "flight-test mean t [s]" in table:
        table = table.sort_values("flight-test mean t [s]")
    table.insert(0, "rank", np.arange(1, len(table) + 1))
    return table.reset_index(drop=True)


def sweep_limit(sweep: pd.DataFrame, level: float = 0.98) -> float:
    """The largest swept delay [ms] such that held success is >= ``level`` at it and every smaller one."""
    held = sweep.groupby("delay_ms").success.mean().sort_index()
    failing = np.flatnonzero(held.to_numpy() < level)
    last = len(held) if len(failing) == 0 else failing[0]
    return float(held.index[last - 1]) if last > 0 else np.nan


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
    plans: dict[str, S.Plan] = {}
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
        plans["margins"] = S.Plan(
            [S.Cell(n, _margin_cell, (config,)) for n in named], lambda values: dict(zip(named, values))
        )
    if flight_paths and "flight-test" in suites:
        plans["paths"] = S.flight_path_plan(policies, config)
    everything = dict(policies)
    if "sigma-grid" in plans:
        everything.setdefault("DiffG&C", make_factories(["DiffG&C"])["DiffG&C"])
    cells = [c for plan in plans.values() for c in plan.cells]
    results_all = S.run_cells(cells, everything, workers, progress=progress, backend=backend, ray_address=ray_address)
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


def plot_results(
    results: Mapping[str, pd.DataFrame],
    policies: Mapping[str, Callable],
    config: Quad2DConfig,
    out: Path,
    margins: Mapping[str, float] | None = None,
    paths: Mapping[str, list] | None = None,
) -> list[Path]:
    """Figures: sigma heatmaps, flight-test paths, box arrival-time CDFs, success against delay,
    the delay sweep with each policy's hover delay margin marked on its curve.

    ``paths``: the flight test's x-z paths per policy (``run_leaderboard(..., flight_paths=True)``);
    flown here when None."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    if "sigma-grid" in results:
        grid = results["sigma-grid"]
        names = [n for n in grid.policy.unique() if n != "DiffG&C"]
        if names:
            fig, axes = plt.subplots(
                1, len(names), figsize=(5.2 * len(names), 3.8), squeeze=False, constrained_layout=True
            )
            for ax, name in zip(axes[0], names):
                g = grid[grid.policy == name].pivot(index="z_f", columns="x_f", values="sigma") * 100
                im = ax.imshow(
                    g.to_numpy(),
                    origin="lower",
                    cmap="RdBu",
                    vmin=-60,
                    vmax=60,
                    aspect="auto",
                    extent=(g.columns.min() - 0.5, g.columns.max() + 0.5, g.index.min() - 0.5, g.index.max() + 0.5),
                )
                for (zi, xi), v in np.ndenumerate(g.to_numpy()):
                    ax.text(
                        g.columns[xi],
                        g.index[zi],
                        "x" if np.isnan(v) else f"{v:.0f}",
                        ha="center",
                        va="center",
                        fontsize=7,
                    )
                ax.set(title=f"sigma [%] of {name} vs DiffG&C", xlabel="x_f [m]", ylabel="z_f [m]")
            fig.colorbar(im, ax=axes[0].tolist(), label="sigma [%] (> 0: faster than DiffG&C)")
            written.append(out / "sigma_grid.png")
            fig.savefig(written[-1], dpi=120)
            plt.close(fig)
    if "flight-test" in results:
        if paths is None:
            paths = S.flight_path_plan(policies, config).run(policies)
        fig, axes = plt.subplots(1, 3, figsize=(14, 4), constrained_layout=True)
        for name in policies:
            for ax, xz in zip(axes, paths[name]):
                ax.plot(xz[:, 0], xz[:, 1], label=name)
        for ax, tg in zip(axes, S.FLIGHT_TEST_TARGETS):
            ax.plot(*tg, "g+", ms=14, mew=2)
            ax.set(title=f"flight test to ({tg[0]:g}, {tg[1]:g})", xlabel="x [m]", ylabel="z [m]", aspect="equal")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        written.append(out / "flight_test.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    if "box" in results:
        box = results["box"]
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
        for name, g in box.groupby("policy", sort=False):
            t = np.sort(g.arrival_time.fillna(np.inf).to_numpy())
            axes[0].step(t, np.arange(1, len(t) + 1) / len(t), where="post", label=name)
            gaps = np.sort(g.gap.dropna().to_numpy()) * 100
            if len(gaps):
                axes[1].step(gaps, np.arange(1, len(gaps) + 1) / len(gaps), where="post", label=name)
        axes[0].set(xlabel="arrival time [s]", ylabel="fraction of starts arrived", title="paper's box")
        axes[1].set(xlabel="optimality gap [%]", ylabel="fraction of starts", title="gap to the expert's arrival time")
        for ax in axes:
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
        written.append(out / "box.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    if "delay" in results:
        d = results["delay"]
        fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
        for name, g in d[d.suite == "box"].groupby("policy", sort=False):
            s = g.groupby("delay_ms").success.mean() * 100
            ax.plot(s.index, s.to_numpy(), "o-", label=name)
        ax.set(xlabel="actuation delay [ms]", ylabel="box success [%]", title="robustness to delay")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        written.append(out / "delay.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    if "delay-sweep" in results:
        fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
        for name, g in results["delay-sweep"].groupby("policy", sort=False):
            s = g.groupby("delay_ms").success.mean() * 100
            (line,) = ax.plot(s.index, s.to_numpy(), "o-", ms=3, label=name)
            tau = 1000.0 * (margins or {}).get(name, np.nan)
            if np.isfinite(tau) and tau <= s.index.max():
                ax.plot([tau], [np.interp(tau, s.index, s.to_numpy())], "D", ms=8, mfc="none", color=line.get_color())
            elif np.isfinite(tau):
                ax.annotate(
                    f"{tau:.0f} ms",
                    (s.index.max(), s.iloc[-1]),
                    fontsize=7,
                    color=line.get_color(),
                    textcoords="offset points",
                    xytext=(4, 0),
                )
        ax.set(
            xlabel="actuation delay [ms]",
            ylabel="box held success [%]",
            title="arrive and hold against delay (diamond: hover delay margin)",
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        written.append(out / "delay_sweep.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    if "robustness" in results:
        table = robustness_table(results["robustness"])
        fig, ax = plt.subplots(
            figsize=(3.0 + 0.9 * (table.shape[1] - 1), 3.0 + 0.45 * len(table)), constrained_layout=True
        )
        values = table.drop(columns="policy").to_numpy(float)
        ax.imshow(values, cmap="RdYlGn", vmin=0, vmax=100, aspect="auto")
        for (i, j), v in np.ndenumerate(values):
            ax.text(j, i, f"{v:.0f}", ha="center", va="center", fontsize=8)
        ax.set_xticks(range(values.shape[1]), table.columns[1:], rotation=35, ha="right", fontsize=8)
        ax.set_yticks(range(len(table)), table.policy, fontsize=8)
        ax.set_title("box success [%] under model mismatch")
        written.append(out / "robustness.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    return written


def robustness_table(robust: pd.DataFrame, value: str = "success") -> pd.DataFrame:
    """Policy x case: box success [%] (``value="success"``) or median arrival time [s]."""
    order = list(dict.fromkeys(robust.policy))
    cases = list(dict.fromkeys(robust.case))
    if value == "success":
        table = robust.pivot_table(index="policy", columns="case", values="success", aggfunc="mean") * 100.0
    else:
        table = robust.pivot_table(index="policy", columns="case", values="arrival_time", aggfunc="median")
    return table.reindex(index=order, columns=cases).reset_index().rename_axis(columns=None)


def _markdown(table: pd.DataFrame) -> str:
    return table.to_markdown(index=False, floatfmt=".3g")


def flight_test_tables(flight: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The paper's Tables I and II: mean arrival time and tracking error, policy x target."""
    order = list(dict.fromkeys(flight.policy))
    targets = list(dict.fromkeys(flight.target))
    times = flight.pivot_table(index="policy", columns="target", values="arrival_time", aggfunc="mean")
    errors = flight.pivot_table(index="policy", columns="target", values="tracking_error", aggfunc="mean")
    return (
        times.reindex(index=order, columns=targets).reset_index(),
        errors.reindex(index=order, columns=targets).reset_index(),
    )


COURSE_BEGIN = "<!-- course_suite:begin -->"
COURSE_END = "<!-- course_suite:end -->"
"""The markers of LEADERBOARD.md's generated Courses section (``--suites course --write``)."""


def replace_section(text: str, begin: str, end: str, body: str) -> str:
    """``text`` with ``begin + body + end`` in place of its old section; appended after a blank line if it has none.

    Everything outside the markers is kept byte for byte."""
    block = f"{begin}\n{body.strip()}\n{end}"
    at, stop = text.find(begin), text.find(end)
    if at >= 0 and stop > at:
        return text[:at] + block + text[stop + len(end) :]
    sep = "" if not text else "\n" if text.endswith("\n\n") else "\n\n" if not text.endswith("\n") else "\n"
    return text + sep + block + "\n"


def _section_of(text: str, begin: str, end: str) -> str | None:
    """The ``begin`` .. ``end`` block of ``text`` (markers included), or None."""
    at, stop = text.find(begin), text.find(end)
    return text[at : stop + len(end)] if at >= 0 and stop > at else None


def _cell(value: float, digits: int = 2) -> str:
    return "" if not np.isfinite(value) else f"{value:.{digits}f}"


def course_section(results: pd.DataFrame, command: str, seed: int, out: Path, seconds: float, workers: int) -> str:
    """LEADERBOARD.md's Courses section from :func:`evaluate.course_suite.course_suite`'s table."""
    from .course_suite import COURSE_EPS, COURSE_TIME_LIMIT, SHIPPED_OPTIMUM

    stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "unknown"
    policies = list(dict.fromkeys(results.policy))
    random = results[results.kind == "random"]
    n_random = random.course.nunique()
    seeds = f"seeds {seed}-{seed + n_random - 1}" if n_random else "none"
    named_rows = []
    named = results[results.kind == "named"].set_index(["course", "delay", "policy"])
    for course in dict.fromkeys(named.index.get_level_values("course")):
        for delay in sorted(set(results.delay)):
            for policy in policies:
                if (course, delay, policy) not in named.index:
                    continue
                r = named.loc[(course, delay, policy)]
                named_rows.append(
                    {
                        "course": course,
                        "delay [ms]": f"{1000 * delay:g}",
                        "controller": policy,
                        "completed": "yes" if r.completed else "no",
                        "course time [s]": _cell(r.course_time),
                        "optimum [s]": _cell(r.optimal_time),
                        "gap %": _cell(100 * r.gap, 1),
                        "DiffG&C [s]": _cell(r.diffgc_time),
                    }
                )
    random_rows = []
    for (policy, delay), g in random.groupby(["policy", "delay"], sort=False):
        gaps = 100.0 * g.gap.dropna()
        random_rows.append(
            {
                "controller": policy,
                "delay [ms]": f"{1000 * delay:g}",
                "courses": len(g),
                "completed %": _cell(100.0 * g.completed.mean(), 1),
                "mean course time [s]": _cell(g.course_time.mean()),
                "mean gap %": _cell(gaps.mean() if len(gaps) else np.nan, 1),
                "median gap %": _cell(gaps.median() if len(gaps) else np.nan, 1),
                "max gap %": _cell(gaps.max() if len(gaps) else np.nan, 1),
                "faster than DiffG&C %": _cell(100.0 * g.faster_than_diffgc.mean(), 1),
            }
        )
    lines = [
        "## Courses (consecutive manoeuvres)",
        "",
        f"Produced {stamp} on {machine_line()} by `{command}` (seed {seed}; per-course tables in"
        f" `{out}/course.csv` and `course_summary.csv`; the suite took {seconds:.0f} s with {workers} worker"
        f"{'s' if workers != 1 else ''}, load average {load} at its end). Do not edit by hand: the rest of this"
        " file is the default run's.",
        "",
        f"Controllers: `evaluate.registry.course_factories` ({', '.join(policies)}). Courses: the named ones"
        f" (`quad2d_env.courses.NAMED_COURSES`) and {n_random} random ones (`random_course`, {seeds}) on"
        " `Quad2DWaypoints-v0`, at 0 and 18 ms actuation delay. Completed: every gate passed in order, then"
        f" held at the final stop for 2 s without failing, within {COURSE_TIME_LIMIT:g} s + 2 s. Course time:"
        " the first arrival at the final stop (0.1 m, 0.1 m/s). Optimum: the multi-phase expert's first arrival"
        f" (`expert.course_ocp.solve_course_of`, eps {COURSE_EPS:g} or the controller's own, K 81, gates"
        f" within their radius; shipped as `evaluate/reference_times/{SHIPPED_OPTIMUM}`). Gap: course time"
        " over the optimum minus one (completed courses). Faster than DiffG&C: completed where DiffG&C did"
        " not, or both did and it arrived first.",
        "",
        "Named courses:",
        "",
        pd.DataFrame(named_rows).to_markdown(
            index=False, disable_numparse=True, colalign=["left", "right", "left"] + ["right"] * 5
        )
        if named_rows
        else "(none flown)",
        "",
        f"{n_random} random courses:",
        "",
        pd.DataFrame(random_rows).to_markdown(index=False, disable_numparse=True, colalign=["left"] + ["right"] * 8)
        if random_rows
        else "(none flown)",
    ]
    return "\n".join(lines)


def run_course_suite(
    out: Path,
    factories: Mapping[str, Callable],
    n_random: int,
    seed: int,
    workers: int = 1,
    hold: float = S.HOLD,
    backend: str = "local",
    ray_address: str | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame, float]:
    """The course suite (:mod:`evaluate.course_suite`) for the course-flying controllers ``factories``
    (:func:`~evaluate.registry.course_factories`), each course held ``hold`` s at its final stop; prints and
    writes ``course.csv`` (one row per policy, delay and course) and ``course_summary.csv``; ``backend``
    and ``ray_address``: where it runs, as :func:`~evaluate.course_suite.course_suite`'s.
    Returns the per-course table, the summary and the seconds it took."""
    from .course_suite import course_suite, course_summary

    print(f"course suite: {list(factories)} on the named courses and {n_random} random ones, hold {hold:g} s")
    start = time.perf_counter()
    results = course_suite(
        factories,
        Quad2DConfig(),
        n_random=n_random,
        seed=seed,
        hold=hold,
        progress=True,
        workers=workers,
        backend=backend,
        ray_address=ray_address,
    )
    seconds = time.perf_counter() - start
    print(f"  course suite in {seconds:.1f} s with {workers} worker{'s' if workers != 1 else ''}")
    summary = course_summary(results)
    results.to_csv(out / "course.csv", index=False)
    summary.to_csv(out / "course_summary.csv", index=False)
    named = results[results.kind == "named"].pivot_table(
        index=["policy", "delay"], columns="course", values="course_time", sort=False
    )
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(summary.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
        print("\nCourse time [s] on the named courses:\n" + named.to_string(float_format=lambda v: f"{v:.2f}"))
    return results, summary, seconds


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
        default=S.default_workers(),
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
        course_results, summary, seconds = run_course_suite(
            args.out, courses, args.course_n, args.seed, args.workers, args.hold, args.backend, args.ray_address
        )
        if args.write:
            body = course_section(course_results, command, args.seed, args.out, seconds, args.workers)
            course_block = f"{COURSE_BEGIN}\n{body}\n{COURSE_END}"
        if not board:
            if course_block is not None:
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
    (args.out / "leaderboard.md").write_text(_markdown(table) + "\n")
    for suite, frame in results.items():
        frame.to_csv(args.out / f"{suite}.csv", index=False)
    plots = plot_results(
        results, policies, Quad2DConfig(), args.out, table.attrs.get("margins"), table.attrs.get("flight_paths")
    )
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(table.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print(f"\ntables and plots in {args.out}/: " + ", ".join(p.name for p in plots))
    extra = []
    if "flight-test" in results:
        times, errors = flight_test_tables(results["flight-test"])
        extra = [
            "## Flight-test scenario (the paper's Tables I and II, in simulation)",
            "",
            "Arrival time [s], start [0, -1.5]:",
            "",
            _markdown(times),
            "",
            "Tracking error [m] against each policy's own reference:",
            "",
            _markdown(errors),
            "",
        ]
    if "robustness" in results:
        cases = "; ".join(f"{k}: {v}" for k, v in S.ROBUSTNESS_CASES.items() if v)
        extra += [
            "## Robustness (box starts under model mismatch the policies do not know about)",
            "",
            f"Box success [%] over {args.robust_n} starts per case:",
            "",
            _markdown(robustness_table(results["robustness"])),
            "",
            "Median arrival time [s] of the successful flights:",
            "",
            _markdown(robustness_table(results["robustness"], "arrival_time")),
            "",
            f"Cases (`evaluate.suites.ROBUSTNESS_CASES`; QuadParams factors under `scale`): {cases}.",
            "",
        ]
    if extra:
        print("\n" + "\n".join(extra))
    if args.write:
        import shutil

        root = require_repository("evaluate.leaderboard --write")
        docs = root / "docs" / "leaderboard"
        docs.mkdir(parents=True, exist_ok=True)
        for plot in plots:
            shutil.copy(plot, docs / plot.name)
        extra += ["## Plots", "", *[f"![{p.stem}](docs/leaderboard/{p.name})" for p in plots], ""]
        stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
        path = root / "LEADERBOARD.md"
        if course_block is None and path.is_file():  # the Courses section is kept (it has its own command)
            course_block = _section_of(path.read_text(), COURSE_BEGIN, COURSE_END)
        text = "\n".join(
            [
                "# Leaderboard",
                "",
                f"Produced {stamp} on {machine_line()} by `{command.strip()}`"
                f" (seed {args.seed}; per-case tables and plots in `{args.out}/`). Do not edit by hand.",
                "",
                f"Policies evaluated: {', '.join(table.policy)}.",
                "",
                "Arrival: within 0.1 m of the target at most 0.1 m/s (the environment defaults), the same for every"
                f" policy. Success: arrived, then stayed inside that region for {args.hold:g} s (arrive and hold;"
                " leaving restarts the clock), without leaving the flight box or exceeding the pitch limit, within"
                f" 20 s + {args.hold:g} s. Reached once: arrived at least once without failing. Arrival time: the first"
                " arrival. Sweep: the largest delay of the 0-60 ms sweep up to which held success stays >= 98 %;"
                " delay margin: the hover delay margin of the linearised loop."
                " Gap: arrival time over the arrival time of the expert's optimal trajectory (same criterion) minus one;"
                " gap to t_f: over the optimal final time. Sigma: (t_DiffG&C - t) / t_DiffG&C on"
                f" the paper's grid. Box: {args.box_n} random starts from the paper's box; delay suite: {args.delay_n}."
                " Ranked by box success, then box median arrival time.",
                "",
                _markdown(table),
                "",
                *extra,
            ]
        )
        if course_block is not None:
            text = replace_section(text, COURSE_BEGIN, COURSE_END, course_block[len(COURSE_BEGIN) : -len(COURSE_END)])
        path.write_text(text)
    return table


if __name__ == "__main__":
    main()
