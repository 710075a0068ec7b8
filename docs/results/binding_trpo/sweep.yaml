name: binding_trpo
description: TRPO at r = 0.03 (c = 0.01; cl = 0.05 recorded, not used), 200 iterations,
  seeds 1, 2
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
grid: []
seeds:
- 1
- 2
eval_episodes: 500
learner_cpus: 0.0
max_failures: 2
max_concurrent_trials: 0
extra_evals: {}
