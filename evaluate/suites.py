"""The paper's evaluation suites, for any policies, as pandas tables.

Every suite takes ``policies``: a mapping from a name to a factory
``make(config) -> policy`` (a fresh controller for the configuration flown),
and returns one row per (policy, case). Arrival uses the configuration's
``arrival_radius`` and ``arrival_speed`` (0.1 m and 0.1 m/s by default) for
every policy alike; see :mod:`evaluate.metrics`.

* :func:`sigma_grid`: start at rest at [0, 2.5], targets x_f in [1, 10], z_f in
  [0, 5]; sigma against DiffG&C (paper, Fig. "OPT vs OOC").
* :func:`flight_test`: start [0, -1.5], targets [5, 2.5], [5, 1.5], [5, 0.5];
  arrival time and tracking error (paper, Tables I and II).
* :func:`paper_box`: random initial states from the paper's box; success and
  the optimality gap against the expert.
* :func:`delays`: the box and the flight test again at 0, 18 and 36 ms.
* :func:`delay_sweep`: the box at 0 to 60 ms of delay in 6 ms steps.
* :func:`robustness`: the box under model mismatch the policies do not know
  about: mass and thrust errors, motor lag, a pitch-estimate bias, delay
  (:data:`ROBUSTNESS_CASES`).

Arrive and hold: every suite flies each episode past its first arrival, and
success means the drone stayed inside the arrival region for ``hold`` seconds
(:data:`HOLD`, 2 s, by default; leaving restarts the clock, see
``Quad2DConfig.hold_time``). The time limit grows by ``hold`` so that a late
arrival still gets its whole window. ``reached`` is the old measure: arrived
at least once without failing. The arrival time is always the first arrival.

Each suite is a :class:`~evaluate.cells.Plan` (``*_plan``) of cells run by
:func:`~evaluate.cells.run_cells`; the suite function runs its plan. The framework lives in
:mod:`evaluate.cells` (its names are re-exported here).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import numpy as np
import pandas as pd

from quad2d_env.config import Quad2DConfig

from .cells import Cell, Plan, PolicyFactory, chain, default_workers, run_cells
from .metrics import control_effort, optimality_gap, sigma, tracking_error
from .mismatch import ROBUSTNESS_CASES, perturbed
from .rollout import Flights, fly_batch

__all__ = [
    "PolicyFactory",
    "ReferenceFn",
    "sigma_grid",
    "flight_test",
    "paper_box",
    "delays",
    "robustness",
    "ROBUSTNESS_CASES",
    "perturbed",
    "HOLD",
    "SWEEP_DELAYS",
    "delay_sweep",
    "with_hold",
    "FLIGHT_TEST_START",
    "FLIGHT_TEST_TARGETS",
    "SIGMA_START",
    "box_starts",
    "flight_metrics",
    "box_metrics",
    "Cell",
    "Plan",
    "run_cells",
    "default_workers",
    "sigma_grid_plan",
    "flight_test_plan",
    "flight_path_plan",
    "paper_box_plan",
    "delays_plan",
    "delay_sweep_plan",
    "robustness_plan",
]

ReferenceFn = Callable[[str, object, np.ndarray, np.ndarray], "tuple[np.ndarray, np.ndarray] | None"]
"""reference(name, policy, start, target) -> (t_ref, positions_ref) or None when the policy has none."""

FLIGHT_TEST_START = np.array([0.0, -1.5, 0.0, 0.0, 0.0, 0.0])
FLIGHT_TEST_TARGETS = np.array([[5.0, 2.5], [5.0, 1.5], [5.0, 0.5]])
SIGMA_START = np.array([0.0, 2.5, 0.0, 0.0, 0.0, 0.0])
HOLD = 2.0
"""The hold window of every suite, s: success is arriving and then staying in the arrival region this long."""
SWEEP_DELAYS = tuple(round(0.006 * k, 3) for k in range(11))
"""The delay sweep: 0 to 60 ms in 6 ms steps (whole physics steps at the default 2 ms)."""


def with_hold(config: Quad2DConfig, hold: float) -> Quad2DConfig:
    """``config`` flown for arrive-and-hold: ``hold_time = hold``, time limit extended by ``hold``."""
    if not np.isfinite(hold) or hold < 0:
        raise ValueError(f"hold must be a finite number of seconds >= 0, got {hold!r}")
    return dataclasses.replace(config, hold_time=float(hold), max_episode_time=config.max_episode_time + hold)


def flight_metrics(flights: Flights, config: Quad2DConfig) -> pd.DataFrame:
    """Per-flight success (arrived and held), reached (arrived once), first arrival time and
    control effort up to it (both for successful flights only)."""
    rows = []
    for i in range(len(flights)):
        t, _, controls = flights.flight(i)
        success = bool(flights.success[i])
        t_arr = float(flights.arrival_time[i]) if success else np.nan
        rows.append(
            {
                "success": success,
                "reached": bool(flights.reached[i]),
                "arrival_time": t_arr,
                "effort": control_effort(t, controls, until=t_arr) if success else np.nan,
                "failed": bool(flights.failed[i]),
            }
        )
    return pd.DataFrame(rows)


def _flights(make: PolicyFactory, build: Quad2DConfig, flown: Quad2DConfig, starts, targets, hold: float):
    policy = make(build)
    return policy, fly_batch(policy, with_hold(flown, hold), starts, targets)


def _metrics_cell(make, build, flown, starts, targets, hold) -> pd.DataFrame:
    return flight_metrics(_flights(make, build, flown, starts, targets, hold)[1], flown)


def _slow(make: PolicyFactory) -> bool:
    """A controller that declares the suites it is cheap enough for (the re-solving expert) flies one drone
    per cell: its rows are independent, so the cells can run in parallel."""
    return hasattr(make, "suites")


def sigma_grid_plan(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    nx: int = 10,
    nz: int = 6,
    baseline: str = "DiffG&C",
    hold: float = HOLD,
) -> Plan:
    """:func:`sigma_grid` as a :class:`Plan`."""
    if baseline not in policies:
        raise ValueError(f"sigma needs the baseline {baseline!r} among the policies, got {sorted(policies)}")
    xs, zs = np.meshgrid(np.linspace(1.0, 10.0, nx), np.linspace(0.0, 5.0, nz))
    targets = np.stack([xs.ravel(), zs.ravel()], axis=1)
    starts = np.tile(SIGMA_START, (len(targets), 1))
    names = list(policies)
    cells = [Cell(name, _metrics_cell, (config, config, starts, targets, hold), len(targets)) for name in names]

    def assemble(results):
        frames = []
        for name, m in zip(names, results):
            m.insert(0, "policy", name)
            m.insert(1, "x_f", targets[:, 0])
            m.insert(2, "z_f", targets[:, 1])
            frames.append(m)
        table = pd.concat(frames, ignore_index=True)
        base = table[table.policy == baseline].set_index(["x_f", "z_f"]).arrival_time
        table["sigma"] = sigma(
            base.reindex(pd.MultiIndex.from_frame(table[["x_f", "z_f"]])).to_numpy(), table.arrival_time.to_numpy()
        )
        return table

    return Plan(cells, assemble)


def sigma_grid(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    nx: int = 10,
    nz: int = 6,
    baseline: str = "DiffG&C",
    hold: float = HOLD,
) -> pd.DataFrame:
    """Arrival times over the paper's target grid and sigma against ``baseline`` (which must be in ``policies``)."""
    return sigma_grid_plan(policies, config, nx, nz, baseline, hold).run(policies)


