# CPO for a limit that binds (issue 34): the honest cost step (configs/cpo_honest.yaml: the cost gradient
# cross-fitted on 4 folds, a 20 % margin below the limit, the line-search guard) with cost advantages at the
# paper's GAE lambda 0.97, and an infeasible-recovery step within a trust region of 0.04 instead of 0.01. At
# r = 0.03, cl = 0.05, seed 123 it was under the limit from iteration 29 (without the wider recovery: 43) and over
# it in 4 % of the 170 iterations after, at 0.39 x TRPO's violations in training and 99.6 % evaluation success
# (docs/learning.md, "A wider recovery step").
extends: cpo_honest
name: cpo_binding_r005
learner:
  algorithm: cpo
  cost_gae_lambda: 0.97
  recovery_kl_delta: 0.04
