# Experiment 1 baseline: TRPO on the cost-penalised reward r - c.
extends: cpo
name: trpo_rp_r005
learner:
  algorithm: trpo_rp
