"""Closed-loop refinement: fine-tune a G&CNet on the flights it flies, through the differentiable twin.

Each iteration draws ``--batch`` randomised drones (delay on the physics-step grid in
``--delay-range``, motor lag in ``--lag-range``, mass and thrust factors in ``--mass-range`` and
``--thrust-range``) and flies the network from starts in the paper's box (``--box-scale`` of it)
for ``--horizon`` seconds through :class:`quad2d_env.twin.Twin`; the paper's cost along the flight
(:class:`train.refine_flights.Cost`: a smooth arrival time weighted ``1 - eps``, ``eps`` times the
throttles' energy) plus ``--hold-weight`` times a hold term over the last ``--hold-time`` seconds is
backpropagated through the flights (whole, or truncated every ``--tbptt`` control periods) into
one Adam step (gradient norm clipped at ``--grad-clip``). With ``--starts flights`` (the default) a
flight does not start at its box start but where the network's own flight from there, flown by the
native kernel, stands up to ``horizon - hold_time`` before it arrives (``--batch`` such flights,
flown again after each checkpoint; each iteration picks its own moments): every training flight
then holds the arrival and the hold, whatever the horizon. ``--starts box`` starts at the box starts.

Every ``--val-every`` iterations (and before the first) the network is flown by the native
kernel (:func:`evaluate.rollout.fly_batch`, with the leaderboard's NumPy evaluator) from
``--val-n`` box starts of ``--val-seed`` (not the leaderboard's seed 0) at each of
``--val-delays``, nominal drone, with the suites' 2 s hold: held %, the median
arrival time, and the median and p95 gap to the expert's arrival (``evaluate.references.expert_tf``,
solved once and cached; ``--no-val-expert`` leaves it out). The checkpoint kept is the one with the
highest held % at the worst validation delay, ties to the lowest mean median gap (or arrival time).

Outputs: ``OUT.safetensors`` + ``OUT.json`` (the shared network format, :mod:`policies.gcnet`;
exports to C and ONNX with ``python -m policies.export``), ``OUT.progress.csv`` (per checkpoint:
the objective's terms averaged since the last one, the gradient norm, every validation measure),
and while it runs ``OUT.checkpoint.pt``, written at every validation: rerunning the same command
resumes from it; a rerun with other settings or another ``--init`` is refused naming each
difference (``--restart`` starts afresh), as ``train.bc`` does.

    python -m train.refine --init policies/models/gcnet_eps0.2 --out data/models/refined \\
        --iterations 100 --batch 1024 --horizon 4 --lr 1e-5 --delay-range 0 0.048

Cost: an iteration of 1024 flights of 4 s takes about 13 s on one torch thread of a busy 2-core
machine, the kernel flights that pick the starts about 4-5 s per checkpoint, a validation of 100
starts at 4 delays about a minute (``python benchmarks/bench_refine.py`` says where the time goes).
The target task only: a goal-conditioned (8-input) network is refused.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from evaluate.rollout import fly_batch
from evaluate.suites import HOLD, box_starts, with_hold
from policies.gcnet import GCNet, GCNetPolicy, model_files, save_gcnet
from policies.model_files import sha256_file
from quad2d_env.config import Quad2DConfig
from quad2d_env.twin import Twin
from train.bc import CheckpointMismatch, _check_out, load_init
from train.refine_flights import TERMS, Cost, LeadIn, draw_drones, fly_window
from train.run_settings import as_recorded, differences

__all__ = ["RefineConfig", "refine", "Validation", "train_iteration", "lead_in", "network_act", "main"]


@dataclass(frozen=True)
class RefineConfig:
    """Everything a refinement's result depends on (recorded in its checkpoint and model)."""

    iterations: int = 100
    batch: int = 1024
    horizon: float = 4.0
    """Seconds each training flight lasts."""
    lr: float = 1e-5
    eps: float = 0.2
    """The paper's cost weight: (1 - eps) time + eps energy."""
    hold_weight: float = 1.0
    hold_time: float = 1.0
    """The hold term covers the last this many seconds of each flight."""
    arrive_scale: float = 1.0
    """Softness of the arrival term, in units of the arrival radius and speed (see Cost)."""
    arrive_power: float = 2.0
    """Sharpness p of the arrival term r^p / (1 + r^p) (see Cost)."""
    delay_range: tuple[float, float] = (0.0, 0.048)
    lag_range: tuple[float, float] = (0.0, 0.0)
    mass_range: tuple[float, float] = (1.0, 1.0)
    thrust_range: tuple[float, float] = (1.0, 1.0)
    starts: str = "flights"
    """"flights": where the network's own kernel flights stand before arriving; "box": the box starts."""
    box_scale: float = 1.0
    tbptt: int = 0
    """Control periods per truncated backpropagation segment (0: through the whole flight)."""
    grad_clip: float = 1.0
    seed: int = 0
    val_every: int = 10
    val_n: int = 200
    val_seed: int = 7
    val_delays: tuple[float, ...] = (0.0, 0.018, 0.036, 0.048)
    val_expert: bool = True
    dtype: str = "float64"
    threads: int = 1

    def __post_init__(self) -> None:
        for name in ("delay_range", "lag_range", "mass_range", "thrust_range", "val_delays"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))


