"""A batched PPO run: the training loop, its checkpoints, resuming, and the policy it ships.

The run is cut into segments of ``settings.updates_per_checkpoint`` updates. Each segment
starts every drone afresh (starts seeded by the run's seed and the segment's first update)
and ends with a checkpoint, so a run killed at any point and rerun resumes from its last
checkpoint and ends with the very weights an unkilled run ends with. The end of a run is a
checkpoint too. Written to ``--out``: ``settings.json`` (first), ``checkpoints/`` (``ckpt_STEPS.pt``
and ``state.json`` naming the newest, written last), ``learning_curve.csv`` (one row per update),
``checkpoint_selection.csv``, ``policy.json`` + ``policy.safetensors`` (the chosen actor,
:mod:`policies.ppo_batched`) and ``summary.json`` (last).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from policies.model_files import json_safe
from policies.ppo_batched import ALGO, POLICY_NAME, BatchedPPOPolicy, save_batched_policy
from train.run_settings import SETTINGS_FILE, RerunRefused, check_settings, read_settings, record_settings

from .learner import ActorCritic, RunningNorm, TrainingBatch, collect, update
from .select import HELD_TARGET, SELECTION_DELAYS, VALIDATION_N, VALIDATION_SEED, best, gap, score
from .settings import PPOSettings, env_configs, settings_record

__all__ = ["Trainer", "train", "check_rerun", "policy_of"]


def check_rerun(out: Path, settings: PPOSettings, overwrite: bool, restart: bool) -> None:
    """Refuse (:class:`RerunRefused`) replacing a finished run without ``overwrite``, or resuming
    checkpoints made with other settings without ``restart``; before anything is written."""
    if (out / "summary.json").is_file() and not overwrite:
        raise RerunRefused(
            f"--out {out} holds a finished run (summary.json); pass --overwrite to replace it"
            " (the same settings then resume from its checkpoints; --restart starts afresh)"
        )
    if restart or not (out / "checkpoints" / "state.json").is_file():
        return
    remedy = "Rerun with those, or pass --restart to delete its checkpoints and start afresh"
    recorded = read_settings(out / SETTINGS_FILE)
    if recorded is None:
        raise RerunRefused(f"--out {out}: its checkpoints record no settings ({SETTINGS_FILE}). {remedy}")
    check_settings(recorded, settings_record(settings), f"--out {out}: its checkpoints", remedy)


def policy_of(agent: ActorCritic, settings: PPOSettings, metadata: dict[str, Any]) -> BatchedPPOPolicy:
    """The deterministic actor of ``agent`` as the policy it is saved as (float32 weights, NumPy)."""
    meta = {"eps": settings.power_weight, **metadata}
    return BatchedPPOPolicy.from_arrays(
        agent.actor_arrays(), agent.obs_mean.numpy(), agent.obs_std.numpy(), settings.activation, meta
    )


def _segment_seeds(settings: PPOSettings, first_update: int) -> list[int]:
    """The start seeds of each delay group for the segment beginning at ``first_update``."""
    ss = np.random.SeedSequence([settings.seed, first_update])
    return [int(s) for s in ss.generate_state(len(settings.delays))]


class Trainer:
    """The learner's whole state: networks, optimiser, observation statistics, noise generator, curve."""

    def __init__(self, settings: PPOSettings) -> None:
        torch.manual_seed(settings.seed)
        self.settings = settings
        configs = env_configs(settings)
        self.batch = TrainingBatch(configs, settings.envs)
        self.agent = ActorCritic(settings, configs[0].hover_throttle)
        self.opt = torch.optim.Adam(self.agent.parameters(), lr=settings.learning_rate, eps=1e-5)
        self.gen = torch.Generator().manual_seed(settings.seed)
        self.norm = RunningNorm()
        self.updates = 0
        self.wall = 0.0
        self.rows: list[dict[str, float]] = []

    @property
    def env_steps(self) -> int:
        return self.updates * self.settings.update_steps

    def segment(self, last_update: int, progress: bool) -> None:
        """Train from the envs' fresh start up to update ``last_update`` (or the segment's end)."""
        s = self.settings
        obs = self.batch.reset(_segment_seeds(s, self.updates))
        if self.norm.count == 0:  # the first statistics: the box's starts themselves
            self.norm.update(obs)
        while self.updates < last_update:
            t0 = time.perf_counter()
            self.norm.load_into(self.agent)
            rollout, obs = collect(self.agent, self.batch, obs, s, self.gen)
            t1 = time.perf_counter()
            stats = update(self.agent, self.opt, rollout, s, self.gen)
            self.norm.update(rollout.obs.numpy())
            self.updates += 1
            dt = time.perf_counter() - t0
            self.wall += dt
            row = {"env_steps": self.env_steps, "wall_s": self.wall, "env_steps_per_s": s.update_steps / dt}
            row |= {"rollout_s": t1 - t0, "update_s": dt - (t1 - t0)}
            row |= self.batch.tally.take() | stats | {"log_std": float(self.agent.log_std.detach().mean())}
            self.rows.append(row)
            if progress and (self.updates % 10 == 0 or self.updates == last_update):
                print(
                    f"update {self.updates}: {self.env_steps} env steps, {row['env_steps_per_s']:.0f}/s, "
                    f"{row['episodes']} episodes ended, {row['ended_held_rate']:.1%} held, mean {row['mean_length_s']:.2f} s",
                    file=sys.stderr,
                    flush=True,
                )

    def state(self) -> dict[str, Any]:
        return {
            "agent": self.agent.state_dict(),
            "opt": self.opt.state_dict(),
            "gen": self.gen.get_state(),
            "norm": {"mean": self.norm.mean.tolist(), "var": self.norm.var.tolist(), "count": self.norm.count},
            "updates": self.updates,
            "wall": self.wall,
            "rows": self.rows,
        }

    def load(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])
        self.opt.load_state_dict(state["opt"])
        self.gen.set_state(state["gen"])
        norm = state["norm"]
        self.norm = RunningNorm(np.array(norm["mean"]), np.array(norm["var"]), float(norm["count"]))
        self.updates, self.wall, self.rows = int(state["updates"]), float(state["wall"]), list(state["rows"])


