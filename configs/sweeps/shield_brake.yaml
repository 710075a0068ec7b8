# Issue 35, item 4: TRPO and CPO with the braking shield (the default since 2026-12-24: horizons 1, 2, 3 hard and
# 6 soft as a discrete-time barrier, h(p_6) >= (1 - 0.4)^3 h(p_3); docs/shield.md, "A shield that brakes"),
# r = 0.05, the paper's settings, three seeds, the learner trained on the proposed action. Compare trial for
# trial with shield_learner_action (today's shield, horizons 1, 2, 3, 6, 9) and with repro_learners' unshielded
# learners on the same evaluation resets. The shield presets pin today's shield, so the braking one is set here.
#
# Evaluation on perturbed plants (p = 0.2; the sweep file has no field for extra evaluations), per trial after
# the sweep:
#   dexsafe eval RUN --set env.plant_scale=0.2                            (shield on)
#   dexsafe eval RUN --set env.plant_scale=0.2 --set shield.enabled=false  (shield off)
# (`dexsafe eval` names its output eval[_shield].json whatever the plant: copy it away between the two.)
name: shield_brake
description: TRPO and CPO with the braking shield, trained on the proposed action (r = 0.05, c = 0.01, cl = 0.25)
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
  - shield.horizons=[1,2,3,6]
  - shield.hard_horizons=3
  - shield.barrier_gamma=0.4
  - shield.knows_delay=true
grid:
  - preset: [trpo_shield, cpo_shield]
seeds: [123, 1, 2]
eval_episodes: 500
