"""Behaviour cloning and DAgger with the `imitation` library, on the expert dataset.

    python -m train.imitation_il bc --data data/eps0.2 --out policies/models/bc_imitation_eps0.2 \\
        --trajectories 5000 --epochs 20 --seed 0
    python -m train.imitation_il dagger --data data/eps0.2 --out policies/models/dagger_eps0.2 \\
        --trajectories 5000 --epochs 20 --rounds 8 --episodes 16 --label-every 5 --seed 0

Needs the imitation install (``scripts/setup_env.sh imitation``: imitation 1.0.1,
SB3 2.2.1, gymnasium 0.29).

Both sub-commands train the same network, an SB3 ``ActorCriticPolicy`` with the
G&CNet's architecture: the inputs standardised by the training states' mean and
standard deviation (fixed, part of the model, as in the G&CNet), policy MLP
``pi=[100, 100, 100]`` with Softplus, a linear mean-action layer and a
state-independent Gaussian log std (the value head, ``vf=[]``, is unused by BC).
imitation's ``bc.BC`` minimises the Gaussian's negative log-likelihood of the
expert's action (plus its small entropy bonus, ``ent_weight`` 1e-3); the
deterministic action is the mean, clipped to [0, 1].

``bc``: ``--trajectories`` trajectories drawn (seeded) from the training split of
the paper's 80/10/10 split, converted by :mod:`train.imitation_data`, ``--epochs``
passes of ``bc.BC``.

``dagger``: imitation's ``DAggerTrainer`` driven by the loop below. Round 0 holds
the same expert trajectories (with the same seed, the round-0 policy is the ``bc``
one); every later round flies ``--episodes`` episodes of ``Quad2DTarget-v0``
from the paper's box with the current policy (with probability ``beta`` per step,
imitation's beta schedule, the expert's label is flown instead), asks our CasADi
:class:`~expert.policy.ExpertPolicy` (``label``: independent optimal-control
solves, warm-started from the dataset's ``library.npz``) for the optimal control
at every ``--label-every``-th visited state, adds the labelled states to the
aggregate and trains ``--round-batches`` more BC batches on all of it. A label
the expert cannot give (NaN: no accepted solution) is recorded in
``OUT.failed_labels.csv`` and dropped, never trained on. ``--rollout-env`` flies
the learner in a perturbed environment (JSON of ``gym.make`` overrides, e.g.
``'{"delay": 0.036, "param_noise": {"mass": 0.05}}'``) that the expert does not
know about: DAgger then learns to recover from the states delay and model error
lead to. ``--delay-aware`` makes the expert answer for the state the learner's
command will act on (the visited state carried forward through the env's delay
line) instead of the visited one. ``--final-batches N`` ends either command with N more
batches (dagger: on the whole aggregate) at a learning rate annealed from ``--lr`` to 0.

Written next to ``--out`` (a path prefix): ``OUT.safetensors`` + ``OUT.json`` (the
exported network, loadable without imitation by
:class:`policies.imitation_policy.ImitationPolicy`; the JSON holds the command,
seeds, sample and query counts, wall time), ``OUT.history.csv`` (bc: per epoch)
or ``OUT.rounds.csv``, ``OUT.failed_labels.csv`` and ``OUT.labels.parquet`` (dagger: per
round; every expert label of a learner state, so a new finish needs no new queries), and
``OUT.progress.csv`` (imitation's own training log).

A DAgger run is checkpointed after every round (``OUT.checkpoint.pt``): a killed
run, started again with the same command, resumes at its next round and ends with
the model the uninterrupted run gives (tested). Different settings refuse the
checkpoint rather than mix two runs.

The code is split by responsibility; this module is the command and re-exports the
public names: :mod:`train.imitation_config` (the settings), :mod:`train.imitation_network`
(the policy, BC, the export), :mod:`train.imitation_bc` (the subset, ``bc``),
:mod:`train.imitation_rounds` (the labeller, a round's rollouts) and
:mod:`train.imitation_dagger` (the trainer, the checkpointed loop, ``dagger``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from .imitation_bc import load_subset, train_imitation_bc
from .imitation_config import DAggerConfig, TrainConfig
from .imitation_dagger import AggregatingDAggerTrainer, train_dagger
from .imitation_network import (
    LossMeter,
    ShuffledBatches,
    StandardizeExtractor,
    action_mae,
    anneal,
    export_policy,
    make_bc,
    make_policy,
)
from .imitation_rounds import ExpertLabeler, RoundData, collect_round

__all__ = [
    "TrainConfig",
    "DAggerConfig",
    "StandardizeExtractor",
    "ShuffledBatches",
    "LossMeter",
    "ExpertLabeler",
    "AggregatingDAggerTrainer",
    "RoundData",
    "make_policy",
    "make_bc",
    "anneal",
    "export_policy",
    "action_mae",
    "load_subset",
    "collect_round",
    "train_imitation_bc",
    "train_dagger",
    "main",
]


def _command(sub: str, argv: Sequence[str] | None) -> str:
    args = list(argv) if argv is not None else sys.argv[1:]
    if args[:1] != [sub]:
        args = [sub, *args]
    return "python -m train.imitation_il " + shlex.join(args)


def _add_common(p: argparse.ArgumentParser) -> None:
    d = TrainConfig()
    p.add_argument("--data", type=Path, required=True, help="dataset folder written by python -m expert.dataset")
    p.add_argument("--out", type=Path, required=True, help="model path prefix (.safetensors and .json are written)")
    p.add_argument(
        "--trajectories",
        type=int,
        default=d.trajectories,
        help="expert trajectories from the training split (80 pairs each)",
    )
    p.add_argument(
        "--val-trajectories",
        type=int,
        default=d.val_trajectories,
        help="validation-split trajectories for the reported action MAE",
    )
    p.add_argument("--epochs", type=int, default=d.epochs, help="BC passes over the expert pairs")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--ent-weight", type=float, default=d.ent_weight)
    p.add_argument("--l2-weight", type=float, default=d.l2_weight)
    p.add_argument("--hidden", type=int, nargs="+", default=list(d.hidden))
    p.add_argument("--seed", type=int, default=d.seed, help="subset, weights, shuffling and rollouts")
    p.add_argument("--threads", type=int, default=d.threads, help="torch CPU threads")
    p.add_argument(
        "--final-batches",
        type=int,
        default=d.final_batches,
        help="batches after the last epoch (bc) or round (dagger) with the lr annealed to 0 (cosine)",
    )
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    p.add_argument(
        "--name",
        default=None,
        help="the model's display name, stored with it (default: BC-imitation(eps=E) / DAgger(eps=E))",
    )


def _train_config(a: argparse.Namespace) -> TrainConfig:
    return TrainConfig(
        trajectories=a.trajectories,
        val_trajectories=a.val_trajectories,
        epochs=a.epochs,
        batch_size=a.batch_size,
        lr=a.lr,
        ent_weight=a.ent_weight,
        l2_weight=a.l2_weight,
        hidden=tuple(a.hidden),
        seed=a.seed,
        threads=a.threads,
        final_batches=a.final_batches,
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.imitation_il", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p_bc = sub.add_parser("bc", help="imitation's behaviour cloning on the expert dataset")
    _add_common(p_bc)
    p_dg = sub.add_parser("dagger", help="imitation's DAgger with the CasADi expert labelling visited states")
    _add_common(p_dg)
    d = DAggerConfig()
    p_dg.add_argument("--rounds", type=int, default=d.rounds, help="rounds after round 0 (the dataset)")
    p_dg.add_argument("--episodes", type=int, default=d.episodes, help="episodes flown per round")
    p_dg.add_argument("--label-every", type=int, default=d.label_every, help="label every k-th visited state")
    p_dg.add_argument(
        "--round-batches", type=int, default=d.round_batches, help="BC batches on the aggregate after each round"
    )
    p_dg.add_argument(
        "--beta-rampdown",
        type=int,
        default=d.beta_rampdown,
        help="imitation LinearBetaSchedule rounds (1: learner only after round 0)",
    )
    p_dg.add_argument(
        "--max-episode-time",
        type=float,
        default=d.max_episode_time,
        help="cap on a DAgger episode, s (default: the environment's)",
    )
    p_dg.add_argument(
        "--rollout-env",
        type=json.loads,
        default={},
        help="gym.make overrides for the learner's rollouts as JSON, e.g. '{\"delay\": 0.036}', "
        "or a JSON list of them (episode i flies in entry i mod length)",
    )
    p_dg.add_argument(
        "--delay-aware",
        action="store_true",
        help="label the state each command will act on: the visited state carried forward "
        "through the rollout env's delay line",
    )
    return parser


def _train_dagger_args(argv: Sequence[str]) -> tuple:
    """``train_dagger``'s positional arguments for a ``dagger`` command line (without the program name)."""
    a = _parser().parse_args(argv)
    dagger = DAggerConfig(
        rounds=a.rounds,
        episodes=a.episodes,
        label_every=a.label_every,
        round_batches=a.round_batches,
        beta_rampdown=a.beta_rampdown,
        max_episode_time=a.max_episode_time,
        rollout_env=a.rollout_env,
        delay_aware=a.delay_aware,
    )
    return a.data, a.out, _train_config(a), dagger, _command("dagger", argv), not a.no_progress, a.name


def main(argv: Sequence[str] | None = None) -> dict:
    parser = _parser()
    args = parser.parse_args(argv)
    argv = list(argv) if argv is not None else sys.argv[1:]
    try:
        if args.command == "bc":
            meta = train_imitation_bc(
                args.data,
                args.out,
                _train_config(args),
                _command("bc", argv),
                progress=not args.no_progress,
                name=args.name,
            )
        else:
            meta = train_dagger(*_train_dagger_args(argv))
    except (FileNotFoundError, ValueError) as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    summary = {
        k: meta[k]
        for k in ("name", "trajectories", "samples", "expert_queries", "val_mae_u1", "val_mae_u2", "wall_s")
        if k in meta
    }
    summary.update({k: meta[k] for k in ("failed_labels", "env_steps", "resumes") if k in meta})
    print(json.dumps({"model": str(args.out), **summary}))
    return meta


if __name__ == "__main__":
    main()
