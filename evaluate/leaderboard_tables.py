"""The leaderboard's tables and markdown: the ranking, the per-suite tables and LEADERBOARD.md's text.

:func:`rank` makes one row per policy of the suites' tables; :func:`robustness_table` and
:func:`flight_test_tables` pivot a suite's table; :func:`suite_sections` and :func:`board_markdown`
write LEADERBOARD.md's sections; :func:`replace_section` swaps one generated section of a file
(between its markers) and keeps the rest byte for byte. :mod:`evaluate.leaderboard` runs them.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from .machine import machine_line
from .mismatch import ROBUSTNESS_CASES

__all__ = [
    "rank",
    "sweep_limit",
    "robustness_table",
    "flight_test_tables",
    "markdown",
    "suite_sections",
    "board_markdown",
    "replace_section",
    "section_of",
]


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


def robustness_table(robust: pd.DataFrame, value: str = "success") -> pd.DataFrame:
    """Policy x case: box success [%] (``value="success"``) or median arrival time [s]."""
    order = list(dict.fromkeys(robust.policy))
    cases = list(dict.fromkeys(robust.case))
    if value == "success":
        table = robust.pivot_table(index="policy", columns="case", values="success", aggfunc="mean") * 100.0
    else:
        table = robust.pivot_table(index="policy", columns="case", values="arrival_time", aggfunc="median")
    return table.reindex(index=order, columns=cases).reset_index().rename_axis(columns=None)


def markdown(table: pd.DataFrame) -> str:
    """``table`` as a markdown table, three significant digits."""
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


def suite_sections(results: Mapping[str, pd.DataFrame], robust_n: int) -> list[str]:
    """The markdown lines of the flight-test and robustness sections (those of ``results`` flown)."""
    extra: list[str] = []
    if "flight-test" in results:
        times, errors = flight_test_tables(results["flight-test"])
        extra = [
            "## Flight-test scenario (the paper's Tables I and II, in simulation)",
            "",
            "Arrival time [s], start [0, -1.5]:",
            "",
            markdown(times),
            "",
            "Tracking error [m] against each policy's own reference:",
            "",
            markdown(errors),
            "",
        ]
    if "robustness" in results:
        cases = "; ".join(f"{k}: {v}" for k, v in ROBUSTNESS_CASES.items() if v)
        extra += [
            "## Robustness (box starts under model mismatch the policies do not know about)",
            "",
            f"Box success [%] over {robust_n} starts per case:",
            "",
            markdown(robustness_table(results["robustness"])),
            "",
            "Median arrival time [s] of the successful flights:",
            "",
            markdown(robustness_table(results["robustness"], "arrival_time")),
            "",
            f"Cases (`evaluate.suites.ROBUSTNESS_CASES`; QuadParams factors under `scale`): {cases}.",
            "",
        ]
    return extra


def board_markdown(
    table: pd.DataFrame,
    extra: list[str],
    command: str,
    *,
    seed: int,
    out: Path,
    hold: float,
    box_n: int,
    delay_n: int,
) -> str:
    """LEADERBOARD.md of the default run (the Courses section apart): the stamp, the definitions, the
    ranked ``table`` and the ``extra`` sections."""
    stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return "\n".join(
        [
            "# Leaderboard",
            "",
            f"Produced {stamp} on {machine_line()} by `{command.strip()}`"
            f" (seed {seed}; per-case tables and plots in `{out}/`). Do not edit by hand.",
            "",
            f"Policies evaluated: {', '.join(table.policy)}.",
            "",
            "Arrival: within 0.1 m of the target at most 0.1 m/s (the environment defaults), the same for every"
            f" policy. Success: arrived, then stayed inside that region for {hold:g} s (arrive and hold;"
            " leaving restarts the clock), without leaving the flight box or exceeding the pitch limit, within"
            f" 20 s + {hold:g} s. Reached once: arrived at least once without failing. Arrival time: the first"
            " arrival. Sweep: the largest delay of the 0-60 ms sweep up to which held success stays >= 98 %;"
            " delay margin: the hover delay margin of the linearised loop."
            " Gap: arrival time over the arrival time of the expert's optimal trajectory (same criterion) minus one;"
            " gap to t_f: over the optimal final time. Sigma: (t_DiffG&C - t) / t_DiffG&C on"
            f" the paper's grid. Box: {box_n} random starts from the paper's box; delay suite: {delay_n}."
            " Ranked by box success, then box median arrival time.",
            "",
            markdown(table),
            "",
            *extra,
        ]
    )


def replace_section(text: str, begin: str, end: str, body: str) -> str:
    """``text`` with ``begin + body + end`` in place of its old section; appended after a blank line if it has none.

    Everything outside the markers is kept byte for byte."""
    block = f"{begin}\n{body.strip()}\n{end}"
    at, stop = text.find(begin), text.find(end)
    if at >= 0 and stop > at:
        return text[:at] + block + text[stop + len(end) :]
    sep = "" if not text else "\n" if text.endswith("\n\n") else "\n\n" if not text.endswith("\n") else "\n"
    return text + sep + block + "\n"


def section_of(text: str, begin: str, end: str) -> str | None:
    """The ``begin`` .. ``end`` block of ``text`` (markers included), or None."""
    at, stop = text.find(begin), text.find(end)
    return text[at : stop + len(end)] if at >= 0 and stop > at else None
