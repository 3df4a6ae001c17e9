"""Batched PPO on the native ``Quad2DTarget-v0`` batch (``python -m train.ppo_batched``).

* :mod:`train.batched.settings`: every choice of a run (reward, discount, horizon, learner), recorded;
* :mod:`train.batched.learner`: the networks, the ``(T, N)`` rollout, GAE and the PPO update;
* :mod:`train.batched.select`: validation flights, checkpoint selection, the gap to the optimum;
* :mod:`train.batched.run`: the loop, checkpoints and resuming, the shipped policy and summary.
"""
