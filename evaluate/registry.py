"""Named controllers for the leaderboard, one registry keyed by task: name -> factory(config) -> policy.

:func:`available_policies` ``(models, task=...)`` lists the controllers the project ships for
a task of :data:`TASKS`: ``"target"`` (``Quad2DTarget-v0``: fly to a point and stop) or
``"course"`` (``Quad2DWaypoints-v0``: through a course's gates to its stop; the policies
take the env's info, :mod:`policies.course_tracking`). :func:`make_factories` picks names
from it. :func:`course_factories` is ``available_policies(models, task="course")``, kept for
its callers.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import resources
from pathlib import Path

from policies.cascaded_pd import CascadedPD
from policies.diffgc import DiffGC
from policies.gcnet import GCNetPolicy, model_files
from quad2d_env.config import Quad2DConfig

__all__ = [
    "MODELS",
    "IMITATION_MODELS",
    "GOAL_GCNET",
    "BATCHED_PPO",
    "PLAN_RADIUS",
    "shipped_gcnet",
    "TASKS",
    "available_policies",
    "make_factories",
    "course_factories",
]

TASKS = ("target", "course")
"""The tasks the registry holds controllers for (see the module docstring)."""

MODELS = Path(str(resources.files("policies").joinpath("models")))
"""Where the shipped models live: G&CNets (``gcnet_eps0.2``, ``gcnet_eps0.5``), the imitation
baselines (:data:`IMITATION_MODELS`) and RL runs (``ppo/``, ``sac/``)."""

IMITATION_MODELS = (
    ("bc_imitation_eps0.2", "BC-imitation(eps=0.2)"),
    ("dagger_eps0.2", "DAgger(eps=0.2)"),
    # The learner flew its rounds under 36 ms delay and +-5% mass; nominal labels.
    ("dagger_robust_eps0.2", "DAgger-robust(eps=0.2)"),
    # Rounds under 0, 18 and 36 ms delay (+-5% mass); labels for where each command lands.
    ("dagger_delay_eps0.2", "DAgger-delay(eps=0.2)"),
)
"""The imitation baselines, (file prefix in :data:`MODELS`, leaderboard name); docs/imitation_runs.md."""

BATCHED_PPO = "ppo_batched"
"""File prefix in :data:`MODELS` of the batched PPO actor (``python -m train.ppo_batched``, a network file)."""
GOAL_GCNET = "gcnet_goal_eps0.2"
"""File prefix in :data:`MODELS` of the goal-conditioned G&CNet (the state and the velocity to arrive with)."""
PLAN_RADIUS = 0.3
"""m: the goal-conditioned G&CNet's expert pass points lie this far from the gates' centres, at most."""


def shipped_gcnet(eps: float, models: Path = MODELS) -> Path:
    """Path prefix of the shipped G&CNet trained at ``eps``."""
    return models / f"gcnet_eps{eps:g}"


def available_policies(models: Path = MODELS, *, task: str = "target") -> dict[str, Callable[[Quad2DConfig], object]]:
    """Every controller the project ships for ``task`` (one of :data:`TASKS`), by leaderboard name;
    the models are read from ``models``."""
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    return _course_controllers(models) if task == "course" else _target_controllers(models)


def _target_controllers(models: Path) -> dict[str, Callable[[Quad2DConfig], object]]:
    """The ``"target"`` task's controllers (``Quad2DTarget-v0``)."""
    out: dict[str, Callable[[Quad2DConfig], object]] = {}
    for eps in (0.2, 0.5):
        path = shipped_gcnet(eps, models)
        if model_files(path)[0].is_file():
            out[f"G&CNet(eps={eps:g})"] = _ignoring_config(_gcnet, path, f"G&CNet(eps={eps:g})")
    # Baselines trained with imitation (behaviour cloning, DAgger) and SB3 (PPO, SAC), when shipped.
    for prefix, label in IMITATION_MODELS:
        path = models / prefix
        if (models / f"{prefix}.safetensors").is_file():
            out[label] = _ignoring_config(_imitation, path, label)
    for algo in ("ppo", "sac"):
        run = models / algo
        if (run / "model.zip").is_file():
            out[algo.upper()] = _ignoring_config(_rl, run, algo.upper())
    if (models / f"{BATCHED_PPO}.json").is_file():  # python -m train.ppo_batched's actor, when shipped
        out["PPO-batched"] = _ignoring_config(_batched_ppo, models / BATCHED_PPO, "PPO-batched")
    out["DiffG&C"] = lambda cfg: DiffGC(cfg)
    out["cascaded-PD"] = lambda cfg: CascadedPD(cfg.params)
    out["expert(eps=0.2)"] = _ExpertFactory(0.2)
    return out


