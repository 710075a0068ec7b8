# CPO for a limit that binds (issue 34), after cpo_mixed: the same step aiming 30 % below the limit instead of 20 %
# (3.5 violations per episode at cl = 0.05), on probation. At r = 0.03, cl = 0.05, over the 25 iterations after the
# first under (38-63), seed 1 was over the limit in 1 where cpo_mixed's trial was in 8; seed 2, from its first
# under at 51, in 9 of 12 where the trial was in 6 (docs/learning.md, "cpo_mixed with a margin of 30 %"). Its
# three r = 0.03 trials run on as probes; binding_margin holds them, last in the queue.
extends: cpo_mixed
name: cpo_margin_r005
learner:
  algorithm: cpo
  cost_limit_margin: 0.3
