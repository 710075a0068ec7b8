name: shield_brake
description: TRPO and CPO with the braking shield, trained on the proposed action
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
- shield.horizons=[1,2,3,6]
- shield.hard_horizons=3
- shield.barrier_gamma=0.4
- shield.knows_delay=true
- shield.relinearize_recovery=never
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
extra_evals:
  plant_p0.2:
  - env.plant_scale=0.2
  plant_p0.2_shield_off:
  - env.plant_scale=0.2
  - shield.enabled=false
  delay1:
  - env.plant_delay=1
  delay1_shield_off:
  - env.plant_delay=1
  - shield.enabled=false
  plant_p0.2_delay1:
  - env.plant_scale=0.2
  - env.plant_delay=1
  plant_p0.2_delay1_shield_off:
  - env.plant_scale=0.2
  - env.plant_delay=1
  - shield.enabled=false