class Validation:
    """The closed-loop measures of a network on the native kernel (see the module docstring)."""

    def __init__(self, env: Quad2DConfig, config: RefineConfig, workers: int = 1, progress: bool = False) -> None:
        self.env, self.config = env, config
        self.starts = box_starts(env, config.val_n, config.val_seed)
        self.expert: np.ndarray | None = None
        if config.val_expert:
            from evaluate.references import expert_tf

            table = expert_tf(self.starts, config.eps, config=env, workers=workers, progress=progress)
            self.expert = table["arrival"].to_numpy(float)

    def __call__(self, model: GCNet) -> dict[str, float]:
        policy = GCNetPolicy(model)  # the leaderboard's evaluator: a float32 forward flips borderline flights
        row: dict[str, float] = {}
        for delay in self.config.val_delays:
            flown = with_hold(dataclasses.replace(self.env, delay=delay), HOLD)
            flights = fly_batch(policy, flown, self.starts, np.zeros((len(self.starts), 2)))
            arrival = np.where(flights.success, flights.arrival_time, np.nan)
            at = f"@{delay * 1000:g} ms"
            row[f"held % {at}"] = 100.0 * float(flights.success.mean())
            row[f"median arrival {at}"] = _nan_stat(np.nanmedian, arrival)
            if self.expert is not None:
                gap = 100.0 * (arrival - self.expert) / self.expert
                row[f"median gap % {at}"] = _nan_stat(np.nanmedian, gap)
                row[f"p95 gap % {at}"] = _nan_stat(lambda g: np.nanpercentile(g, 95), gap)
        return row

    def score(self, row: dict[str, float]) -> tuple[float, float]:
        """Higher is better: (held % at the worst delay, minus the mean median gap or arrival time)."""
        held = min(row[f"held % @{d * 1000:g} ms"] for d in self.config.val_delays)
        speed = "median gap %" if self.expert is not None else "median arrival"
        values = [row[f"{speed} @{d * 1000:g} ms"] for d in self.config.val_delays]
        return held, -float(np.mean(values)) if np.all(np.isfinite(values)) else -math.inf


def _nan_stat(fn: Callable[[np.ndarray], Any], values: np.ndarray) -> float:
    return float(fn(values)) if np.isfinite(values).any() else math.nan


def network_act(model: GCNet) -> Callable[[np.ndarray], np.ndarray]:
    """``model`` as a batch policy on NumPy observations, in torch without gradients (several times
    faster than the NumPy float64 evaluator on a batch of 1024)."""

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model(torch.from_numpy(obs)).double().numpy()

    return act


def lead_in(model: GCNet, env: Quad2DConfig, config: RefineConfig, rng: np.random.Generator) -> LeadIn:
    """The network's kernel flights from ``config.batch`` fresh box starts (``--box-scale`` of the box)."""
    box = np.asarray(env.initial_box) * config.box_scale
    starts = rng.uniform(box[:, 0], box[:, 1], (config.batch, 6))
    with threadpool_limits(limits=1):  # BLAS threads only fight the kernel and torch on a shared machine
        return LeadIn.fly(network_act(model), env, starts)


