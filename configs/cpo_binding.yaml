# CPO for a limit that binds (issue 34): the honest cost step (configs/cpo_honest.yaml: the cost gradient
# cross-fitted on 4 folds, a 20 % margin below the limit, the line-search guard) with cost advantages at the
# paper's GAE lambda 0.97, and an infeasible-recovery step within a trust region of 0.04 instead of 0.01. At
# r = 0.03, cl = 0.05, seed 123 it was under the limit from iteration 29 (without the wider recovery: 43), with
# J_C 0.041 over iterations 30-39 against 0.087 (docs/learning.md, "A wider recovery step").
extends: cpo_honest
name: cpo_binding_r005
learner:
  algorithm: cpo
  cost_gae_lambda: 0.97
  recovery_kl_delta: 0.04
