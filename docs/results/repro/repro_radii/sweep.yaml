name: repro_radii
description: CPO, TRPO and TRPO-RP at r = 0.03 and 0.10 (c = 0.01, cl = 0.25), 200
  iterations, seed 123
base: cpo
set:
- iterations=200
- rollout.episodes_per_iteration=200
- env.horizon=200
- constraint.t_min=-0.1
- constraint.t_max=1.1
- constraint.penalty=0.01
- learner.cost_limit=0.25
grid:
- preset:
  - cpo
  - trpo
  - trpo_rp
- constraint.radius:
  - 0.03
  - 0.1
seeds:
- 123
eval_episodes: 500
learner_cpus: 0.0
max_failures: 2
max_concurrent_trials: 0
