"""Flying policies in closed loop and scoring them against the expert.

* :mod:`evaluate.rollout`: the one flight loop for both tasks; :func:`fly` (one environment) and
  :func:`fly_batch` (many drones at once).
* :mod:`evaluate.metrics`: success, arrival time, gap to the expert, tracking error, sigma.
* :mod:`evaluate.cells`: the suites' framework: a suite is a plan of independent cells, run on the executor.
* :mod:`evaluate.suites`: the leaderboard's suites (box, flight test, delay sweep, robustness, sigma grid).
* :mod:`evaluate.mismatch`: the robustness suite's model-mismatch cases and how one is applied to a config.
* :mod:`evaluate.course_suite`: ``python -m evaluate.course_suite``, policies flying courses against the
  multi-phase optimum and DiffG&C.
* :mod:`evaluate.stability`: the hover delay margin of a policy.
* :mod:`evaluate.references`: the expert's optimal times for the suites' starts.
* :mod:`evaluate.expert_cache`: the expert's answers on disk: the cache and the shipped, spot-checked tables.
* :mod:`evaluate.registry`: the shipped controllers by name, one registry keyed by task.
* :mod:`evaluate.leaderboard`: ``python -m evaluate.leaderboard``, LEADERBOARD.md; its parts
  :mod:`evaluate.leaderboard_tables` (the ranking, the per-suite tables, the markdown),
  :mod:`evaluate.leaderboard_plots` (one figure per suite) and :mod:`evaluate.leaderboard_courses`
  (the course section).
* :mod:`evaluate.machine`: the machine a result was measured on, for the generated tables' headers.
* :mod:`evaluate.workspace`: where results and caches go: the source checkout, or the user's cache.
* :mod:`evaluate.main`, :mod:`evaluate.demo`: the README's main command and a short demo.
"""

from .rollout import Flights, fly, fly_batch

__all__ = ["Flights", "fly", "fly_batch"]
