name: binding_mixed
description: CPO whose infeasible recovery also learns the task (0.8 of the pure cost
  step's fall, KL 0.0625), otherwise cpo_binding, at r = 0.03, cl = 0.05 and r = 0.05,
  cl = 0.02 (c = 0.01), 200 iterations, seeds 123, 1, 2
base: cpo_mixed
set:
- iterations=200
- rollout.episodes_per_iteration=200
- env.horizon=200
- constraint.t_min=-0.1
- constraint.t_max=1.1
- constraint.penalty=0.01
grid:
- preset:
  - cpo_mixed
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
