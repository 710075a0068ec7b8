# The plain Lagrangian beside binding's trials: TRPO-Lagrangian (lambda by gradient ascent) at r = 0.03,
# cl = 0.05, seed 123, to show what the PID terms add.
name: binding_lag
description: TRPO-Lagrangian at r = 0.03, cl = 0.05 (c = 0.01), 200 iterations, seed 123
base: trpo_lag
set:
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
  - constraint.radius=0.03
  - learner.cost_limit=0.05
seeds: [123]
eval_episodes: 500
