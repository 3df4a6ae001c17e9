"""Batched PPO on the native ``Quad2DTarget-v0`` batch (``python -m train.ppo_batched``).

* :mod:`train.batched.settings`: every choice of a run (reward, discount, horizon, learner), recorded;
* :mod:`train.batched.learner`: the networks, the ``(T, N)`` rollout, GAE and the PPO update;
* :mod:`train.batched.select`: validation flights, checkpoint selection, the gap to the optimum;
* :mod:`train.batched.run`: the loop, checkpoints and resuming, the shipped policy and summary.

What the choices rest on (short runs on 2 shared cores, 1 torch thread, load 4-9; the
recipe ``recipes/ppo_batched.toml`` states each):

* Throughput. The update, not the env, is the cost: at 4096 drones a 16-decision rollout takes
  0.1-0.3 s and its 5 x 16 minibatch epochs 1.3-4 s. So each decision is held 4 control periods
  (40 ms: four env steps per network evaluation and per gradient sample), the hidden layers are
  ReLU (forward and backward of a 64x64 MLP pair about 1.8x faster than tanh here; torch.compile
  gained 4-35 % after 12-37 s of compiling, not worth it), and the batch is large. 161k env steps/s
  end to end against SB3's PPO's 7.4k on the same env, 21.8x (benchmarks/bench_rl_throughput.py,
  25 s x 2 interleaved rounds, load 5.2; 40-250k in training runs as the load went from 9 to 3).
* Step size. Adam from 1e-3, adapted once per update to a KL of 0.02 from the rollout's policy.
  A fixed 3e-4 with 12 steps per update moved nothing in 20 M steps (KL 5e-4); adapting per
  minibatch (rl-games) drove the step to its floor within every update of 160 minibatches.
* Reward. The env's (eps 0.2 time and power cost, failure 20) plus the progress term
  (potential shaping, undiscounted). gamma 0.999 per period. A 1 s training hold reached 100 %
  held at 0 and 18 ms (2 s hold, validation starts) after 51 M env steps (620 s of training), median
  arrival 9.0 s, 8.0 s at 61 M; past 70 M steps it arrived in 5.7 s but held 2 s in 1-2 % of flights,
  since nothing after the first second of a hold was ever trained: hence the suites' 2 s hold.
* Short budget, side by side (the recipe but 72 M steps, beside SB3's ``train.rl --algo ppo``, load 5-9):
  validation held 96.5 % at 30.7 M steps (657 s), 99.5 % at 0 and 18 ms at 51.1 M (1095 s, median
  arrival 8.7 s), 99 % at 61.3 M (8.3 s, chosen); SB3 in 1139 s: 2.0 M steps, no arrival yet. The chosen
  checkpoint on the leaderboard's 1000 box starts: held 98.2 / 98.0 % at 0 / 18 ms, median arrival
  8.4 s, median gap to the eps 0.2 optimum 172 / 170 % (the shipped SB3 PPO: 157 %). The targets
  (gap <= 10 %, held >= 99 %) are not reached on this budget; arrival times were still falling
  (11.3, 9.3, 8.7, 8.3 s per 10 M steps) when the budget ended. Late checkpoints can lose the hold at
  one delay (71.6 M: 0 % at 0 ms, 99 % at 18 ms), which is why every checkpoint is kept and compared.
  An entropy bonus of 0.005 tumbled 58 % of the drones at 10 M steps; there is none. A quarter of the
  progress term (``--shaping 0.25 --shaping-near 0.25``, to let the time cost weigh more) found no
  arrival at all in 60 M steps (486 s); the full term found its first at about 30 M.
"""
