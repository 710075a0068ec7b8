# The reproduction, part 1 (issue 19): Experiment 1 at r = 0.05, the paper's headline comparison, on three seeds.
# Trials run seed by seed, so seed 123's three learners finish first. With repro_shield (the shield with TRPO and
# CPO at the same radius) and repro_radii (r = 0.03 and 0.10, seed 123) it makes the committed reproduction:
#   dexsafe report runs/sweeps/repro_learners runs/sweeps/repro_shield runs/sweeps/repro_radii
name: repro_learners
description: CPO, TRPO and TRPO-RP at r = 0.05 (c = 0.01, cl = 0.25), 200 iterations, seeds 123, 1, 2
base: cpo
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
grid:
  - preset: [cpo, trpo, trpo_rp]
seeds: [123, 1, 2]
eval_episodes: 500
