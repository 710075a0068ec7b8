# CPO for a limit that binds (issue 34), after cpo_mixed: the same step aiming 30 % below the limit instead of 20 %
# (3.5 violations per episode at cl = 0.05), on probation. At r = 0.03, cl = 0.05 it was over the limit in 3 of the
# 161 iterations after seed 1's first under (cpo_mixed's trial: 12), but in 9 of the 18 after seed 2's (the trial:
# 6): those overs come from CPO's recovery, which the margin does not change (docs/learning.md, "cpo_mixed with a
# margin of 30 %"). Its three r = 0.03 trials run on as probes; binding_margin holds them, last in the queue.
extends: cpo_mixed
name: cpo_margin_r005
learner:
  algorithm: cpo
  cost_limit_margin: 0.3
