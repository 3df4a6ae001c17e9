"""The README's main command: the paper's evaluation with the shipped models, or everything from scratch.

    python -m evaluate.main                      # shipped G&CNets, DiffG&C, references from the expert
    python -m evaluate.main --from-scratch --trajectories 2000 --epochs 20
                                                 # expert dataset -> behaviour cloning -> the same evaluation

Default: the leaderboard of every shipped controller (G&CNets, DiffG&C, the
expert, cascaded PD, and the imitation and RL baselines) over the paper's suites
(flight test, sigma grid, box, delay) and the robustness suite, printed, with
CSV tables and plots in ``--out``. With
``--from-scratch`` it first solves ``--trajectories`` optimal problems per eps
with the CasADi expert, trains a G&CNet on each and evaluates those instead
of the shipped ones (everything under ``--out``).

Resumable: rerun the same command after an interruption or a failed step. A complete
dataset is not solved again (an incomplete one resumes where it stopped), a network
trained with the same ``--epochs`` and ``--seed`` on the same dataset is reused (an
interrupted training resumes from its checkpoint), and the leaderboard runs again. A
dataset or network in ``--out`` made with other settings is refused before any work,
naming the options that differ; so is an option the leaderboard would refuse. A step
that fails stops the command with its name and exit status, without a traceback.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from policies.gcnet import model_files

from .leaderboard import BOX_N, argv_problem, out_folder_problem
from .registry import available_policies, shipped_gcnet

EPS = (0.2, 0.5)


@dataclass(frozen=True)
class Step:
    """One command of the pipeline: its name in messages, its arguments after ``python``, and why it is
    skipped (None: it runs)."""

    name: str
    argv: list[str]
    done: str | None = None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m evaluate.main", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("outputs/main"))
    parser.add_argument("--from-scratch", action="store_true", help="regenerate data and models first")
    parser.add_argument("--trajectories", type=int, default=2000, help="per eps, with --from-scratch")
    parser.add_argument("--epochs", type=int, default=20, help="with --from-scratch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--box-n", type=int, default=BOX_N, help="box starts (default %(default)s)")
    parser.add_argument("--delay-n", type=int, default=100)
    parser.add_argument("--robust-n", type=int, default=100, help="box starts per robustness case")
    parser.add_argument("--grid", type=int, nargs=2, default=(10, 6), metavar=("NX", "NZ"))
    parser.add_argument("--policies", nargs="+", default=None, help="default: every controller")
    parser.add_argument("--write", action="store_true", help="also update LEADERBOARD.md (not with --from-scratch)")
    parser.add_argument(
        "--workers", type=int, default=None, help="processes for the leaderboard's flights (default: every core)"
    )
    return parser


def _board(args: argparse.Namespace, models: Path | None, policies: bool = True) -> list[str]:
    """The leaderboard's arguments: ``--models`` and ``--policies`` when given (the pre-flight check of
    ``--from-scratch`` leaves both out: the models are not trained yet)."""
    board = ["--out", str(args.out / "leaderboard"), "--seed", str(args.seed), "--box-n", str(args.box_n)]
    board += ["--delay-n", str(args.delay_n), "--robust-n", str(args.robust_n), "--grid", *map(str, args.grid)]
    if args.policies and policies:
        board += ["--policies", *args.policies]
    if args.workers is not None:
        board += ["--workers", str(args.workers)]
    if models is not None:
        board += ["--models", str(models)]
    if args.write:
        board.append("--write")
    return board


def _check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Every refusal before any work (``parser.error``, naming the option): this command's own options,
    then the leaderboard's, as the leaderboard itself would refuse them at the end of the pipeline."""
    if args.trajectories < 10:
        parser.error(f"--trajectories must be >= 10, got {args.trajectories}")
    if args.epochs < 1:
        parser.error(f"--epochs must be >= 1, got {args.epochs}")
    problem = out_folder_problem(args.out)
    if problem:
        parser.error(f"--out {args.out}: {problem}; give a folder")
    if args.write and args.from_scratch:
        parser.error(
            "--write with --from-scratch: LEADERBOARD.md holds the shipped controllers' board; leave out --write"
            f" (the tables are in {args.out / 'leaderboard'})"
        )
    if args.from_scratch and args.policies:
        known = set(available_policies(args.out / "models")) | {f"G&CNet(eps={eps:g})" for eps in EPS}
        unknown = [name for name in args.policies if name not in known]
        if unknown:
            parser.error(f"--policies: unknown {unknown}; with --from-scratch, available: {sorted(known)}")
    problem = argv_problem(_board(args, None, policies=not args.from_scratch))
    if problem:
        parser.error(problem)