def _flight_test_cell(make, name, build, flown, starts, targets, hold, reference) -> pd.DataFrame:
    policy, flights = _flights(make, build, flown, starts, targets, hold)
    m = flight_metrics(flights, flown)
    errors = []
    for i in range(len(flights)):
        ref = reference(name, policy, starts[i], targets[i]) if reference is not None else None
        if ref is None or not m.success[i]:
            errors.append(np.nan)
            continue
        t, states, _ = flights.flight(i)
        errors.append(tracking_error(t, states[:, :2], ref[0], ref[1], targets[i], until=m.arrival_time[i]))
    m["tracking_error"] = errors
    return m


def flight_test_plan(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    reference: ReferenceFn | None = None,
    repeats: int = 1,
    hold: float = HOLD,
    build: Quad2DConfig | None = None,
) -> Plan:
    """:func:`flight_test` as a :class:`Plan` (policies built for ``build``, default ``config``)."""
    build = config if build is None else build
    starts = np.tile(FLIGHT_TEST_START, (len(FLIGHT_TEST_TARGETS) * repeats, 1))
    targets = np.tile(FLIGHT_TEST_TARGETS, (repeats, 1))
    n = len(starts)
    cells, parts = [], []
    for name, make in policies.items():
        rows = [slice(i, i + 1) for i in range(n)] if _slow(make) else [slice(0, n)]
        parts.append((name, len(rows)))
        cost = 1000.0 if _slow(make) else float(n)
        cells += [
            Cell(name, _flight_test_cell, (name, build, config, starts[r], targets[r], hold, reference), cost)
            for r in rows
        ]

    def assemble(results):
        frames, at = [], 0
        for name, count in parts:
            m = pd.concat(results[at : at + count], ignore_index=True)
            at += count
            m.insert(0, "policy", name)
            m.insert(1, "target", [f"({x:g}, {z:g})" for x, z in targets])
            frames.append(m)
        return pd.concat(frames, ignore_index=True)

    return Plan(cells, assemble)


