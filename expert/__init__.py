"""The optimal-control expert of Li et al. (section II.B) and its dataset.

* :mod:`expert.transcription`: a generic Hermite-Simpson transcription (any CasADi model).
* :mod:`expert.quadrotor_ocp`: the paper's problem; :func:`solve_one` solves one and verifies it,
  to rest or (issue 24) to a final velocity, optionally with the final attitude free.
* :mod:`expert.course_ocp`: the multi-phase problem through waypoints; :func:`solve_course`.
* :mod:`expert.retry`: the retry ladder tried before a problem counts as failed.
* :mod:`expert.warmstart`: warm starts from solved trajectories (Bellman tails).
* :mod:`expert.policy`: :class:`ExpertPolicy`, the expert flying the environment.
* :mod:`expert.dataset`: ``python -m expert.dataset``, the paper-scale dataset (Parquet shards).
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
