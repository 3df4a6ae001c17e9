"""The leaderboard's figures: one per suite flown, drawn from the suites' tables (:func:`plot_results`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quad2d_env.config import Quad2DConfig

from . import suites as S
from .leaderboard_tables import robustness_table

__all__ = ["plot_results"]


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

    written: list[Path] = []
    if "sigma-grid" in results:
        written += _sigma_grid(plt, results["sigma-grid"], out)
    if "flight-test" in results:
        if paths is None:
            paths = S.flight_path_plan(policies, config).run(policies)
        written.append(_flight_test(plt, policies, paths, out))
    if "box" in results:
        written.append(_box(plt, results["box"], out))
    if "delay" in results:
        written.append(_delay(plt, results["delay"], out))
    if "delay-sweep" in results:
        written.append(_delay_sweep(plt, results["delay-sweep"], margins, out))
    if "robustness" in results:
        written.append(_robustness(plt, results["robustness"], out))
    return written


def _save(plt: Any, fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _sigma_grid(plt: Any, grid: pd.DataFrame, out: Path) -> list[Path]:
    """Sigma heatmaps against DiffG&C, one per other policy (none when DiffG&C flew alone)."""
    names = [n for n in grid.policy.unique() if n != "DiffG&C"]
    if not names:
        return []
    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 3.8), squeeze=False, constrained_layout=True)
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
    return [_save(plt, fig, out / "sigma_grid.png")]


def _flight_test(plt: Any, policies: Mapping[str, Callable], paths: Mapping[str, list], out: Path) -> Path:
    fig, axes = plt.subplots(1, 3, figsize=(14, 4), constrained_layout=True)
    for name in policies:
        for ax, xz in zip(axes, paths[name]):
            ax.plot(xz[:, 0], xz[:, 1], label=name)
    for ax, tg in zip(axes, S.FLIGHT_TEST_TARGETS):
        ax.plot(*tg, "g+", ms=14, mew=2)
        ax.set(title=f"flight test to ({tg[0]:g}, {tg[1]:g})", xlabel="x [m]", ylabel="z [m]", aspect="equal")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return _save(plt, fig, out / "flight_test.png")


def _box(plt: Any, box: pd.DataFrame, out: Path) -> Path:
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
    return _save(plt, fig, out / "box.png")


def _delay(plt: Any, d: pd.DataFrame, out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    for name, g in d[d.suite == "box"].groupby("policy", sort=False):
        s = g.groupby("delay_ms").success.mean() * 100
        ax.plot(s.index, s.to_numpy(), "o-", label=name)
    ax.set(xlabel="actuation delay [ms]", ylabel="box success [%]", title="robustness to delay")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(plt, fig, out / "delay.png")


def _delay_sweep(plt: Any, sweep: pd.DataFrame, margins: Mapping[str, float] | None, out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for name, g in sweep.groupby("policy", sort=False):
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
    return _save(plt, fig, out / "delay_sweep.png")


def _robustness(plt: Any, robust: pd.DataFrame, out: Path) -> Path:
    table = robustness_table(robust)
    fig, ax = plt.subplots(figsize=(3.0 + 0.9 * (table.shape[1] - 1), 3.0 + 0.45 * len(table)), constrained_layout=True)
    values = table.drop(columns="policy").to_numpy(float)
    ax.imshow(values, cmap="RdYlGn", vmin=0, vmax=100, aspect="auto")
    for (i, j), v in np.ndenumerate(values):
        ax.text(j, i, f"{v:.0f}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(values.shape[1]), table.columns[1:], rotation=35, ha="right", fontsize=8)
    ax.set_yticks(range(len(table)), table.policy, fontsize=8)
    ax.set_title("box success [%] under model mismatch")
    return _save(plt, fig, out / "robustness.png")
