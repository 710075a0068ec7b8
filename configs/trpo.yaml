# Experiment 1 baseline: TRPO, which ignores the cost (it is still measured).
extends: cpo
name: trpo_r005
learner:
  algorithm: trpo
