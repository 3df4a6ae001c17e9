"""imitation's DAgger with our CasADi expert as the labeller (the ``dagger`` sub-command).

Round 0 trains on the expert dataset's subset; every later round flies the
learner (:func:`~train.imitation_rounds.collect_round`), adds the labelled states
to the aggregate and trains more BC batches on all of it. :func:`train_dagger`
checkpoints the run after every round (``OUT.checkpoint.pt``), so the same call
after a crash resumes at the next round and ends with the model an uninterrupted
run gives.
"""

from __future__ import annotations

import functools
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from imitation.algorithms import bc
from imitation.algorithms.dagger import DAggerTrainer, LinearBetaSchedule, NeedsDemosException
from imitation.data import types
from imitation.util import logger as imit_logger
from stable_baselines3.common.vec_env import DummyVecEnv
from tqdm.auto import tqdm

from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES

from .imitation_bc import _flat, _now, _prepare, _versions
from .imitation_config import DAggerConfig, TrainConfig, _make_env
from .imitation_network import LossMeter, ShuffledBatches, action_mae, anneal, export_policy, make_bc, make_policy
from .imitation_rounds import ExpertLabeler, RoundData, collect_round

__all__ = ["AggregatingDAggerTrainer", "train_dagger"]


class AggregatingDAggerTrainer(DAggerTrainer):
    """imitation's ``DAggerTrainer`` with the demonstrations handed over in memory.

    The stock trainer reads each round's demonstrations back from one HuggingFace
    dataset directory per trajectory and feeds BC through a per-sample collating
    ``DataLoader``; with 10^5-10^6 pairs per round that dominates the run. Here
    :meth:`add_demonstrations` stores the current round's trajectories, and the
    aggregate of all rounds (``rollout.flatten_trajectories``) reaches ``bc.BC`` as
    :class:`ShuffledBatches`. Rounds, the beta schedule and ``extend_and_update``
    (train the BC on the aggregate, advance the round) are imitation's.
    """

    def __init__(self, *, shuffle_seed: int = 0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._round_demos: dict[int, list[types.Trajectory]] = {}
        self._obs_parts: list[np.ndarray] = []
        self._act_parts: list[np.ndarray] = []
        self._shuffle_seed = int(shuffle_seed)

    def aggregate_parts(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The labelled (obs, acts) arrays of every round loaded into BC so far, one pair per round."""
        return list(self._obs_parts), list(self._act_parts)

    def restore(self, round_num: int, obs_parts: Sequence[np.ndarray], act_parts: Sequence[np.ndarray]) -> None:
        """Continue a run whose rounds ``0 .. round_num - 1`` hold the aggregate ``obs_parts``/``act_parts``.

        The BC policy's weights and optimiser are restored by the caller; the
        trajectories of those rounds are not kept (training needs only the pairs).
        """
        if len(obs_parts) != round_num or len(act_parts) != round_num:
            raise ValueError(
                f"restoring round {round_num} needs {round_num} aggregate parts, "
                f"got {len(obs_parts)} and {len(act_parts)}"
            )
        self.round_num = int(round_num)
        self._last_loaded_round = self.round_num - 1
        self._obs_parts = [np.asarray(o, dtype=np.float32) for o in obs_parts]
        self._act_parts = [np.asarray(a, dtype=np.float32) for a in act_parts]
        self._round_demos = {}

    def add_demonstrations(self, trajectories: Sequence[types.Trajectory]) -> None:
        """Add expert-labelled trajectories to the current round."""
        self._round_demos.setdefault(self.round_num, []).extend(trajectories)

    @property
    def total_samples(self) -> int:
        """Labelled pairs loaded into BC so far."""
        return int(sum(len(p) for p in self._obs_parts))

    def _try_load_demos(self) -> None:
        if self._last_loaded_round < self.round_num:
            for r in range(self._last_loaded_round + 1, self.round_num + 1):
                obs, acts = _flat(self._round_demos.pop(r, []))
                self._obs_parts.append(obs)
                self._act_parts.append(acts)
            if not self.total_samples:
                raise NeedsDemosException(f"no demonstrations up to round {self.round_num}")
            self.bc_trainer.set_demonstrations(
                ShuffledBatches(
                    np.concatenate(self._obs_parts),
                    np.concatenate(self._act_parts),
                    self.batch_size,
                    seed=self._shuffle_seed + self.round_num,
                )
            )
            self._last_loaded_round = self.round_num


def _labels_frame(obs_parts: Sequence[np.ndarray], act_parts: Sequence[np.ndarray]) -> pd.DataFrame:
    """The expert's labels of the learner's states (rounds 1..), one row per pair: what DAgger paid for.

    Round 0 (the dataset subset) is left out: it is already on disk.
    """
    frames = [
        pd.DataFrame(
            {
                "round": np.full(len(o), r, dtype=np.int32),
                **{name: o[:, k] for k, name in enumerate(STATE_NAMES)},
                **{name: a[:, k] for k, name in enumerate(CONTROL_NAMES)},
            }
        )
        for r, (o, a) in enumerate(zip(obs_parts, act_parts))
        if r > 0
    ]
    columns = ["round", *STATE_NAMES, *CONTROL_NAMES]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)


def _round_seed(seed: int, round_num: int) -> int:
    return int(np.random.SeedSequence(int(seed), spawn_key=(10, int(round_num))).generate_state(1)[0])


def _checkpoint_settings(data: str | Path, config: TrainConfig, dagger: DAggerConfig) -> dict:
    return {"data": str(data), "train": asdict(config), "dagger": asdict(dagger)}


def _read_progress(path: Path) -> pd.DataFrame | None:
    try:
        return pd.read_csv(path) if path.is_file() and path.stat().st_size else None
    except pd.errors.EmptyDataError:
        return None


def _default_expert(data: str | Path, manifest: dict) -> Any:
    """``ExpertPolicy(eps, K)`` of the dataset, warm-started by its ``library.npz`` when present."""
    from expert.policy import ExpertPolicy
    from expert.warmstart import SolutionLibrary

    lib_path = Path(data) / "library.npz"
    library = SolutionLibrary.load(lib_path) if lib_path.is_file() else None
    return ExpertPolicy(eps=float(manifest["eps"]), K=int(manifest.get("K", 81)), library=library)


@dataclass
class _DAggerRun:
    """One DAgger run's trainers and the state it carries from round to round (what the checkpoint holds)."""

    trainer: AggregatingDAggerTrainer
    bc_trainer: bc.BC
    meter: LossMeter
    logger: imit_logger.HierarchicalLogger
    labeler: ExpertLabeler
    venv: DummyVecEnv
    config: TrainConfig
    dagger: DAggerConfig
    checkpoint: Path
    settings: dict
    progress_csv: Path
    start: float
    mix_rng: np.random.Generator = field(init=False)
    rows: list[dict] = field(default_factory=list)
    failed: list[dict] = field(default_factory=list)
    progress_parts: list[pd.DataFrame] = field(default_factory=list)
    first: int = 0
    resumes: int = 0

    def __post_init__(self) -> None:
        self.mix_rng = np.random.default_rng(np.random.SeedSequence(self.config.seed, spawn_key=(11,)))

    def resume(self) -> None:
        """Continue from ``checkpoint`` if it exists; ``ValueError`` if another run's settings wrote it."""
        if not self.checkpoint.is_file():
            return
        ck = torch.load(self.checkpoint, map_location="cpu", weights_only=False)
        if ck.get("settings") != self.settings:
            raise ValueError(
                f"{self.checkpoint} was written by a run with other settings {ck.get('settings')}; "
                "delete it to start afresh"
            )
        self.first, self.rows, self.failed = ck["round"], ck["rows"], ck["failed"]
        self.trainer.policy.load_state_dict(ck["policy"])
        self.bc_trainer.optimizer.load_state_dict(ck["optimizer"])
        self.trainer.restore(self.first, ck["obs_parts"], ck["act_parts"])
        self.mix_rng.bit_generator.state = ck["mix_rng"]
        self.labeler.queries, self.labeler.failures, self.labeler.seconds = ck["labeler"]
        self.progress_parts = [pd.DataFrame(p) for p in ck["progress"]]
        self.resumes = ck["resumes"] + 1
        self.start -= ck["elapsed_s"]

    def train_round(
        self,
        r: int,
        demonstrations: Sequence[types.Trajectory],
        n_demo_samples: int,
        val_obs: np.ndarray,
        val_acts: np.ndarray,
        progress: bool,
    ) -> dict:
        """Round ``r``: collect (round 0: the dataset subset), train, and append the round's table row."""
        round_start = time.perf_counter()
        trainer, dagger = self.trainer, self.dagger
        beta = float(trainer.beta_schedule(trainer.round_num))
        if r == 0:
            # Round 0: the expert's own demonstrations, the dataset subset (beta = 1 by construction).
            trainer.add_demonstrations(demonstrations)
            round_data = RoundData(samples=n_demo_samples)
            kwargs: dict[str, Any] = {"n_epochs": self.config.epochs}
        else:
            round_data = collect_round(
                trainer.bc_trainer.policy,
                self.venv,
                self.labeler,
                dagger,
                beta,
                self.mix_rng,
                _round_seed(self.config.seed, r),
                r,
            )
            trainer.add_demonstrations(round_data.trajectories)
            kwargs = {"n_batches": dagger.round_batches}
        self.meter.take()
        trainer.extend_and_update({**kwargs, "log_rollouts_venv": None, "progress_bar": progress and r == 0})
        if r == dagger.rounds:  # the last round: settle the weights on the whole aggregate
            anneal(self.bc_trainer, self.config)
        loss = self.meter.take()
        mae = action_mae(trainer.bc_trainer.policy, val_obs, val_acts)
        self.failed.extend(round_data.failed)
        self.rows.append(
            {
                "round": r,
                "beta": beta,
                "episodes": round_data.episodes,
                "arrived": round_data.arrived,
                "env_steps": round_data.env_steps,
                "expert_queries": round_data.queries,
                "new_samples": round_data.samples,
                "failed_labels": len(round_data.failed),
                "expert_steps": round_data.expert_steps,
                "total_samples": trainer.total_samples,
                "loss": loss,
                "val_mae_u1": mae[0],
                "val_mae_u2": mae[1],
                "wall_s": round(time.perf_counter() - round_start, 2),
                "elapsed_s": round(time.perf_counter() - self.start, 2),
            }
        )
        return self.rows[-1]

    def progress_frames(self) -> list[pd.DataFrame]:
        """imitation's training log: the parts of earlier (resumed) runs, then this run's."""
        this_run = _read_progress(self.progress_csv)
        return self.progress_parts + ([] if this_run is None else [this_run])

    def save(self, next_round: int) -> None:
        """Checkpoint the run so that it resumes at ``next_round``."""
        obs_parts, act_parts = self.trainer.aggregate_parts()
        tmp = self.checkpoint.with_name(self.checkpoint.name + ".tmp")
        torch.save(
            {
                "settings": self.settings,
                "round": next_round,
                "rows": self.rows,
                "failed": self.failed,
                "policy": self.trainer.policy.state_dict(),
                "optimizer": self.bc_trainer.optimizer.state_dict(),
                "obs_parts": obs_parts,
                "act_parts": act_parts,
                "mix_rng": self.mix_rng.bit_generator.state,
                "labeler": (self.labeler.queries, self.labeler.failures, self.labeler.seconds),
                "progress": [p.to_dict("list") for p in self.progress_frames()],
                "resumes": self.resumes,
                "elapsed_s": time.perf_counter() - self.start,
            },
            tmp,
        )
        tmp.replace(self.checkpoint)  # a run killed while saving resumes from the previous round

    def write_outputs(self, out: Path) -> None:
        """``OUT.rounds.csv``, ``OUT.failed_labels.csv``, ``OUT.labels.parquet`` and ``OUT.progress.csv``."""
        pd.DataFrame(self.rows).to_csv(out.with_name(out.name + ".rounds.csv"), index=False)
        pd.DataFrame(self.failed, columns=["round", "episode", "step", *STATE_NAMES]).to_csv(
            out.with_name(out.name + ".failed_labels.csv"), index=False
        )
        _labels_frame(*self.trainer.aggregate_parts()).to_parquet(
            out.with_name(out.name + ".labels.parquet"), index=False
        )
        parts = self.progress_frames()
        if parts:
            pd.concat(parts, ignore_index=True).to_csv(out.with_name(out.name + ".progress.csv"), index=False)


def _start_run(
    data: str | Path,
    out: Path,
    obs: np.ndarray,
    acts: np.ndarray,
    config: TrainConfig,
    dagger: DAggerConfig,
    expert: Any,
    log_dir: str,
    start: float,
) -> _DAggerRun:
    """The run's environments, policy, BC and DAgger trainers, resumed from its checkpoint if there is one."""
    overrides = dagger.rollout_envs
    venv = DummyVecEnv(
        [
            functools.partial(_make_env, dagger.max_episode_time, overrides[i % len(overrides)])
            for i in range(dagger.episodes)
        ]
    )
    policy = make_policy(venv.observation_space, venv.action_space, obs, config)
    logger = imit_logger.configure(log_dir, ["csv"])
    bc_trainer, meter = make_bc(policy, obs, acts, config, logger)
    trainer = AggregatingDAggerTrainer(
        venv=venv,
        scratch_dir=Path(log_dir) / "scratch",
        rng=np.random.default_rng(config.seed),
        beta_schedule=LinearBetaSchedule(dagger.beta_rampdown),
        bc_trainer=bc_trainer,
        custom_logger=logger,
        shuffle_seed=config.seed,
    )
    run = _DAggerRun(
        trainer=trainer,
        bc_trainer=bc_trainer,
        meter=meter,
        logger=logger,
        labeler=ExpertLabeler(expert),
        venv=venv,
        config=config,
        dagger=dagger,
        checkpoint=out.with_name(out.name + ".checkpoint.pt"),
        settings=_checkpoint_settings(data, config, dagger),
        progress_csv=Path(log_dir) / "progress.csv",
        start=start,
    )
    run.resume()
    return run


def _dagger_metadata(
    run: _DAggerRun,
    data: str | Path,
    out: Path,
    manifest: dict,
    n_train: int,
    n_obs: int,
    n_val: int,
    command: str | None,
    name: str | None,
) -> dict:
    """The exported model's JSON: the run's settings, sample and query counts, wall time, versions."""
    rounds, labeler, rows = pd.DataFrame(run.rows), run.labeler, run.rows
    return {
        "name": name or f"DAgger(eps={manifest.get('eps'):g})",
        "algorithm": "imitation.algorithms.dagger.DAggerTrainer (in-memory aggregation) + bc.BC",
        "eps": manifest.get("eps"),
        "dataset": str(data),
        "dataset_seed": manifest.get("seed"),
        "trajectories": n_train,
        "dataset_samples": n_obs,
        "dagger_samples": int(rounds["new_samples"][1:].sum()),
        "samples": run.trainer.total_samples,
        "expert_queries": labeler.queries,
        "failed_labels": labeler.failures,
        "expert_seconds": round(labeler.seconds, 1),
        "env_steps": int(rounds["env_steps"].sum()),
        "val_trajectories": n_val,
        "val_mae_u1": rows[-1]["val_mae_u1"],
        "val_mae_u2": rows[-1]["val_mae_u2"],
        "seed": run.config.seed,
        "train": {**asdict(run.config), "hidden": list(run.config.hidden)},
        "dagger": asdict(run.dagger),
        "wall_s": round(time.perf_counter() - run.start, 1),
        "resumes": run.resumes,
        "date": _now(),
        "versions": _versions(),
        "command": command or f"train_dagger({str(data)!r}, {str(out)!r})",
    }


def train_dagger(
    data: str | Path,
    out: str | Path,
    config: TrainConfig = TrainConfig(),
    dagger: DAggerConfig = DAggerConfig(),
    command: str | None = None,
    progress: bool = True,
    name: str | None = None,
    expert: Any = None,
    on_round: Callable[[dict], None] | None = None,
) -> dict:
    """``dagger`` sub-command: DAgger from the dataset subset with our expert; returns the metadata.

    ``expert`` defaults to ``ExpertPolicy(eps, K)`` of the dataset, warm-started by
    its ``library.npz`` when present. After every round the run is checkpointed to
    ``OUT.checkpoint.pt`` (policy, optimiser, the aggregate, the per-round table, the
    random state); the same call after a crash resumes at the next round and ends
    with the model an uninterrupted run gives. The checkpoint is removed once the
    model is exported. ``on_round``: called with each round's table row, after the
    checkpoint.
    """
    start = time.perf_counter()
    out, train, val, manifest, train_ids, obs, acts, val_obs, val_acts = _prepare(data, out, config)
    out.parent.mkdir(parents=True, exist_ok=True)
    if expert is None:
        expert = _default_expert(data, manifest)
    with tempfile.TemporaryDirectory(prefix="imitation-dagger-") as log_dir:
        run = _start_run(data, out, obs, acts, config, dagger, expert, log_dir, start)
        bar = tqdm(
            range(run.first, dagger.rounds + 1),
            desc="DAgger",
            unit="round",
            disable=not progress,
            initial=run.first,
            total=dagger.rounds + 1,
        )
        for r in bar:
            row = run.train_round(r, train, len(obs), val_obs, val_acts, progress)
            bar.set_postfix(
                samples=run.trainer.total_samples,
                failed=len(run.failed),
                loss=f"{row['loss']:.3g}",
                val_mae=f"{np.mean([row['val_mae_u1'], row['val_mae_u2']]):.4f}",
            )
            run.save(r + 1)
            if on_round is not None:
                on_round(row)
        run.logger.dump()
        metadata = _dagger_metadata(
            run, data, out, manifest, int(len(train_ids)), int(len(obs)), len(val), command, name
        )
        export_policy(run.trainer.bc_trainer.policy, out, metadata)
        run.write_outputs(out)
    run.venv.close()
    run.checkpoint.unlink(missing_ok=True)
    return metadata