def _ignoring_config(load: Callable[[Path, str], object], path: Path, label: str) -> Callable[[Quad2DConfig], object]:
    """A factory that loads ``load(path, label)`` whatever the config."""
    return lambda cfg: load(path, label)


def _gcnet(path: Path, label: str) -> GCNetPolicy:
    return GCNetPolicy.load(path, label)


def _imitation(path: Path, label: str):
    from policies.imitation_policy import ImitationPolicy

    return ImitationPolicy.load(path, label)


def _batched_ppo(path: Path, label: str):
    from policies.ppo_batched import load_batched_policy

    return load_batched_policy(path, label)


def _rl(run: Path, label: str):
    from policies.rl_runs import load_rl_policy

    return load_rl_policy(run, label)


class _ExpertFactory:
    """The expert at ``eps`` for a config."""

    # Re-solving the optimal-control problem at every step (about 20 ms) is too slow
    # for hundreds of flights; the expert flies the flight test only.
    suites = ("flight-test",)

    def __init__(self, eps: float) -> None:
        self.eps = eps

    def __call__(self, cfg: Quad2DConfig):
        from expert.policy import BatchExpertPolicy

        return BatchExpertPolicy(self.eps, config=cfg)


def make_factories(
    names: list[str] | None, models: Path = MODELS, *, task: str = "target"
) -> dict[str, Callable[[Quad2DConfig], object]]:
    """The factories of ``task`` for ``names`` (all available when None); unknown names raise ValueError."""
    available = available_policies(models, task=task)
    if names is None:
        return available
    unknown = [n for n in names if n not in available]
    if unknown:
        raise ValueError(f"unknown policies {unknown}; available: {sorted(available)}")
    return {n: available[n] for n in names}


def course_factories(models: Path = MODELS) -> dict[str, Callable[[Quad2DConfig], object]]:
    """``available_policies(models, task="course")``: the name its callers (the leaderboard) use."""
    return available_policies(models, task="course")


def _course_controllers(models: Path) -> dict[str, Callable[[Quad2DConfig], object]]:
    """The ``"course"`` task's controllers (``Quad2DWaypoints-v0`` courses), by name.

    * ``G&CNet(eps=0.2), gate to gate``: the shipped network flown to each waypoint in turn,
      stopping at each (its goal inputs, added with zero weights, ignore the pass velocity);
    * the goal-conditioned G&CNet (:data:`GOAL_GCNET`, when shipped) with the multi-phase
      expert's pass points and velocities (planned once per course) and with the closed form (no solver);
    * ``PPO (course)``: SB3 PPO trained on the course environment (``policies/models/ppo_course``), when shipped;
    * ``DiffG&C``: multi-segment minimum snap through the waypoints.
    """
    import numpy as np

    from policies.diffgc_course import DiffGCCourse
    from policies.gcnet import add_goal_inputs, load_gcnet
    from policies.waypoint_policy import ClosedFormPassVelocities, WaypointPolicy

    out: dict[str, Callable[[Quad2DConfig], object]] = {}

    def closed_form(cfg: Quad2DConfig) -> Callable:
        return lambda course: ClosedFormPassVelocities(course, cfg.params)

    shipped = shipped_gcnet(0.2, models)
    if model_files(shipped)[0].is_file():
        gate_to_gate = GCNetPolicy(add_goal_inputs(load_gcnet(shipped), np.zeros((1, 2))), "G&CNet(eps=0.2)")
        out["G&CNet(eps=0.2), gate to gate"] = lambda cfg: WaypointPolicy(gate_to_gate, closed_form(cfg), dt=cfg.dt)
    path = models / GOAL_GCNET
    if model_files(path)[0].is_file():
        from expert.course_policy import expert_planner

        network = GCNetPolicy.load(path, "G&CNet-goal(eps=0.2)")
        # One factory for every delay flown: each course is solved once. The passes are planned 0.2 m
        # inside the gates' 0.5 m, the network's margin, as the training data was (expert.course_data).
        planner = expert_planner(0.2, plan_radius=PLAN_RADIUS)
        out["G&CNet-goal(eps=0.2) + expert pass velocities"] = lambda cfg: WaypointPolicy(network, planner, dt=cfg.dt)
        out["G&CNet-goal(eps=0.2) + closed-form pass velocities"] = lambda cfg: WaypointPolicy(
            network, closed_form(cfg), dt=cfg.dt
        )
    ppo_course = models / "ppo_course"
    if (ppo_course / "model.zip").is_file():
        out["PPO (course)"] = _ignoring_config(_rl, ppo_course, "PPO (course)")
    out["DiffG&C"] = lambda cfg: DiffGCCourse(cfg)
    return out
