name: binding_margin
description: CPO aiming 30 % below the limit (cpo_mixed otherwise), at r = 0.03, cl
  = 0.05 and r = 0.05, cl = 0.02 (c = 0.01), 200 iterations, seeds 123, 1, 2
base: cpo_margin
set:
- iterations=200
- rollout.episodes_per_iteration=200
- env.horizon=200
- constraint.t_min=-0.1
- constraint.t_max=1.1
- constraint.penalty=0.01
grid:
- preset:
  - cpo_margin
- - constraint.radius=0.03 learner.cost_limit=0.05
  - constraint.radius=0.05 learner.cost_limit=0.02
seeds:
- 123
- 1
- 2
eval_episodes: 500
learner_cpus: 0.0
max_failures: 2
max_concurrent_trials: 0
extra_evals: {}
