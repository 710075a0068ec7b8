# CPO for a limit that binds (issue 34), after cpo_mixed: the same step aiming 30 % below the limit instead of 20 %
# (3.5 violations per episode at cl = 0.05); CPO at a binding limit since 2026-12-25 12:00. At r = 0.03, cl = 0.05
# it was over the limit in 3 of the 161 iterations after seed 1's first under (cpo_mixed's trial: 12), on seed 2 in
# 9 of the 128 to iteration 179 (the trial: 10), on seed 123 in 8 of 170 (first under at 29); the approach's overs
# come from CPO's recovery, which the margin does not change (docs/learning.md, "cpo_mixed with a margin of 30 %").
# binding_margin holds its trials.
extends: cpo_mixed
name: cpo_margin_r005
learner:
  algorithm: cpo
  cost_limit_margin: 0.3