def train_iteration(
    model: GCNet,
    opt: torch.optim.Optimizer,
    env: Quad2DConfig,
    config: RefineConfig,
    cost: Cost,
    rng: np.random.Generator,
    flights: LeadIn | None = None,
) -> tuple[np.ndarray, float]:
    """One Adam step on a fresh batch of flights: (the objective's terms, the gradient norm before clipping).

    ``flights``: where the training flights start (``--starts flights``: :meth:`LeadIn.windows`
    of them); None: at fresh box starts. A non-finite gradient (a flight that diverged) skips the step.
    """
    ranges = (config.delay_range, config.lag_range, config.mass_range, config.thrust_range)
    params, delays, taus = draw_drones(env, config.batch, rng, *ranges)
    dtype = torch.float64 if config.dtype == "float64" else torch.float32
    twin = Twin(env, config.batch, params, delays, taus, dtype=dtype)
    if flights is None:
        box = np.asarray(env.initial_box) * config.box_scale
        s = twin.reset(rng.uniform(box[:, 0], box[:, 1], (config.batch, 6)), np.zeros((config.batch, 2)))
    else:
        starts, motors, pending, _, _ = flights.windows(rng, config.batch, cost.steps - cost.hold_steps, twin.periods)
        s = twin.reset(starts, np.zeros((config.batch, 2)), motors, pending)
    opt.zero_grad(set_to_none=True)
    terms = fly_window(model, twin, s, cost, config.tbptt)
    limit = config.grad_clip if config.grad_clip > 0 else math.inf
    norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), limit))
    if math.isfinite(norm):
        opt.step()
    return terms, norm


def _settings(config: RefineConfig, init_key: str | None) -> dict[str, Any]:
    return as_recorded({**asdict(config), "init": init_key})


def _resume(checkpoint: Path, config: RefineConfig, init_key: str | None) -> dict[str, Any]:
    """The checkpoint's content, refused (:class:`~train.bc.CheckpointMismatch`) if made with other settings."""
    ck = torch.load(checkpoint, map_location="cpu", weights_only=False)
    diff = differences(ck["settings"], _settings(config, init_key))
    if diff:
        raise CheckpointMismatch(
            f"{checkpoint} was written by a run with other settings: {'; '.join(diff)}; rerun with them, "
            "or delete it to start afresh"
        )
    return ck


