"""Speed of closed-loop refinement: one iteration of ``train.refine``, and where its time goes.

    python benchmarks/bench_refine.py [--batch 1024] [--horizon 4] [--threads 1] [--dtype float64] [--rounds 3]

One iteration is ``--batch`` flights of ``--horizon`` s of the shipped G&CNet (``--init``) through
the differentiable twin, randomised as the flagship's refinement will be (delay 0-48 ms, motor lag
0-20 ms, mass and thrust +-5 %), forward and backward, and one Adam step. Timed by hand, per part:

* lead-in: the network's own kernel flights that pick where training flights start
  (``train.refine.lead_in``: torch network without gradients + native kernel; a run flies them
  once per checkpoint, every ``--val-every`` iterations, so its share of an iteration is that much
  smaller than here);
* twin build: the batch's drones (``quad2d_env.twin.Twin``);
* forward, split into the network (normalisation and MLP), the twin's control periods (clip,
  delay line, the RK4 physics steps) and the cost terms;
* backward, split into the twin's hand-written reverse pass (``_SubstepsBackward``, from the torch
  profiler), the network's (timed again alone over the same observations) and the rest (the autograd
  nodes of the delay line, the clip, the observations and the cost terms);
* the gradient clip and Adam step.

Then ``train.refine.train_iteration`` end to end, the figure a run sees. Every figure is the
median over ``--rounds``. Prints a markdown table and writes ``benchmarks/results/refine_speed.csv``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch.profiler import ProfilerActivity, profile

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluate.machine import cpu_model  # noqa: E402
from policies.gcnet import load_gcnet  # noqa: E402
from quad2d_env.config import Quad2DConfig  # noqa: E402
from quad2d_env.twin import Twin  # noqa: E402
from train.refine import RefineConfig, lead_in, train_iteration  # noqa: E402
from train.refine_flights import Cost, draw_drones  # noqa: E402

END_TO_END = "train_iteration (lead-in flights given), end to end"
FLAGSHIP = RefineConfig(
    delay_range=(0.0, 0.048), lag_range=(0.0, 0.02), mass_range=(0.95, 1.05), thrust_range=(0.95, 1.05)
)
"""The randomisation the flagship's refinement is timed with."""


def _timed(fn):  # noqa: ANN001, ANN202
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def _network_backward(model: torch.nn.Module, seen: list[torch.Tensor]) -> float:
    """Seconds of the network's backward pass (normalisation and MLP) alone over the flights' observations,
    one graph per period as in the flight (a unit upstream gradient)."""
    outputs = [model(obs.requires_grad_()) for obs in seen]  # with the normalisation's backward, as in flight
    total = torch.stack([u.sum() for u in outputs]).sum()
    model.zero_grad(set_to_none=True)
    return _timed(total.backward)[1]


def one_round(init: Path, config: RefineConfig, env: Quad2DConfig, seed: int) -> dict[str, float]:
    """Seconds of each part of one iteration (see the module docstring)."""
    model = load_gcnet(init)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    cost = Cost.of(env, config.eps, config.horizon, config.hold_time, config.hold_weight, config.arrive_scale)
    rng = np.random.default_rng(seed)
    ranges = (config.delay_range, config.lag_range, config.mass_range, config.thrust_range)
    (params, delays, taus), t_draw = _timed(lambda: draw_drones(env, config.batch, rng, *ranges))
    dtype = torch.float64 if config.dtype == "float64" else torch.float32
    twin, t_twin = _timed(lambda: Twin(env, config.batch, params, delays, taus, dtype=dtype))
    flights, t_lead = _timed(lambda: lead_in(model, env, config, rng))
    lead = cost.steps - cost.hold_steps
    st, motors, pending, _, _ = flights.windows(rng, config.batch, lead, twin.periods)
    s = twin.reset(st, np.zeros((config.batch, 2)), motors, pending)
    parts = {"network": 0.0, "twin": 0.0, "cost": 0.0}
    loss = torch.zeros((), dtype=torch.float64)
    seen: list[torch.Tensor] = []  # the observations, for the network's backward alone
    for k in range(cost.steps):
        t0 = time.perf_counter()
        obs = twin.observe(s)
        seen.append(obs.detach())
        u = model(obs)
        t1 = time.perf_counter()
        s, energy = twin.step(s, u)
        t2 = time.perf_counter()
        terms = cost.terms(s, energy, k)
        loss = loss + terms[0].mean() + terms[1].mean() + terms[2].mean()
        t3 = time.perf_counter()
        parts["network"] += t1 - t0
        parts["twin"] += t2 - t1
        parts["cost"] += t3 - t2
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        _, t_back = _timed(loss.backward)
    # Inclusive time: the operations the reverse pass calls are its children (the engine's wrapper holds the node).
    twin_back = max(e.cpu_time_total for e in prof.key_averages() if "_SubstepsBackward" in e.key) * 1e-6
    _, t_opt = _timed(lambda: (torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip), opt.step()))
    del s, loss, twin  # the graph and the twin, before the end-to-end iteration builds its own
    t_net_back = _network_backward(model, seen)
    model = load_gcnet(init)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    _, t_iter = _timed(lambda: train_iteration(model, opt, env, config, cost, np.random.default_rng(seed), flights))
    return {
        "lead-in: the network's kernel flights": t_lead,
        "drones drawn": t_draw,
        "twin built": t_twin,
        "forward: network": parts["network"],
        "forward: twin (clip, delay line, RK4)": parts["twin"],
        "forward: cost terms": parts["cost"],
        "backward: twin (hand-written reverse pass)": twin_back,
        "backward: network": t_net_back,
        "backward: the rest (clip, delay line, observations, cost terms)": t_back - twin_back - t_net_back,
        "gradient clip and Adam step": t_opt,
        END_TO_END: t_iter,
    }


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--init", type=Path, default=ROOT / "policies" / "models" / "gcnet_eps0.2")
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--horizon", type=float, default=4.0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "refine_speed.csv")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    env = Quad2DConfig()
    config = dataclasses.replace(
        FLAGSHIP, batch=args.batch, horizon=args.horizon, dtype=args.dtype, threads=args.threads
    )
    load0 = os.getloadavg()[0]
    rounds = [one_round(args.init, config, env, seed) for seed in range(args.rounds)]
    seconds = pd.DataFrame(rounds).median()
    steps = int(round(args.horizon / env.dt))
    parts_total = seconds.drop(END_TO_END).sum()
    table = pd.DataFrame(
        {
            "part": seconds.index,
            "seconds": seconds.to_numpy(),
            "% of the parts": 100.0 * seconds.to_numpy() / parts_total,
            "ms per control period": 1000.0 * seconds.to_numpy() / steps,
        }
    )
    table.loc[table["part"] == END_TO_END, "% of the parts"] = np.nan
    args.out.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out, index=False)
    print(
        f"One iteration: {args.batch} flights of {args.horizon:g} s ({steps} control periods, "
        f"{steps * env.substeps} physics steps), twin {args.dtype}, {args.threads} torch thread(s); "
        f"median of {args.rounds} rounds; {cpu_model()}, {os.cpu_count()} cores, load {load0:.1f} / "
        f"{os.getloadavg()[0]:.1f} at start / end\n"
    )
    print(table.to_markdown(index=False, floatfmt=".3g"))
    return table


if __name__ == "__main__":
    main()