def _checkpoints(out: Path) -> list[tuple[int, Path]]:
    found = []
    for f in (out / "checkpoints").glob("ckpt_*.pt"):
        steps = f.stem.removeprefix("ckpt_")
        if steps.isdigit():
            found.append((int(steps), f))
    return sorted(found)


def save_checkpoint(trainer: Trainer, out: Path) -> None:
    """``ckpt_STEPS.pt``, then ``state.json`` naming it: a run killed while saving resumes from the one before."""
    folder = out / "checkpoints"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"ckpt_{trainer.env_steps}.pt"
    torch.save(trainer.state(), path.with_suffix(".pt.tmp"))
    path.with_suffix(".pt.tmp").replace(path)
    tmp = folder / "state.json.tmp"
    tmp.write_text(json.dumps({"env_steps": trainer.env_steps, "file": path.name, "wall_s": trainer.wall}))
    tmp.replace(folder / "state.json")


def _resume(trainer: Trainer, out: Path) -> None:
    state_file = out / "checkpoints" / "state.json"
    if state_file.is_file():
        state = json.loads(state_file.read_text())
        trainer.load(torch.load(out / "checkpoints" / state["file"], weights_only=True))
        print(f"resuming from {trainer.env_steps} env steps ({trainer.wall:.0f} s so far)", file=sys.stderr)


def _agent_at(path: Path, settings: PPOSettings) -> ActorCritic:
    """The networks of the checkpoint at ``path`` (no envs built to read one)."""
    agent = ActorCritic(settings, 0.5)
    agent.load_state_dict(torch.load(path, weights_only=True)["agent"])
    return agent


def _select(out: Path, settings: PPOSettings, val_n: int, metadata: dict) -> tuple[ActorCritic, int, pd.DataFrame]:
    """Every checkpoint flown from the validation starts; the best one's networks, its env steps, the table."""
    rows, agents = [], []
    for steps, path in _checkpoints(out):
        agent = _agent_at(path, settings)
        agents.append((steps, agent))
        rows.append({"env_steps": steps, **score(policy_of(agent, settings, metadata), val_n)})
    table = pd.DataFrame(rows)
    i = best(table)
    return agents[i][1], agents[i][0], table


