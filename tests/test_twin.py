"""The differentiable twin (quad2d_env.twin) flies as the native kernel does, and its gradients are right.

Parity: random drones (mass, drag, thrust per drone) under random configurations (delay at
physics-step resolution, motor lag) fly a closed loop in both, each controller reading its own
simulator's state, so the loop's stability keeps rounding differences from growing; the twin
flies every drone in one batch (per-drone delay and lag), the kernel one Simulator per
configuration. All share throttle limits inside [0, 1], which the flights reach, and a sensor bias.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
import torch

from policies.cascaded_pd import CascadedPD
from quad2d_env.config import Quad2DConfig, QuadParams
from quad2d_env.simulator import Simulator
from quad2d_env.twin import Twin

BASE = Quad2DConfig(throttle_limits=(0.05, 0.95), observation_bias=(0.01, -0.02, 0.03, 0.0, 0.02, -0.01))
"""What every drone of the parity flights shares: throttle limits the flights reach, a sensor bias."""


def _random_drones(n_configs: int, per_config: int, seed: int):
    """(configs, params, starts, targets): delays 0-48 ms in physics steps, motor lag 0-50 ms (a
    third of the configurations without), mass, drag and thrust per drone."""
    rng = np.random.default_rng(seed)
    base = BASE
    configs = []
    for k in range(n_configs):
        delay = int(rng.integers(0, 25)) * base.physics_dt
        lag = 0.0 if k % 3 == 0 else float(rng.uniform(0.001, 0.05))
        configs.append(dataclasses.replace(base, delay=delay, motor_time_constant=lag))
    n = n_configs * per_config
    p = base.params
    params = [
        QuadParams(mass=p.mass * m, drag=p.drag * d, thrust_min=p.thrust_min * t, thrust_max=p.thrust_max * t)
        for m, d, t in zip(rng.uniform(0.95, 1.05, n), rng.uniform(0.0, 3.0, n), rng.uniform(0.97, 1.03, n))
    ]
    starts = rng.uniform(-1.0, 1.0, (n, 6)) * [2.0, 2.0, 1.0, 1.0, 0.3, 0.1]
    targets = rng.uniform(-2.0, 2.0, (n, 2))
    return configs, params, starts, targets


def _fly_both(n_configs: int, per_config: int, steps: int, seed: int = 0, dtype=torch.float64) -> dict[str, float]:
    """Fly kernel and twin side by side; the largest differences of states, motors and observations."""
    configs, params, starts, targets = _random_drones(n_configs, per_config, seed)
    groups = [slice(k * per_config, (k + 1) * per_config) for k in range(n_configs)]
    sims = []
    for cfg, grp in zip(configs, groups):
        sim = Simulator(cfg, per_config)
        sim.reset(slice(None), starts[grp], targets[grp], params[grp])
        sims.append(sim)
    twin = Twin(
        BASE,
        params=params,
        delays=np.repeat([c.delay for c in configs], per_config),
        motor_time_constants=np.repeat([c.motor_time_constant for c in configs], per_config),
        dtype=dtype,
    )
    s = twin.reset(starts, targets)
    pd = CascadedPD(Quad2DConfig().params, k_theta=30.0, k_q=10.0)  # gentle: stable at 48 ms and 50 ms lag
    noise = np.random.default_rng(seed + 1)
    worst = {"state": 0.0, "motors": 0.0, "obs": 0.0, "largest state": 0.0, "clipped": 0.0}
    lo, hi = BASE.throttle_limits
    for _ in range(steps):
        kick = noise.normal(0.0, 0.05, (len(starts), 2))  # excitation, and throttles now and then clipped
        rel = (s.state[:6] - torch.cat([s.target, torch.zeros(4, len(starts), dtype=dtype)])).T.numpy().astype(float)
        u = pd.act(rel) + kick
        worst["clipped"] = max(worst["clipped"], float(np.mean((u < lo) | (u > hi))))
        s, _ = twin.step(s, torch.from_numpy(u))
        for sim, grp in zip(sims, groups):
            own = sim.states
            own[:, :2] -= sim.targets
            sim.step(np.ascontiguousarray(pd.act(own) + kick[grp]))
        kernel_state = np.concatenate([sim.states for sim in sims])
        kernel_motors = np.concatenate([sim.motor_throttles for sim in sims])
        kernel_obs = np.concatenate([sim.obs for sim in sims])
        worst["state"] = max(worst["state"], float(np.abs(s.state[:6].T.numpy() - kernel_state).max()))
        worst["motors"] = max(worst["motors"], float(np.abs(s.state[6:].T.numpy() - kernel_motors).max()))
        obs = twin.observe(s).numpy().astype(np.float32)
        worst["obs"] = max(worst["obs"], float(np.abs(obs - kernel_obs).max()))
        worst["largest state"] = max(worst["largest state"], float(np.abs(kernel_state).max()))
    return worst


def test_twin_matches_kernel_within_1e9_with_delay_lag_and_random_drones() -> None:
    worst = _fly_both(n_configs=9, per_config=12, steps=300)
    assert worst["state"] < 1e-9 and worst["motors"] < 1e-9, worst
    assert worst["obs"] < 1e-6, worst  # the kernel rounds observations to float32
    assert worst["largest state"] > 1.0 and worst["clipped"] > 0.01  # the drones flew, into the limits


@pytest.mark.slow
def test_twin_matches_kernel_within_1e9_over_2000_steps_for_1000_random_drones() -> None:
    worst = _fly_both(n_configs=20, per_config=50, steps=2000, seed=3)
    assert worst["state"] < 1e-9 and worst["motors"] < 1e-9, worst


def test_float32_twin_follows_kernel_to_float32_accuracy() -> None:
    worst = _fly_both(n_configs=3, per_config=8, steps=200, seed=5, dtype=torch.float32)
    assert worst["state"] < 1e-4, worst


def test_delay_in_physics_steps_splits_a_control_period_between_two_commands() -> None:
    # 3 physics steps of 5: each period flies the previous command for 3 steps, then its own for 2.
    config = Quad2DConfig(delay=3 * Quad2DConfig().physics_dt)
    sim, twin = Simulator(config, 1), Twin(config, 1)
    hover = np.zeros((1, 6))
    sim.reset(slice(None), hover, np.zeros((1, 2)))
    s = twin.reset(hover, np.zeros((1, 2)))
    for u in (0.9, 0.1, 0.5):
        action = np.array([[u, 1.0 - u]])
        sim.step(action)
        s, _ = twin.step(s, torch.from_numpy(action))
    assert np.abs(s.state[:6].T.numpy() - sim.states).max() < 1e-12
    assert s.pending[0, :, 0].tolist() == sim.pending_commands()[0, -1].tolist() == [0.5, 0.5]


def _gradcheck_step(twin: Twin, seed: int) -> bool:
    """gradcheck of three control periods: the state after them and the energies, with respect to the
    start (position, velocity, attitude, motors), the pending commands and the actions."""
    rng = np.random.default_rng(seed)
    n = twin.n
    state = torch.tensor(rng.uniform(-1.0, 1.0, (8, n)), dtype=torch.float64)
    state[6:] = torch.tensor(rng.uniform(0.2, 0.8, (2, n)))
    pending = torch.tensor(rng.uniform(0.2, 0.8, (twin.periods, 2, n)), requires_grad=True)
    actions = torch.tensor(rng.uniform(0.1, 0.9, (3, n, 2)), requires_grad=True)  # inside the limits
    state.requires_grad_()
    target = torch.zeros(2, n, dtype=torch.float64)

    def flight(state: torch.Tensor, pending: torch.Tensor, actions: torch.Tensor):
        s = twin.reset(np.zeros((n, 6)), np.zeros((n, 2)))._replace(state=state, pending=pending, target=target)
        energies = []
        for action in actions:
            s, e = twin.step(s, action)
            energies.append(e)
        return s.state, torch.stack(energies), twin.observe(s)

    return torch.autograd.gradcheck(flight, (state, pending, actions), eps=1e-6, atol=1e-8, rtol=1e-6)


def test_twin_gradients_with_delay_and_motor_lag_match_finite_differences() -> None:
    p = QuadParams()
    params = [p, p.scaled(mass=1.05, drag=2.0), p.scaled(thrust_min=0.97, thrust_max=0.97), p.scaled(drag=0.0)]
    dt = Quad2DConfig().physics_dt
    twin = Twin(
        BASE,
        params=params,
        delays=[0.0, 2 * dt, 7 * dt, 24 * dt],
        motor_time_constants=[0.0, 0.02, 0.001, 0.05],
    )
    assert twin.lag and twin.periods == 5
    assert _gradcheck_step(twin, seed=0)


def test_twin_gradients_without_motor_lag_match_finite_differences() -> None:
    dt = Quad2DConfig().physics_dt
    twin = Twin(Quad2DConfig(), n=3, delays=[0.0, 3 * dt, 9 * dt])
    assert not twin.lag
    assert _gradcheck_step(twin, seed=1)


def test_twin_refuses_a_delay_that_is_not_whole_physics_steps() -> None:
    with pytest.raises(ValueError, match="whole number of physics steps"):
        Twin(Quad2DConfig(), delays=[0.0, 0.003])


def test_importing_quad2d_env_does_not_import_torch() -> None:
    code = "import sys, quad2d_env, quad2d_env.simulator; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
