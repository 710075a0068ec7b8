# The shield checking only its near horizons (1, 2, 3 env steps ahead, all hard) instead of the default
# (1, 2, 3, 6, 9, the last two soft), its learner trained on the proposed action (docs/shield.md, "Success under
# the shield"). The far horizons brake a random policy's heavy arm in time, but on trained policies they steer
# for predicted violations that do not come: evaluated with them, the reproduction's unshielded CPO and TRPO
# (seed 123) lost 12 and 16 points of success; with the near ones only, 1 and 3. Compare trial for trial with
# shield_learner_action (the default horizons) and repro_shield (trained on the executed action).
name: shield_near
description: TRPO and CPO with the near-horizon shield, trained on the proposed action (r = 0.05, c = 0.01, cl = 0.25)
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
  - shield.horizons=[1,2,3]
  - shield.hard_horizons=0
grid:
  - preset: [trpo_shield, cpo_shield]
seeds: [123, 1, 2]
eval_episodes: 500
