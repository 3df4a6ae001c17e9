"""What a ``train.rl`` rerun may do with the run folder it is given: resume it, or be refused.

A run records :func:`rl_settings` in ``OUT/settings.json`` before it trains
(:mod:`train.run_settings`). :func:`check_rerun` then refuses, before anything is written,
a rerun onto a finished run without ``--overwrite`` (a copy of a shipped 10 M-step run
was replaced by a 512-step one without a word), and a resume from checkpoints made with
other settings without ``--restart`` (another seed, shaping or normalisation resumed
silently and mixed two runs in one model).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

from train.run_settings import SETTINGS_FILE, RerunRefused, check_settings, read_settings, record_settings

__all__ = ["rl_settings", "check_rerun", "prepare_out", "HYPERPARAMETERS_KEY"]

HYPERPARAMETERS_KEY = "hyperparameters (train.rl.HYPERPARAMETERS)"
"""Not an option but code: a run resumed after they changed would mix two trainings too."""


def rl_settings(
    algo: str,
    env: str,
    envs: int,
    seed: int,
    shaping: tuple[float, float, float],
    normalize: bool,
    device: str,
    threads: int,
    checkpoint_every: int,
    hyperparameters: dict[str, Any],
) -> dict[str, Any]:
    """What a run's checkpoints depend on, keyed by the option that sets it (the shaping resolved).

    Left out: ``--steps``, ``--eval-n`` and ``--last``, which act on the whole run at its end,
    so a resume that changes them gives what a fresh run with them would.
    """
    return {
        "--algo": algo,
        "--env": env,
        "--envs": envs,
        "--seed": seed,
        "--shaping": shaping[0],
        "--shaping-speed": shaping[1],
        "--shaping-near": shaping[2],
        "--no-normalize": not normalize,
        "--device": device,
        "--threads": threads,
        "--checkpoint-every": checkpoint_every,
        HYPERPARAMETERS_KEY: hyperparameters,
    }


def _summary_settings(summary: dict[str, Any]) -> dict[str, Any]:
    """The settings a run from before ``settings.json`` reports in its summary, keyed as :func:`rl_settings`."""
    keys = {"algo": "--algo", "envs": "--envs", "seed": "--seed", "threads": "--threads"}
    keys |= {"shaping": "--shaping", "shaping_speed": "--shaping-speed", "shaping_near": "--shaping-near"}
    keys |= {"hyperparameters": HYPERPARAMETERS_KEY}
    found = {option: summary[key] for key, option in keys.items() if key in summary}
    if "normalize" in summary:
        found["--no-normalize"] = not summary["normalize"]
    if "algo" in summary:  # only a course run's summary names its env
        found["--env"] = "waypoints" if "env" in summary else "target"
    return found


def check_rerun(out: Path, settings: dict[str, Any], overwrite: bool = False, restart: bool = False) -> None:
    """Refuse (:class:`~train.run_settings.RerunRefused`) a run at ``out`` that would replace a finished
    run without ``overwrite``, or resume checkpoints made with other ``settings`` without ``restart``.

    Finished: ``summary.json`` is there (written last), or a ``model.zip`` with no checkpoint to resume
    (a copy of a shipped run). ``restart``: the checkpoints are to be deleted, so nothing is resumed.
    """
    summary_file = out / "summary.json"
    resumable = (out / "checkpoints" / "state.json").is_file() and not restart
    if not overwrite and (summary_file.is_file() or ((out / "model.zip").is_file() and not resumable)):
        summary = read_settings(summary_file) or {}
        steps = f"{summary['env_steps']} env steps, " if "env_steps" in summary else ""
        raise RerunRefused(
            f"--out {out} holds a finished run ({steps}{'summary.json' if summary_file.is_file() else 'model.zip'});"
            " pass --overwrite to replace it (the same settings then resume from its checkpoints;"
            " --restart starts afresh)"
        )
    if not resumable:
        return
    remedy = "Rerun with those, or pass --restart to delete its checkpoints and start afresh"
    if check_settings(read_settings(out / SETTINGS_FILE), settings, f"--out {out}: its checkpoints", remedy):
        return
    legacy = _summary_settings(read_settings(summary_file) or {})  # a run from before settings.json
    check_settings(legacy, {k: settings[k] for k in legacy}, f"--out {out}: its checkpoints (summary.json)", remedy)


def prepare_out(out: Path, settings: dict[str, Any], overwrite: bool = False, restart: bool = False) -> None:
    """:func:`check_rerun`, then make ``out`` ready: its checkpoints deleted on ``restart``, and on a fresh
    start ``settings`` recorded, the record every resume of the run is held to."""
    check_rerun(out, settings, overwrite, restart)
    if restart:
        shutil.rmtree(out / "checkpoints", ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    if not (out / "checkpoints" / "state.json").is_file():
        record_settings(out / SETTINGS_FILE, settings)
    elif not (out / SETTINGS_FILE).is_file():  # nothing to compare with: say so rather than resume silently
        print(f"{out} records no settings (a run from before train.rl recorded them): resuming", file=sys.stderr)
