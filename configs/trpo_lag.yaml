# TRPO on the Lagrangian (reward advantage minus lambda times the cost advantage, over 1 + lambda), lambda by
# projected gradient ascent on J_C - cl: the Lagrangian baseline of Ray et al. 2019 and OmniSafe.
extends: cpo
name: trpo_lag_r005
learner:
  algorithm: trpo_lag
  # as probed at the binding limit (docs/learning.md): cost advantages at GAE lambda 0.5, a 20 % margin below the
  # limit, the cost gradient's folds for an honest predicted change of J_C (the step itself does not use it), the guard
  cost_gae_lambda: 0.5
  cost_limit_margin: 0.2
  cost_gradient_folds: 4
  line_search_max_ratio: 10.0
