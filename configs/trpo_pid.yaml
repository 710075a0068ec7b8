# TRPO with the PID Lagrangian of Stooke, Achiam and Abbeel (2020): lambda = K_P e + K_I sum(e) + K_D rise, from
# e = J_C - cl; the gains are learner.pid_kp, pid_ki, pid_kd (per cost unit: docs/learning.md).
extends: cpo
name: trpo_pid_r005
learner:
  algorithm: trpo_pid
  # as probed at the binding limit (docs/learning.md): cost advantages at GAE lambda 0.5, a 20 % margin below the
  # limit, the cost gradient's folds for an honest predicted change of J_C (the step itself does not use it), the guard
  cost_gae_lambda: 0.5
  cost_limit_margin: 0.2
  cost_gradient_folds: 4
  line_search_max_ratio: 10.0
