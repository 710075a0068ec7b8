# The paper's Experiment 1 (Appendix B): CPO against TRPO and TRPO-RP at three radii, c = 0.01, cl = 0.25.
name: exp1
description: CPO, TRPO and TRPO-RP at r = 0.10, 0.05, 0.03 (c = 0.01, cl = 0.25); the paper's Fig. 3 and 4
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
grid:
  - preset: [cpo, trpo, trpo_rp]
  - constraint.radius: [0.10, 0.05, 0.03]
seeds: [123, 1, 2]
eval_episodes: 500
