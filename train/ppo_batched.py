"""PPO on the native batch at the environment's speed: ``python -m train.ppo_batched``.

    python -m train.ppo_batched --steps 200000000 --out runs/ppo_batched        # the recipe's settings
    python -m train.recipe recipes/ppo_batched.toml                              # the same, as shipped

Why a lean PPO in the project (``train/batched/``) rather than a library: skrl 2.1.1, TorchRL
0.15 and rl-games 1.6.5 all install here (pip, torch 2.13 CPU), but each wraps the environment in
its own per-step machinery (skrl's memory and preprocessors, TorchRL's TensorDicts, rl-games's
Ray-era runner and YAML configs), adds tensorboard or tensordict to the dependencies, and saves
its own pickled agents; none saves a policy the evaluation flies without it, records the run's
settings for a refused rerun, or restarts its envs at checkpoints so that a killed run resumes to
the same weights. What remains is about 300 lines: a rollout of ``(T, N)`` tensors over every
drone at once, vectorised GAE, clipped-surrogate minibatch epochs, running observation
statistics, a sigmoid-squashed Gaussian on the [0, 1] throttles, all seeded. benchmarks/
bench_rl_throughput.py measures it against SB3's PPO on the same env; docs in
:mod:`train.batched`.

SB3 stays: ``python -m train.rl`` trains and ships its PPO and SAC as before.

A killed run resumes from its last checkpoint when the same command is run again; a rerun with
other settings is refused naming what differs (``--restart`` deletes the checkpoints), and a
finished run is refused unless ``--overwrite`` (the same settings then resume, to a larger
``--steps`` say). Every option below is recorded in ``OUT/settings.json`` except ``--steps``,
``--val-n``, ``--report-n`` and the rerun flags, which act on the run's end.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from policies.model_files import json_safe
from train.batched.run import train
from train.batched.select import VALIDATION_N
from train.batched.settings import SETTING_HELP, PPOSettings
from train.run_settings import RerunRefused

__all__ = ["main", "parse_settings"]

_TUPLES = {"hidden": int, "delays": float}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.ppo_batched", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, required=True, help="env steps (control periods of all drones)")
    parser.add_argument("--out", type=Path, required=True, help="the run folder")
    parser.add_argument("--val-n", type=int, default=VALIDATION_N, help="validation box starts per checkpoint")
    parser.add_argument("--report-n", type=int, default=200, help="leaderboard box starts for the summary (0: none)")
    parser.add_argument("--overwrite", action="store_true", help="replace a finished run at --out")
    parser.add_argument("--restart", action="store_true", help="delete OUT/checkpoints and start afresh")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    defaults = PPOSettings()
    for f in dataclasses.fields(PPOSettings):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        if f.name in _TUPLES:
            parser.add_argument(flag, type=_TUPLES[f.name], nargs="+", default=list(default), help=SETTING_HELP[f.name])
        else:
            parser.add_argument(flag, type=type(default), default=default, help=f"{SETTING_HELP[f.name]} ({default})")
    return parser


def parse_settings(args: argparse.Namespace) -> PPOSettings:
    """The settings the parsed options name (tuples for the list options)."""
    values: dict[str, Any] = {f.name: getattr(args, f.name) for f in dataclasses.fields(PPOSettings)}
    for name in _TUPLES:
        values[name] = tuple(values[name])
    return PPOSettings(**values)


def _check(parser: argparse.ArgumentParser, args: argparse.Namespace, settings: PPOSettings) -> None:
    """Every option checked before any work, each refusal naming its option."""
    for name in ("steps", "val_n"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.report_n < 0:
        parser.error(f"--report-n must be >= 0, got {args.report_n}")
    problems = settings.check()
    if problems:
        parser.error("; ".join(f"--{name.replace('_', '-')} {why}" for name, why in problems))
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out} is a file; give a run folder")


def main(argv: list[str] | None = None) -> dict:
    parser = _parser()
    args = parser.parse_args(argv)
    settings = parse_settings(args)
    _check(parser, args, settings)
    command = "python -m train.ppo_batched " + " ".join(argv if argv is not None else sys.argv[1:])
    try:
        summary = train(
            settings,
            args.steps,
            args.out,
            val_n=args.val_n,
            report_n=args.report_n,
            overwrite=args.overwrite,
            restart=args.restart,
            progress=not args.quiet,
            command=command,
        )
    except RerunRefused as exc:  # raised before anything is written
        parser.error(str(exc))
    print(json.dumps(json_safe({k: v for k, v in summary.items() if k != "settings"}), indent=2, default=str))
    return summary


if __name__ == "__main__":
    main()
