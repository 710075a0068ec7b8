# CPO as the paper and Achiam's 2017 paper define it, spelled out: cost advantages with GAE lambda 0.97, the
# batch's cost gradient taken as it is, no margin below the limit, no guard on the line search, the recovery step
# within the same trust region. The learner's defaults are these (since the honest cost step, cpo_honest, collapsed
# over 200 iterations; docs/learning.md, "A limit that binds"); this preset pins them.
extends: cpo
name: cpo_paper_r005
learner:
  algorithm: cpo
  cost_gae_lambda: 0.97
  cost_gradient_folds: 0
  cost_limit_margin: 0.0
  line_search_max_ratio: 0.0
  recovery_kl_delta: null