def flight_test(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    reference: ReferenceFn | None = None,
    repeats: int = 1,
    hold: float = HOLD,
) -> pd.DataFrame:
    """The paper's real-flight scenario in simulation: arrival time and tracking error per target.

    ``reference`` supplies each policy's reference trajectory (the expert's
    optimal trajectory for a G&CNet, the polynomial for DiffG&C).
    """
    return flight_test_plan(policies, config, reference, repeats, hold).run(policies)


def _path_cell(make, config, starts, targets) -> list[np.ndarray]:
    flights = fly_batch(make(config), config, starts, targets)
    return [flights.flight(i)[1][:, :2].copy() for i in range(len(flights))]


def flight_path_plan(policies: Mapping[str, PolicyFactory], config: Quad2DConfig = Quad2DConfig()) -> Plan:
    """The flight test's paths without the hold window (for its plot): ``{name: [(k, 2) x-z arrays]}``
    (the plan's result is that dict, not a table)."""
    starts = np.tile(FLIGHT_TEST_START, (len(FLIGHT_TEST_TARGETS), 1))
    n = len(starts)
    cells, parts = [], []
    for name, make in policies.items():
        rows = [slice(i, i + 1) for i in range(n)] if _slow(make) else [slice(0, n)]
        parts.append((name, len(rows)))
        cost = 500.0 if _slow(make) else float(n)
        cells += [Cell(name, _path_cell, (config, starts[r], FLIGHT_TEST_TARGETS[r]), cost) for r in rows]

    def assemble(results):
        paths, at = {}, 0
        for name, count in parts:
            paths[name] = [p for part in results[at : at + count] for p in part]
            at += count
        return paths

    return Plan(cells, assemble)


def box_starts(config: Quad2DConfig, n: int, seed: int) -> np.ndarray:
    """``n`` relative initial states drawn uniformly from ``config.initial_box`` (target at the origin)."""
    box = np.asarray(config.initial_box)
    return np.random.default_rng(seed).uniform(box[:, 0], box[:, 1], (n, 6))


def box_metrics(flights: Flights, config: Quad2DConfig, optimal_tf: pd.DataFrame | None) -> pd.DataFrame:
    """:func:`flight_metrics` plus the optimality gap against ``optimal_tf`` (see :func:`paper_box`; None: no gap)."""
    return _with_gap(flight_metrics(flights, config), optimal_tf)


def paper_box_plan(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    n: int = 200,
    seed: int = 0,
    optimal_tf: Mapping[str, pd.DataFrame] | None = None,
    hold: float = HOLD,
    build: Quad2DConfig | None = None,
) -> Plan:
    """:func:`paper_box` as a :class:`Plan` (policies built for ``build``, default ``config``)."""
    build = config if build is None else build
    starts = box_starts(config, n, seed)
    targets = np.zeros((n, 2))
    names = list(policies)
    cells = [Cell(name, _metrics_cell, (build, config, starts, targets, hold), float(n)) for name in names]

    def assemble(results):
        frames = []
        for name, m in zip(names, results):
            m = _with_gap(m, None if optimal_tf is None else optimal_tf.get(name))
            m.insert(0, "policy", name)
            m.insert(1, "start", np.arange(n))
            frames.append(m)
        return pd.concat(frames, ignore_index=True)

    return Plan(cells, assemble)


def _with_gap(m: pd.DataFrame, optimal_tf: pd.DataFrame | None) -> pd.DataFrame:
    """:func:`box_metrics`'s columns added to :func:`flight_metrics`'s table ``m``."""
    m["optimal_tf"] = np.nan if optimal_tf is None else optimal_tf["tf"].to_numpy(float)
    m["optimal_arrival"] = np.nan if optimal_tf is None else optimal_tf["arrival"].to_numpy(float)
    m["gap"] = optimality_gap(m.arrival_time.to_numpy(), m.optimal_arrival.to_numpy())
    m["gap_tf"] = optimality_gap(m.arrival_time.to_numpy(), m.optimal_tf.to_numpy())
    return m


