"""DAgger for the G&CNet: label the states the network itself flies through, and fine-tune on them.

    python -m train.gcnet_dagger --data data/eps0.2 data/eps0.2_near data/eps0.2_final \\
        --init policies/models/gcnet_eps0.2 --out data/models/gcnet_dagger/gcnet_eps0.2 \\
        --rounds 3 --starts 400 --last 1.5 --label-every 2 --epochs 4 --lr 1e-4 --seed 0

Behaviour cloning sees only states on optimal trajectories; in closed loop the
network drifts slightly off them and is then asked about states it never saw
(covariate shift), most harmfully in the final approach, where a slow creep to
the target sets the tail of the arrival times. Each round here:

1. flies the current network in the environment's batch simulator from
   ``--starts`` random starts in the paper's box (seed ``ROUND_SEED_BASE + 100 *
   seed + round``, never the leaderboard's or the candidate choice's seeds),
   and records its arrival times and optimality gaps against the expert's;
2. takes every ``--label-every``-th control step of the last ``--last`` seconds
   of each flight (``--last 0``: the whole flight) and asks the expert for the
   optimal control there (:func:`expert.relabel.solve_states`, exactly as a dataset
   start is solved, in ``--workers`` processes); failed solves are recorded with
   their cause and never trained on;
3. fine-tunes the network (``train.bc``'s loop and checkpoint) on ``--dataset-rows``
   rows drawn from the datasets' training splits plus every label so far,
   repeated ``--label-weight`` times, validating on the first dataset's split.

Written next to ``--out``: ``OUT.labels.parquet`` (every state asked about, its
round, and the expert's answer or failure), ``OUT.rounds.csv`` (per round: flights,
success, median and p95 gap of the network flown that round, labels, failures,
MAE) and, after each round, ``OUT.roundR.{safetensors,json}``; the last round's
network is also ``OUT``. A killed run, started again with the same command, goes
on from the last finished round (and from the last epoch of a round in progress);
the same command with a larger ``--rounds`` extends a finished run. ``--reuse-labels``
takes an earlier run's labels for a round that asks exactly its states (round 1 of a
run from the same network, seed and window), so trying other fine-tune settings
needs no new expert solves there. ``--dagger-labels PREV.labels.parquet ... [--dagger-rounds N]``
keeps one or more earlier runs' solved labels (rounds 1..N of each) in every fine-tune, at
the same weight as this run's own: a run that starts from a network trained on them does
not forget those states.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from evaluate.references import expert_tf
from evaluate.rollout import fly_batch
from evaluate.suites import box_metrics, box_starts
from expert.dataset import DatasetSpec, dataset_status, load_manifest
from expert.relabel import RELABEL_COLUMNS, solve_states
from policies.gcnet import GCNetPolicy, load_gcnet, model_files, save_gcnet
from quad2d_env import Quad2DConfig
from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES

from .bc import (
    BCConfig,
    bc_settings,
    check_common_args,
    check_eps,
    dagger_pairs,
    load_init,
    load_splits,
    train_gcnet_bc,
    training_metadata,
)

__all__ = ["GCNetDAggerConfig", "visited_states", "round_seed", "run_dagger", "run_provenance", "ROUND_SEED_BASE"]

ROUND_SEED_BASE = 10_000
"""Round starts are drawn with seed ROUND_SEED_BASE + 100 * seed + round: apart from every evaluation seed."""


@dataclass(frozen=True)
class GCNetDAggerConfig:
    rounds: int = 3
    starts: int = 400
    """Closed-loop flights per round, from the paper's box."""
    last: float = 1.5
    """Label the last this many seconds of each flight (0: all of it)."""
    label_every: int = 2
    """Label every this-many-th control step in that window."""
    dataset_rows: int = 2_000_000
    """Rows drawn from the datasets' training splits for each fine-tune (0: all of them)."""
    label_weight: int = 20
    """How many times each DAgger label is repeated in the fine-tune's training set."""
    workers: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("rounds", "starts", "label_every", "label_weight", "workers"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"GCNetDAggerConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if not self.last >= 0 or self.dataset_rows < 0:
            raise ValueError(
                f"GCNetDAggerConfig.last and dataset_rows must be >= 0, got {self.last!r}, {self.dataset_rows!r}"
            )


def round_seed(seed: int, round_num: int) -> int:
    return ROUND_SEED_BASE + 100 * int(seed) + int(round_num)


def visited_states(flights, dt: float, last: float, every: int) -> pd.DataFrame:
    """The relative states to label: every ``every``-th step of the last ``last`` s of each flight.

    A row per state: ``flight``, ``step`` and the state relative to the flight's target.
    The final sample (where the episode ended: arrival or failure) is not a state the
    network acts on, so it is left out.
    """
    rows = []
    for i in range(len(flights)):
        end = int(flights.end[i])
        first = 0 if last <= 0 else max(0, end - int(round(last / dt)))
        steps = np.arange(first, end)[::-1][::every][::-1]  # counted back from the end: always the last step
        rel = flights.states[i, steps].copy()
        rel[:, :2] -= flights.targets[i]
        rows.append(pd.DataFrame({"flight": i, "step": steps, **dict(zip(STATE_NAMES, rel.T))}))
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=["flight", "step", *STATE_NAMES])


