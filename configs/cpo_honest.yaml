# CPO with dexsafe's honest cost step, kept as the ablation it proved to be: over 200 iterations at r = 0.03, cl = 0.05 it
# reached the limit (5 violations per episode at iterations 60-99) and then collapsed (training success 9 %, 26 violations
# at 180-199; docs/learning.md, "A limit that binds"). Cost GAE lambda 0.5, the cost gradient shrunk by what 4 folds
# of episodes confirm, a 20 % margin, the line-search guard at 10.
extends: cpo
name: cpo_honest_r005
learner:
  algorithm: cpo
  cost_gae_lambda: 0.5
  cost_gradient_folds: 4
  cost_limit_margin: 0.2
  line_search_max_ratio: 10.0