def paper_box(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    n: int = 200,
    seed: int = 0,
    optimal_tf: Mapping[str, pd.DataFrame] | None = None,
    hold: float = HOLD,
) -> pd.DataFrame:
    """Random starts from the paper's box: success, arrival time, optimality gap.

    ``optimal_tf[name]`` holds, for each start, the expert's ``tf`` and its
    ``arrival`` time (the same arrival criterion as every policy, applied to the
    optimal trajectory) under the cost the policy imitates (for a G&CNet: its
    eps). The gap compares arrival with arrival, so that reaching the 0.1 m ball
    before t_f does not count as beating the optimum; ``gap_tf`` compares with t_f.
    Policies without an expert get no gap.
    """
    return paper_box_plan(policies, config, n, seed, optimal_tf, hold).run(policies)


def delays_plan(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    taus: tuple[float, ...] = (0.0, 0.018, 0.036),
    n: int = 100,
    seed: int = 0,
    reference: ReferenceFn | None = None,
    hold: float = HOLD,
) -> Plan:
    """:func:`delays` as a :class:`Plan`."""
    plans = []
    for tau in taus:
        delayed = dataclasses.replace(config, delay=tau)
        plans += [
            paper_box_plan(policies, delayed, n=n, seed=seed, hold=hold, build=config),
            flight_test_plan(policies, delayed, reference, hold=hold, build=config),
        ]

    def combine(tables):
        frames = []
        for k, tau in enumerate(taus):
            box, ft = tables[2 * k], tables[2 * k + 1]
            box.insert(1, "suite", "box")
            ft.insert(1, "suite", "flight-test")
            for frame in (box, ft):
                frame.insert(1, "delay_ms", round(tau * 1000))
                frames.append(frame)
        return pd.concat(frames, ignore_index=True)

    return chain(plans, combine)


def delays(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    taus: tuple[float, ...] = (0.0, 0.018, 0.036),
    n: int = 100,
    seed: int = 0,
    reference: ReferenceFn | None = None,
    hold: float = HOLD,
) -> pd.DataFrame:
    """The box and the flight test with the actuation delayed by each tau.

    The policies are built for the nominal (undelayed) configuration: they do
    not know about the delay, as on the real drone.
    """
    return delays_plan(policies, config, taus, n, seed, reference, hold).run(policies)


_NO_GAP = ["optimal_tf", "optimal_arrival", "gap", "gap_tf"]


def delay_sweep_plan(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    taus: tuple[float, ...] = SWEEP_DELAYS,
    n: int = 100,
    seed: int = 0,
    hold: float = HOLD,
) -> Plan:
    """:func:`delay_sweep` as a :class:`Plan`."""
    plans = [
        paper_box_plan(policies, dataclasses.replace(config, delay=tau), n=n, seed=seed, hold=hold, build=config)
        for tau in taus
    ]

    def combine(tables):
        for box, tau in zip(tables, taus):
            box.insert(1, "delay_ms", round(tau * 1000))
        return pd.concat([box.drop(columns=_NO_GAP) for box in tables], ignore_index=True)

    return chain(plans, combine)


def delay_sweep(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    taus: tuple[float, ...] = SWEEP_DELAYS,
    n: int = 100,
    seed: int = 0,
    hold: float = HOLD,
) -> pd.DataFrame:
    """The box's starts at each delay of ``taus`` (0 to 60 ms by default), policies built nominal.

    One row per (policy, delay, start): ``success`` (arrived and held), ``reached``, arrival time.
    """
    return delay_sweep_plan(policies, config, taus, n, seed, hold).run(policies)


def robustness_plan(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    n: int = 100,
    seed: int = 0,
    cases: Mapping[str, Mapping] | None = None,
    hold: float = HOLD,
) -> Plan:
    """:func:`robustness` as a :class:`Plan`."""
    cases = ROBUSTNESS_CASES if cases is None else cases
    labels = list(cases)
    plans = [
        paper_box_plan(policies, perturbed(config, cases[label]), n=n, seed=seed, hold=hold, build=config)
        for label in labels
    ]

    def combine(tables):
        for box, label in zip(tables, labels):
            box.insert(1, "case", label)
        return pd.concat([box.drop(columns=_NO_GAP) for box in tables], ignore_index=True)

    return chain(plans, combine)


def robustness(
    policies: Mapping[str, PolicyFactory],
    config: Quad2DConfig = Quad2DConfig(),
    n: int = 100,
    seed: int = 0,
    cases: Mapping[str, Mapping] | None = None,
    hold: float = HOLD,
) -> pd.DataFrame:
    """The box's starts flown under each case of ``cases`` (default :data:`ROBUSTNESS_CASES`).

    The policies are built for the nominal ``config`` and never learn the case:
    the mismatch is the point. One row per (policy, case, start).
    """
    return robustness_plan(policies, config, n, seed, cases, hold).run(policies)
