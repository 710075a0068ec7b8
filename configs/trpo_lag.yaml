# TRPO on the Lagrangian (reward advantage minus lambda times the cost advantage, over 1 + lambda), lambda by
# projected gradient ascent on J_C - cl: the Lagrangian baseline of Ray et al. 2019 and OmniSafe.
extends: cpo
name: trpo_lag_r005
learner:
  algorithm: trpo_lag
  # the cost settings probed at the binding limit (docs/learning.md), except the cost advantages' GAE lambda: at 0.5
  # trpo_pid collapsed at r = 0.03, cl = 0.05 (its multiplier rose to 42, 0.6 % evaluation success); at the paper's
  # 0.97 it held the limit from iteration 60 on. A 20 % margin below the limit, the cost gradient's folds for an
  # honest predicted change of J_C (the step itself does not use it), the guard
  cost_gae_lambda: 0.97
  cost_limit_margin: 0.2
  cost_gradient_folds: 4
  line_search_max_ratio: 10.0