def save_policy(agent: ActorCritic, settings: PPOSettings, path: Path, metadata: dict) -> BatchedPPOPolicy:
    """Write the actor of ``agent`` at model prefix ``path``; returns the policy as flown in memory."""
    policy = policy_of(agent, settings, metadata)
    save_batched_policy(
        path,
        agent.actor_arrays(),
        agent.obs_mean.numpy(),
        agent.obs_std.numpy(),
        settings.activation,
        policy.network.config.metadata,
        agent.log_std.detach().numpy(),
    )
    return policy


def first_held(table: pd.DataFrame) -> dict[str, float] | None:
    """The first checkpoint that held >= 99 % of the validation flights at every delay: its env steps and
    training wall time (the time to 99 % held from a fresh start, to the checkpoint interval); None if none."""
    held = table[[c for c in table.columns if c.startswith("held_")]].min(axis=1)
    hit = table[held >= HELD_TARGET]
    if hit.empty:
        return None
    return {"env_steps": int(hit["env_steps"].iloc[0]), "wall_s": float(hit["wall_s"].iloc[0])}


def train(
    settings: PPOSettings,
    steps: int,
    out: Path,
    val_n: int = VALIDATION_N,
    report_n: int = 200,
    overwrite: bool = False,
    restart: bool = False,
    progress: bool = True,
    command: str = "",
) -> dict[str, Any]:
    """Train ``steps`` env steps (rounded up to whole updates) into ``out``; returns the summary written there."""
    problems = settings.check()
    if problems:
        raise ValueError("; ".join(f"--{k.replace('_', '-')} {why}" for k, why in problems))
    out = Path(out)
    check_rerun(out, settings, overwrite, restart)
    torch.set_num_threads(settings.threads)
    if restart:
        shutil.rmtree(out / "checkpoints", ignore_errors=True)
    # Written last: gone until this run ends, so a rerun after a kill resumes instead of finding it finished.
    (out / "summary.json").unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    if not (out / "checkpoints" / "state.json").is_file():
        record_settings(out / SETTINGS_FILE, settings_record(settings))
    trainer = Trainer(settings)
    _resume(trainer, out)
    total = -(-steps // settings.update_steps)
    per = settings.updates_per_checkpoint
    while trainer.updates < total:
        trainer.segment(min(total, (trainer.updates // per + 1) * per), progress)
        save_checkpoint(trainer, out)
    pd.DataFrame(trainer.rows).to_csv(out / "learning_curve.csv", index=False)
    metadata = {"command": command, "seed": settings.seed}
    agent, chosen, table = _select(out, settings, val_n, metadata)
    wall_at = {int(r["env_steps"]): float(r["wall_s"]) for r in trainer.rows}
    table.insert(1, "wall_s", [wall_at.get(int(k), float("nan")) for k in table["env_steps"]])
    table.to_csv(out / "checkpoint_selection.csv", index=False)
    policy = save_policy(agent, settings, out / POLICY_NAME, {**metadata, "env_steps": chosen})
    summary = {
        "algo": ALGO,
        "env": "Quad2DTarget-v0",
        "env_steps": trainer.env_steps,
        "updates": trainer.updates,
        "wall_time_s": trainer.wall,
        "env_steps_per_s": trainer.env_steps / max(trainer.wall, 1e-9),
        "selected_checkpoint_steps": chosen,
        "selection": f"checkpoints flown from {val_n} validation box starts (seed {VALIDATION_SEED}) at "
        f"{[round(d * 1000) for d in SELECTION_DELAYS]} ms, 2 s hold: held >= 99 % at every delay, then median arrival",
        "validation": table.iloc[best(table)].to_dict(),
        "first_held_99": first_held(table),
        "settings": asdict(settings),
        "command": command,
        **({"report": gap(policy, report_n)} if report_n else {}),
    }
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=2, default=str))
    return summary
