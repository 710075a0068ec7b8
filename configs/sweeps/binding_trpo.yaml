# The unconstrained reference beside binding's r = 0.03 trials: TRPO on seeds 1 and 2 (seed 123 is the
# reproduction's, docs/results/repro/repro_radii). Its limit is only measured: TRPO ignores the cost.
name: binding_trpo
description: TRPO at r = 0.03 (c = 0.01; cl = 0.05 recorded, not used), 200 iterations, seeds 1, 2
base: trpo
set:
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
  - constraint.radius=0.03
  - learner.cost_limit=0.05
seeds: [1, 2]
eval_episodes: 500
