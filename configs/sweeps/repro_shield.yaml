# The QP shield with TRPO and with CPO at r = 0.05, the learner trained on the shield's executed action (the
# default until 2026-12-18, when this sweep had run its first trial). That stalled shielded TRPO at 65 % success
# (docs/shield.md, "Success under the shield"); the reproduction's shield trials are now shield_learner_action's,
# trained on the policy's proposed action (the default), and this sweep is their ablation, trial for trial.
# Each shielded policy is evaluated with the shield on and off on the same seeds.
name: repro_shield
description: TRPO and CPO with the shield at r = 0.05 (c = 0.01, cl = 0.25), trained on the executed action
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
  - preset: [trpo_shield, cpo_shield]
seeds: [123, 1, 2]
eval_episodes: 500
