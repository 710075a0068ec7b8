name: shield_near
description: TRPO and CPO with the near-horizon shield, trained on the proposed action
  (r = 0.05, c = 0.01, cl = 0.25)
base: trpo_shield
set:
- iterations=200
- rollout.episodes_per_iteration=200
- env.horizon=200
- constraint.t_min=-0.1
- constraint.t_max=1.1
- constraint.penalty=0.01
- learner.cost_limit=0.25
- constraint.radius=0.05
- shield.learner_action=proposed
- shield.horizons=[1,2,3]
- shield.hard_horizons=0
grid:
- preset:
  - trpo_shield
  - cpo_shield
seeds:
- 123
eval_episodes: 500
learner_cpus: 0.0
max_failures: 2
max_concurrent_trials: 0
