"""The optimal-control expert of Li et al. (section II.B), its datasets and the parallel jobs that make them.

The problem:

* :mod:`expert.transcription`: a generic Hermite-Simpson transcription (any CasADi model).
* :mod:`expert.quadrotor_ocp`: the paper's problem; :func:`solve_one` solves one and verifies it,
  to rest or to a final velocity, optionally with the final attitude free.
* :mod:`expert.course_ocp`: the multi-phase problem through waypoints; :func:`solve_course`.
* :mod:`expert.course_starts`: the warm starts of the course problem, and the choice among them.
* :mod:`expert.multistart`: one problem solved from several starts, the cheapest verified solution kept.
* :mod:`expert.retry`: the retry ladder tried before a problem counts as failed.
* :mod:`expert.warmstart`: warm starts from solved trajectories (Bellman tails).
* :mod:`expert.pd_rollouts`: the cold start's guesses for many problems at once (PD flights in one batch).

The expert flying:

* :mod:`expert.policy`: :class:`ExpertPolicy`, the expert flying the environment.
* :mod:`expert.course_policy`: the gates' pass velocities from the multi-phase expert, planned once per course.

Parallel jobs and data:

* :mod:`expert.executor`: where every parallel job's tasks run: in process, a local process pool, or Ray.
* :mod:`expert.relabel`: optimal controls for many independent states, solved in parallel.
* :mod:`expert.course_data`: expert data on the course distribution (every phase of random courses).
* :mod:`expert.dataset`: ``python -m expert.dataset``, the paper-scale dataset (Parquet shards); split into
  :mod:`expert.dataset_spec` (the spec, the seeded draws, the columns), :mod:`expert.dataset_worker`
  (solving a shard or a library block), :mod:`expert.dataset_executor` (the executor with the run's stop
  signal), :mod:`expert.dataset_run` (the driver: library, shards, manifest), :mod:`expert.dataset_files`
  (atomic writes, the manifest, damaged shards), :mod:`expert.dataset_read` (loading, the split, status)
  and :mod:`expert.dataset_interrupt` (Ctrl-C between two solves).
"""

from .course_ocp import CourseSolution, solve_course
from .policy import ExpertPolicy
from .quadrotor_ocp import (
    ExpertResult,
    FinalCondition,
    QuadrotorOCP,
    Tolerance,
    Verification,
    get_ocp,
    solve_one,
    verify,
)
from .transcription import OCP, Guess, HermiteSimpson, HSSolution
from .warmstart import SolutionLibrary, Trajectory, tail_guess

__all__ = [
    "ExpertPolicy",
    "ExpertResult",
    "QuadrotorOCP",
    "Tolerance",
    "Verification",
    "get_ocp",
    "solve_one",
    "verify",
    "FinalCondition",
    "CourseSolution",
    "solve_course",
    "OCP",
    "Guess",
    "HermiteSimpson",
    "HSSolution",
    "SolutionLibrary",
    "Trajectory",
    "tail_guess",
]