def _fly_round(model, config: Quad2DConfig, n: int, seed: int, eps: float) -> tuple:
    """The network's flights from ``n`` box starts and their metrics, gap included (as the leaderboard's box)."""
    starts = box_starts(config, n, seed)
    flights = fly_batch(GCNetPolicy(model), config, starts, np.zeros((n, 2)))
    return flights, box_metrics(flights, config, expert_tf(starts, eps, config=config, progress=False))


def _reused(previous: pd.DataFrame, round_num: int, states: np.ndarray) -> pd.DataFrame | None:
    """The expert's answers from an earlier run's labels, if it asked exactly these states in this round."""
    old = previous[previous["round"] == round_num]
    if len(old) != len(states) or not np.array_equal(old[list(STATE_NAMES)].to_numpy(), states):
        return None
    return old[list(RELABEL_COLUMNS)].reset_index(drop=True)


def run_provenance(data: list[Path], init: Path, command: str, bc: BCConfig) -> dict:
    """The metadata every round's network carries: :func:`train.bc.training_metadata` of this run."""
    manifests = [load_manifest(d) for d in data]
    return training_metadata(data, manifests, command, bc, (init, load_gcnet(init).config.metadata))


def run_dagger(
    data: list[Path],
    init: Path,
    out: Path,
    bc: BCConfig,
    dagger: GCNetDAggerConfig,
    command: str = "",
    config: Quad2DConfig = Quad2DConfig(),
    progress: bool = True,
    reuse: pd.DataFrame | None = None,
    prior: tuple[Path | list[Path], int | None] | None = None,
    allow_mixed_eps: bool = False,
) -> pd.DataFrame:
    """The DAgger loop (see the module docstring); returns the rounds table.

    ``reuse``: the labels of an earlier run (its ``OUT.labels.parquet``); a round that
    asks exactly the states that run asked in the same round (the same start network,
    seed and window: always round 1) takes its answers instead of solving again.
    ``prior``: (an earlier run's labels file or a list of several, the last round of each to keep
    or None for all); those solved labels join this run's own in every fine-tune
    (:func:`train.bc.dagger_pairs`). A network ``init`` made for another eps than the data's is
    refused (``ValueError``) unless ``allow_mixed_eps``: the gaps would be against the other eps's expert.
    """
    missing = [str(f) for f in model_files(init) if not f.is_file()]
    if missing:
        raise FileNotFoundError(f"no G&CNet to start from at {init} (missing {', '.join(missing)})")
    manifest = load_manifest(data[0])
    spec = DatasetSpec.from_json(manifest["spec"])
    eps = spec.eps
    if any(load_manifest(d).get("eps") != eps for d in data[1:]):
        raise ValueError(f"the datasets {[str(d) for d in data]} were solved with different eps")
    mixed = check_eps(load_gcnet(init).config.metadata.get("eps"), eps, allow_mixed_eps, f"the G&CNet {init}")
    library_file = data[0] / "library.npz"
    library = library_file if library_file.is_file() else None
    out.parent.mkdir(parents=True, exist_ok=True)
    labels_path = out.with_name(out.name + ".labels.parquet")
    rounds_path = out.with_name(out.name + ".rounds.csv")
    settings_path = out.with_name(out.name + ".settings.json")
    # Everything but the number of rounds must match to resume: a finished run can be extended.
    settings: dict[str, Any] = {
        "data": [str(d) for d in data],
        "init": str(init),
        "bc": asdict(bc),
        "dagger": {k: v for k, v in asdict(dagger).items() if k != "rounds"},
    }
    earlier = None
    if prior is not None:  # only then, so that the settings of runs without it still match on resume
        files = [prior[0]] if isinstance(prior[0], (str, Path)) else list(prior[0])
        # One file is recorded as before several could be given, so that such runs still resume.
        where = {"path": str(files[0])} if len(files) == 1 else {"paths": [str(f) for f in files]}
        settings["dagger_labels"] = {**where, "rounds": prior[1]}
        per_file = [dagger_pairs(pd.read_parquet(f), prior[1]) for f in files]
        earlier = pd.concat(per_file, ignore_index=True)
    if mixed:  # only then, as for prior: runs without it still resume
        settings["allow_mixed_eps"] = True
    settings = json.loads(json.dumps(settings))  # tuples as the file holds them: lists
    if settings_path.is_file():
        stored = json.loads(settings_path.read_text())
        stored["bc"] = json.loads(json.dumps(bc_settings(stored.get("bc", {}))))  # as the file holds them
        if stored != settings:
            raise ValueError(f"{settings_path} holds another run's settings; delete {out}.* to start afresh")

    def keep_settings() -> None:
        # Written with the run's first result, not before: a start that fails earlier
        # (a bad flag, Ctrl-C in the first solve) leaves nothing to refuse its corrected retry.
        if not settings_path.is_file():
            settings_path.write_text(json.dumps(settings, indent=1))

    labels = pd.read_parquet(labels_path) if labels_path.is_file() else pd.DataFrame()
    rounds = pd.read_csv(rounds_path) if rounds_path.is_file() else pd.DataFrame()
    done = len(rounds)
    if done > dagger.rounds:
        raise ValueError(f"{rounds_path} already has {done} rounds; ask for at least that many (--rounds {done})")
    model = load_gcnet(init if done == 0 else out.with_name(f"{out.name}.round{done}"))
    provenance = run_provenance(data, init, command, bc)

    loaded = [load_splits(d) for d in data]
    train = pd.concat([sp["train"] for sp, _ in loaded], ignore_index=True)[[*STATE_NAMES, *CONTROL_NAMES]]
    val = loaded[0][0]["val"][[*STATE_NAMES, *CONTROL_NAMES]]
    # The MAE table of train.bc: the first dataset's three splits, each other one's test split.
    report_splits = {
        "train": loaded[0][0]["train"],
        "val": loaded[0][0]["val"],
        "test": loaded[0][0]["test"],
        **{f"test:{d.name}": sp["test"] for d, (sp, _) in zip(data[1:], loaded[1:])},
    }
    for r in range(done + 1, dagger.rounds + 1):
        seed = round_seed(dagger.seed, r)
        flights, metrics = _fly_round(model, config, dagger.starts, seed, eps)
        gap = metrics["gap"].to_numpy()
        if not (len(labels) and (labels["round"] == r).any()):  # a resumed round keeps its labels
            asked = visited_states(flights, config.dt, dagger.last, dagger.label_every)
            states = asked[list(STATE_NAMES)].to_numpy()
            answers = _reused(reuse, r, states) if reuse is not None else None
            if answers is None:
                answers = solve_states(states, spec, library, dagger.workers, progress)
            new = pd.concat([asked.assign(round=r), answers], axis=1)
            labels = pd.concat([labels, new], ignore_index=True)
            keep_settings()
            tmp = labels_path.with_name(labels_path.name + ".tmp")
            labels.to_parquet(tmp, index=False)
            tmp.replace(labels_path)
        extra = dagger_pairs(labels, r)  # every solved label so far
        if earlier is not None:
            extra = pd.concat([earlier, extra], ignore_index=True)
        rng = np.random.default_rng(np.random.SeedSequence([dagger.seed, r]))
        base = (
            train
            if not dagger.dataset_rows or dagger.dataset_rows >= len(train)
            else train.iloc[np.sort(rng.choice(len(train), dagger.dataset_rows, replace=False))]
        )
        splits = {"train": pd.concat([base, *[extra] * dagger.label_weight], ignore_index=True), "val": val}
        metadata = {**provenance, "dagger": {**asdict(dagger), "round": r, "labels": len(extra)}}
        if earlier is not None:  # prior given
            per = {} if len(per_file) == 1 else {"pairs_per_file": [len(f) for f in per_file]}
            metadata["dagger_labels"] = {**settings["dagger_labels"], **per, "pairs": len(earlier)}
        round_bc = dataclasses.replace(bc, seed=bc.seed + r)
        model, _, report = train_gcnet_bc(
            splits,
            round_bc,
            metadata,
            progress=progress,
            init=model,
            checkpoint=out.with_name(f"{out.name}.round{r}.checkpoint.pt"),
            report_splits=report_splits,
        )
        model.config.metadata["mae"] = report.to_dict(orient="records")
        save_gcnet(model, out.with_name(f"{out.name}.round{r}"))
        out.with_name(f"{out.name}.round{r}.checkpoint.pt").unlink(missing_ok=True)
        mine = labels[labels["round"] == r]
        test = report.set_index("split").loc["test"]
        row = {
            "round": r,
            "flight_seed": seed,
            "flights": len(metrics),
            "success %": 100 * metrics["success"].mean(),
            "median gap % (flown)": 100 * np.nanmedian(gap),
            "p95 gap % (flown)": 100 * np.nanpercentile(gap, 95),
            "states asked": len(mine),
            "labels failed": int((~mine["solved"]).sum()),
            "labels so far": len(extra),
            "test mae_u1": test["mae_u1"],
            "test mae_u2": test["mae_u2"],
        }
        rounds = pd.concat([rounds, pd.DataFrame([row])], ignore_index=True)
        rounds.to_csv(rounds_path, index=False)
        if progress:
            print(pd.DataFrame([row]).to_string(index=False, float_format=lambda v: f"{v:.4g}"), flush=True)
    final = out.with_name(f"{out.name}.round{dagger.rounds}")
    save_gcnet(load_gcnet(final), out)
    return rounds


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, nargs="+", required=True, help="expert dataset folder(s), one eps")
    parser.add_argument("--init", type=Path, required=True, help="the G&CNet to start from")
    parser.add_argument("--out", type=Path, required=True, help="model path prefix")
    d = GCNetDAggerConfig()
    parser.add_argument("--rounds", type=int, default=d.rounds)
    parser.add_argument("--starts", type=int, default=d.starts, help="flights per round")
    parser.add_argument("--last", type=float, default=d.last, help="label the last this many seconds (0: all)")
    parser.add_argument("--label-every", type=int, default=d.label_every)
    parser.add_argument("--dataset-rows", type=int, default=d.dataset_rows)
    parser.add_argument("--label-weight", type=int, default=d.label_weight)
    parser.add_argument("--workers", type=int, default=d.workers, help="processes for the expert's solves")
    parser.add_argument("--epochs", type=int, default=4, help="fine-tune epochs per round")
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--loss", default="l1", choices=["mse", "l1"])
    parser.add_argument("--schedule", default="cosine", choices=["none", "cosine", "plateau"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda", "auto"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--precision",
        default="fp32",
        choices=["fp32", "bf16"],
        help="bf16: fine-tune under torch.autocast in bfloat16 (weights stay float32)",
    )
    parser.add_argument(
        "--flush-denormal", action="store_true", help="treat denormal floats as zero: several times faster fine-tunes"
    )
    parser.add_argument(
        "--reuse-labels",
        type=Path,
        default=None,
        metavar="LABELS",
        help="an earlier run's OUT.labels.parquet: rounds that ask exactly its states take its answers",
    )
    parser.add_argument(
        "--dagger-labels",
        type=Path,
        nargs="+",
        default=None,
        metavar="LABELS",
        help="one or more earlier runs' OUT.labels.parquet whose solved labels join every fine-tune",
    )
    parser.add_argument(
        "--dagger-rounds",
        type=int,
        default=None,
        help="with --dagger-labels: keep rounds 1..N of each only (default: all)",
    )
    parser.add_argument(
        "--allow-mixed-eps",
        action="store_true",
        help="fine-tune an --init network made for another eps than the data's",
    )
    args = parser.parse_args(argv)
    check_common_args(parser, args)
    if args.flush_denormal:  # before any parallel torch work, so that torch's worker threads inherit it
        torch.set_flush_denormal(True)
    try:
        dagger = GCNetDAggerConfig(
            rounds=args.rounds,
            starts=args.starts,
            last=args.last,
            label_every=args.label_every,
            dataset_rows=args.dataset_rows,
            label_weight=args.label_weight,
            workers=args.workers,
            seed=args.seed,
        )
        bc = BCConfig(
            epochs=args.epochs,
            batch_size=args.batch_size,
            lr=args.lr,
            loss=args.loss,
            schedule=args.schedule,
            seed=args.seed,
            device=args.device,
            threads=args.threads,
            precision=args.precision,
            flush_denormal=args.flush_denormal,
        )
    except ValueError as exc:
        parser.error(str(exc))
    if args.reuse_labels is not None and not args.reuse_labels.is_file():
        parser.error(f"--reuse-labels: no labels file at {args.reuse_labels}")
    if args.dagger_labels is None and args.dagger_rounds is not None:
        parser.error("--dagger-rounds needs --dagger-labels")
    if args.out.is_dir():
        parser.error(f"--out {args.out} is a directory; give a model path prefix such as {args.out / 'gcnet'}")
    # Before run_dagger writes its settings file: the data and the network it starts from.
    for folder in args.data:
        problems = dataset_status(folder)[2]
        if problems:
            parser.error(f"--data: the expert dataset at {folder} is incomplete: {'; '.join(problems)}")
    try:
        check_eps(
            load_init(parser, args.init).config.metadata.get("eps"),
            load_manifest(args.data[0]).get("eps"),
            args.allow_mixed_eps,
            f"--init {args.init}",
        )
    except ValueError as exc:
        parser.error(str(exc))
    reuse = None if args.reuse_labels is None else pd.read_parquet(args.reuse_labels)
    prior = None if args.dagger_labels is None else (args.dagger_labels, args.dagger_rounds)
    command = "python -m train.gcnet_dagger " + " ".join(argv if argv is not None else sys.argv[1:])
    rounds = run_dagger(
        list(args.data),
        args.init,
        args.out,
        bc,
        dagger,
        command,
        reuse=reuse,
        prior=prior,
        allow_mixed_eps=args.allow_mixed_eps,
    )
    print(rounds.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    return rounds


if __name__ == "__main__":
    main()