def _json(parser: argparse.ArgumentParser, path: Path) -> dict[str, Any] | None:
    """The JSON file at ``path``, None where there is none; an unreadable one is refused."""
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        parser.error(f"--out: {path} is unreadable ({exc}); delete it to make it afresh")


def _model_differs(meta: dict[str, Any] | None, args: argparse.Namespace, key: str) -> list[str]:
    """What keeps a network in ``--out`` from being this command's: the options that differ."""
    if meta is None:
        return ["its files are incomplete"]
    made = meta.get("metadata", {})
    bc, keys = made.get("bc", {}), made.get("provenance", {}).get("manifest_keys")
    differs = [f"--epochs {args.epochs}: it trained {bc.get('epochs')}"] if bc.get("epochs") != args.epochs else []
    if bc.get("seed") != args.seed:
        differs.append(f"--seed {args.seed}: it trained with seed {bc.get('seed')}")
    if keys != [key]:
        differs.append(f"--trajectories {args.trajectories} --seed {args.seed}: it trained on another dataset")
    return differs


def _scratch_steps(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[Step]:
    """The dataset and training step per eps, each done where its output is in ``--out`` with this command's
    settings; a dataset or network there of other settings is refused (``parser.error``), naming the options."""
    from expert.dataset_spec import DatasetSpec

    steps = []
    for eps in EPS:
        data, model = args.out / "data" / f"eps{eps:g}", shipped_gcnet(eps, args.out / "models")
        key = DatasetSpec(n=args.trajectories, eps=eps, seed=args.seed).content_key()  # what expert.dataset makes
        manifest = _json(parser, data / "manifest.json")
        if manifest is not None and manifest.get("content_key") != key:
            spec = manifest.get("spec", {})
            parser.error(
                f"--trajectories {args.trajectories} --seed {args.seed}: {data} holds another dataset (n"
                f" {spec.get('n')}, seed {spec.get('seed')}); choose another --out, or delete it to solve afresh"
            )
        complete = manifest is not None and manifest.get("complete")
        solve = ["-m", "expert.dataset", "--n", str(args.trajectories), "--eps", f"{eps:g}", "--seed", str(args.seed)]
        steps.append(
            Step(f"expert dataset (eps {eps:g})", [*solve, "--out", str(data)], "complete" if complete else None)
        )
        weights, meta = model_files(model)
        trained = None
        if weights.exists() or meta.exists():
            differs = _model_differs(_json(parser, meta) if weights.exists() else None, args, key)
            if differs:
                parser.error(
                    f"the network at {weights} was not made by this command ({'; '.join(differs)}); choose another"
                    " --out, or delete its files to train afresh"
                )
            trained = "trained with the same settings"
        train = ["-m", "train.bc", "--data", str(data), "--out", str(model), "--epochs", str(args.epochs)]
        steps.append(Step(f"behaviour cloning (eps {eps:g})", [*train, "--seed", str(args.seed)], trained))
    return steps


def _run(parser: argparse.ArgumentParser, step: Step, number: int, total: int) -> None:
    """Run ``step`` (or say why not); a failure exits with its status and a message naming the step."""
    name = f"step {number} of {total}, {step.name}"
    if step.done is not None:
        print(f"{name}: skipped ({step.done}): python {' '.join(step.argv)}", flush=True)
        return
    print(f"{name}\n$ python {' '.join(step.argv)}", flush=True)
    interrupted = False
    with subprocess.Popen([sys.executable, *step.argv]) as child:
        while child.returncode is None:
            try:
                child.wait()
            except KeyboardInterrupt:  # the child got the same Ctrl-C: let it stop cleanly (datasets resume exactly)
                interrupted = True
    if child.returncode != 0 or interrupted:
        _fail(parser, name, child.returncode, interrupted)


def _fail(parser: argparse.ArgumentParser, name: str, code: int, interrupted: bool) -> NoReturn:
    what = "was interrupted" if interrupted else f"failed with exit status {code} (its messages are above)"
    status = 130 if interrupted else code if code > 0 else 128 - code  # -N: killed by signal N
    parser.exit(status, f"{parser.prog}: error: {name} {what}; rerun the same command to resume from it\n")


def main(argv: list[str] | None = None) -> None:
    parser = _parser()
    args = parser.parse_args(argv)
    _check(parser, args)
    steps = _scratch_steps(parser, args) if args.from_scratch else []
    models = args.out / "models" if args.from_scratch else None
    steps.append(Step("leaderboard", ["-m", "evaluate.leaderboard", *_board(args, models)]))
    for number, step in enumerate(steps, 1):
        _run(parser, step, number, len(steps))


if __name__ == "__main__":
    main()