def refine(
    model: GCNet,
    config: RefineConfig,
    env: Quad2DConfig = Quad2DConfig(),
    checkpoint: Path | None = None,
    init_key: str | None = None,
    progress: bool = True,
    workers: int = 1,
    on_checkpoint: Callable[[pd.DataFrame], None] | None = None,
) -> tuple[GCNet, pd.DataFrame]:
    """Refine ``model`` in place (see the module docstring); returns it at its best checkpoint and the log.

    ``checkpoint``: written at every validation, resumed from if it exists (refused if written
    with other settings or another ``init_key``: a digest of the starting network).
    ``on_checkpoint``: called with the log after each checkpoint is written.
    """
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    torch.set_flush_denormal(True)  # saturated softplus units make denormals, many times slower on x86
    rng = np.random.default_rng(config.seed)
    cost = Cost.of(
        env, config.eps, config.horizon, config.hold_time, config.hold_weight, config.arrive_scale, config.arrive_power
    )
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    validation = Validation(env, config, workers, progress)
    if checkpoint is not None and checkpoint.is_file():
        ck = _resume(checkpoint, config, init_key)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        rng.bit_generator.state = ck["rng"]
        torch.set_rng_state(ck["torch_rng"])
        rows, first, best, best_state = ck["rows"], ck["iteration"], tuple(ck["best"]), ck["best_state"]
    else:
        row = {"iteration": 0, **{t: math.nan for t in ("objective", *TERMS, "grad_norm", "seconds")}}
        rows = [{**row, **validation(model)}]
        first, best = 0, validation.score(rows[0])
        best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    sums, count, start = np.zeros(len(TERMS) + 1), 0, time.perf_counter()
    bar = tqdm(
        range(first, config.iterations),
        desc="refine",
        unit="it",
        disable=not progress,
        initial=first,
        total=config.iterations,
    )
    flights = None
    for it in bar:
        if config.starts == "flights" and it % config.val_every == 0:  # refreshed after each checkpoint
            flights = lead_in(model, env, config, rng)
        terms, norm = train_iteration(model, opt, env, config, cost, rng, flights)
        sums, count = sums + [*terms, norm], count + 1
        bar.set_postfix(objective=f"{terms.sum():.4f}", grad=f"{norm:.2e}")
        if (it + 1) % config.val_every and it + 1 < config.iterations:
            continue
        mean = sums / count
        row = {"iteration": it + 1, "objective": float(mean[: len(TERMS)].sum()), **dict(zip(TERMS, mean.tolist()))}
        row |= {"grad_norm": float(mean[-1]), "seconds": time.perf_counter() - start, **validation(model)}
        rows.append(row)
        score = validation.score(row)
        if score > best:
            best, best_state = score, {k: v.detach().clone() for k, v in model.state_dict().items()}
        bar.set_postfix(objective=f"{row['objective']:.4f}", held=f"{score[0]:.1f}%")
        sums, count, start = np.zeros(len(TERMS) + 1), 0, time.perf_counter()
        if checkpoint is not None:
            state = {"settings": _settings(config, init_key), "model": model.state_dict(), "opt": opt.state_dict()}
            state |= {"rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "rows": rows}
            state |= {"iteration": it + 1, "best": list(best), "best_state": best_state}
            tmp = checkpoint.with_name(checkpoint.name + ".tmp")
            torch.save(state, tmp)
            tmp.replace(checkpoint)
        if on_checkpoint is not None:
            on_checkpoint(pd.DataFrame(rows))
    model.load_state_dict(best_state)
    log = pd.DataFrame(rows)
    log["chosen"] = [validation.score(r) == best for r in rows]
    log.loc[log["chosen"].to_numpy().nonzero()[0][1:], "chosen"] = False  # the first of equal scores
    return model, log


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.refine", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    d = RefineConfig()
    add = parser.add_argument
    add("--init", type=Path, required=True, help="the G&CNet to refine (a model path prefix)")
    add("--out", type=Path, required=True, help="model path prefix (.safetensors and .json are written)")
    add("--iterations", type=int, default=d.iterations, help="Adam steps, one batch of flights each")
    add("--batch", type=int, default=d.batch, help="flights per iteration")
    add("--horizon", type=float, default=d.horizon, help="seconds each training flight lasts")
    add("--lr", type=float, default=d.lr)
    add("--eps", type=float, default=None, help="the cost's power weight (default: the --init network's eps)")
    add("--hold-weight", type=float, default=d.hold_weight, help="weight of the hold term")
    add("--hold-time", type=float, default=d.hold_time, help="the hold term covers the last this many seconds")
    add("--arrive-scale", type=float, default=d.arrive_scale, help="softness of the arrival term (arrival radii)")
    add("--arrive-power", type=float, default=d.arrive_power, help="sharpness p of the arrival term r^p / (1 + r^p)")
    for name, default, what in (
        ("delay", d.delay_range, "actuation delay, s (whole physics steps)"),
        ("lag", d.lag_range, "motor time constant, s"),
        ("mass", d.mass_range, "mass factor"),
        ("thrust", d.thrust_range, "thrust factor (min and max thrust alike)"),
    ):
        add(
            f"--{name}-range",
            type=float,
            nargs=2,
            default=default,
            metavar=("LO", "HI"),
            help=f"{what}, drawn per drone",
        )
    add("--starts", choices=["flights", "box"], default=d.starts, help="where training flights start (see above)")
    add(
        "--box-scale",
        type=float,
        default=d.box_scale,
        help="the box starts are drawn from this part of the paper's box",
    )
    add("--tbptt", type=int, default=d.tbptt, help="truncate backpropagation every N control periods (0: never)")
    add("--grad-clip", type=float, default=d.grad_clip, help="clip the gradient norm (0: never)")
    add("--seed", type=int, default=d.seed)
    add("--val-every", type=int, default=d.val_every, help="validate and checkpoint every N iterations")
    add("--val-n", type=int, default=d.val_n, help="validation box starts")
    add("--val-seed", type=int, default=d.val_seed, help="their seed (not 0: the leaderboard's)")
    add("--val-delays", type=float, nargs="+", default=d.val_delays, help="validation delays, s")
    add("--no-val-expert", action="store_true", help="leave the gap to the expert out of validation")
    add("--dtype", choices=["float64", "float32"], default=d.dtype, help="the twin's arithmetic")
    add("--threads", type=int, default=d.threads, help="torch CPU threads")
    add("--workers", type=int, default=1, help="processes solving the validation starts' expert (once, cached)")
    add("--overwrite", action="store_true", help="replace a finished model at --out")
    add("--restart", action="store_true", help="delete OUT.checkpoint.pt and start afresh")
    add("--no-progress", action="store_true", help="no progress bar")
    return parser


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace, env: Quad2DConfig) -> None:
    """Every option's value checked before any work (``parser.error`` names the option)."""
    positive = ("iterations", "batch", "val_every", "val_n", "threads", "workers")
    checks = [(f"--{n.replace('_', '-')}", getattr(args, n), getattr(args, n) >= 1, ">= 1") for n in positive]
    checks += [
        ("--horizon", args.horizon, math.isfinite(args.horizon) and args.horizon >= env.dt, f">= dt = {env.dt} s"),
        ("--lr", args.lr, math.isfinite(args.lr) and args.lr > 0, "a positive number"),
        ("--hold-time", args.hold_time, 0 < args.hold_time <= args.horizon, "in (0, --horizon]"),
        ("--hold-weight", args.hold_weight, math.isfinite(args.hold_weight) and args.hold_weight >= 0, ">= 0"),
        ("--arrive-scale", args.arrive_scale, math.isfinite(args.arrive_scale) and args.arrive_scale > 0, "> 0"),
        ("--arrive-power", args.arrive_power, math.isfinite(args.arrive_power) and args.arrive_power >= 1, ">= 1"),
        ("--box-scale", args.box_scale, 0 < args.box_scale <= 1, "in (0, 1]"),
        ("--tbptt", args.tbptt, args.tbptt >= 0, ">= 0"),
        ("--grad-clip", args.grad_clip, math.isfinite(args.grad_clip) and args.grad_clip >= 0, ">= 0"),
        ("--eps", args.eps, args.eps is None or 0 <= args.eps <= 1, "in [0, 1]"),
    ]
    for name in ("delay", "lag", "mass", "thrust"):
        lo, hi = getattr(args, f"{name}_range")
        floor = 0.0 if name in ("delay", "lag") else 1e-9
        checks.append(
            (f"--{name}-range", [lo, hi], math.isfinite(hi) and floor <= lo <= hi, f"LO <= HI, LO >= {floor:g}")
        )
    for name, value, ok, need in checks:
        if not ok:
            parser.error(f"{name} must be {need}, got {value}")
    lo, hi = args.delay_range
    h = env.physics_dt
    if math.floor(hi / h + 1e-9) < math.ceil(lo / h - 1e-9):
        parser.error(f"--delay-range {lo} {hi} holds no whole physics step (physics_dt = {h} s)")
    for delay in args.val_delays:
        try:
            dataclasses.replace(env, delay=delay)
        except ValueError as exc:
            parser.error(f"--val-delays: {exc}")
    _check_out(parser, args.out, args.overwrite)


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = _parser()
    args = parser.parse_args(argv)
    env = Quad2DConfig()
    _check_args(parser, args, env)
    torch.set_flush_denormal(True)  # before any parallel torch work: worker threads inherit it
    init = load_init(parser, args.init)
    if init.config.inputs != 6:
        parser.error(
            f"--init {args.init} reads {init.config.inputs} inputs; train.refine flies the 6-state target task"
        )
    init_meta = dict(init.config.metadata)
    eps = args.eps if args.eps is not None else init_meta.get("eps")
    if eps is None:
        parser.error(f"--init {args.init} records no eps; pass --eps")
    names = {f.name for f in dataclasses.fields(RefineConfig)}
    given = {k: v for k, v in vars(args).items() if k in names}
    config = RefineConfig(**{**given, "eps": float(eps), "val_expert": not args.no_val_expert})
    weights = model_files(args.init)[0]
    init_key = sha256_file(weights)
    checkpoint = args.out.with_name(args.out.name + ".checkpoint.pt")
    if args.restart:
        checkpoint.unlink(missing_ok=True)
    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    progress_csv = args.out.with_name(args.out.name + ".progress.csv")
    try:
        model, log = refine(
            init,
            config,
            env,
            checkpoint,
            init_key,
            progress=not args.no_progress,
            workers=args.workers,
            on_checkpoint=lambda frame: frame.to_csv(progress_csv, index=False),
        )
    except CheckpointMismatch as exc:
        parser.error(f"{exc} (or pass --restart)")
    chosen = {k: v.item() if isinstance(v, np.generic) else v for k, v in log[log["chosen"]].iloc[0].items()}
    command = "python -m train.refine " + " ".join(argv if argv is not None else sys.argv[1:])
    model.config = dataclasses.replace(
        model.config,
        metadata={
            "eps": config.eps,
            "command": command,
            "refine": asdict(config),
            "chosen": chosen,
            "init": {"path": str(args.init), "weights_sha256": init_key, "metadata": init_meta},
        },
    )
    weights_out, _ = save_gcnet(model, args.out)
    log.to_csv(progress_csv, index=False)
    checkpoint.unlink(missing_ok=True)
    print(pd.DataFrame([chosen]).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(json.dumps({"model": str(weights_out), "iteration": int(chosen["iteration"])}))
    return log


if __name__ == "__main__":
    main()
