# TRPO on the Lagrangian (reward advantage minus lambda times the cost advantage, over 1 + lambda), lambda by
# projected gradient ascent on J_C - cl: the Lagrangian baseline of Ray et al. 2019 and OmniSafe.
extends: cpo
name: trpo_lag_r005
learner:
  algorithm: trpo_lag
