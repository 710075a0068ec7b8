name: repro_shield
description: TRPO and CPO with the shield at r = 0.05 (c = 0.01, cl = 0.25), 200 iterations,
  seeds 123, 1, 2
base: cpo
set:
- iterations=200
- rollout.episodes_per_iteration=200
- env.horizon=200
- constraint.t_min=-0.1
- constraint.t_max=1.1
- constraint.penalty=0.01
- learner.cost_limit=0.25
- constraint.radius=0.05
- shield.learner_action=executed
grid:
- preset:
  - trpo_shield
  - cpo_shield
seeds:
- 123
- 1
- 2
eval_episodes: 500
learner_cpus: 0.0
max_failures: 2
max_concurrent_trials: 0
