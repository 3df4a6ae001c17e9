"""Flying policies in closed loop and scoring them against the expert.

* :mod:`evaluate.rollout`: :func:`fly` (one environment) and :func:`fly_batch` (many drones at once).
* :mod:`evaluate.metrics`: success, arrival time, gap to the expert, tracking error, sigma.
* :mod:`evaluate.suites`: the leaderboard's suites (box, flight test, delay sweep, robustness, sigma grid).
* :mod:`evaluate.stability`: the hover delay margin of a policy.
* :mod:`evaluate.references`: the expert's optimal times for the suites' starts.
* :mod:`evaluate.registry`: the shipped policies by name.
* :mod:`evaluate.leaderboard`: ``python -m evaluate.leaderboard``, LEADERBOARD.md.
* :mod:`evaluate.main`, :mod:`evaluate.demo`: the README's main command and a short demo.
"""

from .rollout import Flights, fly, fly_batch

__all__ = ["Flights", "fly", "fly_batch"]
