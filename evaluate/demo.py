"""A first look: fly Quad2DTarget-v0 with the cascaded PD reference and show the flights.

Flies the cascaded PD reference controller from the paper's flight-test start
[0, -1.5] to its three targets and from random states of the paper's box,
prints a summary table, and writes the trajectories (CSV) and a plot.

    python -m evaluate.demo [--out outputs/demo] [--episodes 5] [--seed 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd

import quad2d_env  # noqa: F401  (registers Quad2DTarget-v0)
from evaluate.rollout import fly
from evaluate.suites import FLIGHT_TEST_START, FLIGHT_TEST_TARGETS
from policies.cascaded_pd import CascadedPD
from quad2d_env.quad2d_target import Quad2DTargetEnv
from quad2d_env.rendering import plot_trajectory


def _check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse, naming the option, what would otherwise fail in the middle of the flights."""
    if args.episodes < 0:
        parser.error(f"--episodes must be >= 0, got {args.episodes}")
    if args.seed < 0:  # the environment's reset seeds numpy, which takes non-negative seeds only
        parser.error(f"--seed must be >= 0, got {args.seed}")
    # A file at --out or above it would make mkdir fail with a traceback.
    on_disk = next((p for p in (args.out, *args.out.parents) if p.exists()), None)
    if on_disk is not None and not on_disk.is_dir():
        parser.error(f"--out {args.out}: {on_disk} is a file; give a folder for the CSV and PNG files")


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(
        prog="python -m evaluate.demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("outputs/demo"), help="folder for CSV and PNG files")
    parser.add_argument("--episodes", type=int, default=5, help="random starts from the paper's box")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    _check(parser, args)
    args.out.mkdir(parents=True, exist_ok=True)

    env = gym.make("Quad2DTarget-v0")
    base = env.unwrapped
    assert isinstance(base, Quad2DTargetEnv)
    policy = CascadedPD(base.config.params)
    flights: dict[str, pd.DataFrame] = {}
    for xt, zt in FLIGHT_TEST_TARGETS:
        flights[f"flight-test to ({xt:g}, {zt:g})"] = fly(
            env, policy, options={"state": FLIGHT_TEST_START, "target": (xt, zt)}
        )
    for k in range(args.episodes):
        flights[f"paper box, seed {args.seed + k}"] = fly(env, policy, seed=args.seed + k)

    summary = []
    axes = None
    for name, frame in flights.items():
        last = frame.iloc[-2]
        summary.append(
            {
                "flight": name,
                "start (x, z)": f"({frame.x.iloc[0]:.2f}, {frame.z.iloc[0]:.2f})",
                "target (x, z)": "({:.2f}, {:.2f})".format(*frame.attrs["target"]),
                "outcome": "arrived" if last.arrived else ("failed" if last.failed else "time limit"),
                "time [s]": frame.t.iloc[-1],
                "return": frame.reward.sum(),
                "max |pitch| [deg]": np.degrees(frame.theta.abs().max()),
            }
        )
        frame.to_csv(
            args.out / f"{name.replace(' ', '_').replace(',', '').replace('(', '').replace(')', '')}.csv", index=False
        )
        if name.startswith("flight-test"):
            fig = plot_trajectory(
                frame.t.to_numpy(),
                frame[list(quad2d_env.STATE_NAMES)].to_numpy(),
                frame[["u1", "u2"]].to_numpy()[:-1],
                target=frame.attrs["target"],
                label=name.removeprefix("flight-test "),
                axes=axes,
            )
            axes = fig.axes
            axes[0].plot(*frame.attrs["target"], "g+", ms=14, mew=2)
    fig.suptitle("Cascaded PD reference controller, paper's flight-test scenario")
    fig.savefig(args.out / "flight_test.png", dpi=120)
    table = pd.DataFrame(summary)
    table.to_csv(args.out / "summary.csv", index=False)
    with pd.option_context("display.width", 160, "display.max_columns", 20):
        print(table.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    print(f"\ntrajectories (CSV) and plot written to {args.out}/")
    return table


if __name__ == "__main__":
    main()
