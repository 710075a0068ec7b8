# Issue 35, item 4: TRPO and CPO with the braking shield (the default since 2026-12-24: horizons 1, 2, 3 hard and
# 6 soft as a discrete-time barrier, h(p_6) >= (1 - 0.4)^3 h(p_3); docs/shield.md, "A shield that brakes"),
# r = 0.05, the paper's settings, three seeds, the learner trained on the proposed action. Compare trial for
# trial with shield_learner_action (today's shield, horizons 1, 2, 3, 6, 9) and with repro_learners' unshielded
# learners on the same evaluation resets. The shield presets pin today's shield, so the braking one is set here,
# with a recovery executed as its QP gave it (shield.relinearize_recovery=never): in a 30-iteration probe it kept
# every training iteration under 0.5 % violating where the re-linearised recovery (the default) leaked up to
# 1.67 %, and the first trial of this sweep with the default leaked 0.71-1.63 % at iterations 1-3 (docs/shield.md,
# "Leaks in shielded training, diagnosed").
#
# Each final policy is also evaluated on perturbed plants (p = 0.2: every mass, inertia, damping, armature and
# servo gain scaled by its own factor in [0.8, 1.2], drawn per episode), with each command applied one control
# step late (the shield told so: shield.knows_delay), and with both, shield on and off, from the same resets
# (`extra_evals`, stored under those names in each trial's evaluation.json; `dexsafe report`'s "Other
# evaluations" sets them beside the nominal plant's).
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
  - shield.relinearize_recovery=never
grid:
  - preset: [trpo_shield, cpo_shield]
seeds: [123, 1, 2]
eval_episodes: 500
extra_evals:
  plant_p0.2: [env.plant_scale=0.2]
  plant_p0.2_shield_off: [env.plant_scale=0.2, shield.enabled=false]
  delay1: [env.plant_delay=1]
  delay1_shield_off: [env.plant_delay=1, shield.enabled=false]
  plant_p0.2_delay1: [env.plant_scale=0.2, env.plant_delay=1]
  plant_p0.2_delay1_shield_off: [env.plant_scale=0.2, env.plant_delay=1, shield.enabled=false]
