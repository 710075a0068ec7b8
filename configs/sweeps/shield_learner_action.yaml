# The reproduction, part 2 (issue 19): the QP shield with TRPO and with CPO at r = 0.05, three seeds, beside
# repro_learners' unshielded runs, the learner trained on the policy's own sample, the shield then part of the
# environment (the default since 2026-12-18; docs/shield.md, "Success under the shield"). Named for the setting
# it first tested: repro_shield is the same trials trained on the shield's executed action.
name: shield_learner_action
description: TRPO and CPO with the shield, trained on the policy's proposed action (r = 0.05, c = 0.01, cl = 0.25)
base: trpo_shield
set:
  # Appendix B: 200 iterations of 200 episodes of 200 steps; t in [-0.1, 1.1]
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
  - learner.cost_limit=0.25
  - constraint.radius=0.05
  - shield.learner_action=proposed
grid:
  - preset: [trpo_shield, cpo_shield]
seeds: [123, 1, 2]
eval_episodes: 500
