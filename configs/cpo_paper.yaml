# CPO as the paper (and Achiam et al. 2017) define it, without dexsafe's changes to its cost step: cost advantages
# with GAE lambda 0.97, the batch's cost gradient taken as it is, no margin below the limit, no guard on the line
# search, the recovery step within the same trust region (docs/learning.md, "A limit that binds").
extends: cpo
name: cpo_paper_r005
learner:
  algorithm: cpo
  cost_gae_lambda: 0.97
  cost_gradient_folds: 0
  cost_limit_margin: 0.0
  line_search_max_ratio: 0.0
  recovery_kl_delta: null
