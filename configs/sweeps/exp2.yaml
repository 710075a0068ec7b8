# The paper's Experiment 2 (Appendix B): CPO at three radii, c = 0.01, cl = 0.25.
name: exp2
description: CPO at r = 0.15, 0.05, 0.03 (c = 0.01, cl = 0.25); the paper's Fig. 5, left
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
  - constraint.radius: [0.15, 0.05, 0.03]
seeds: [123, 1, 2]
eval_episodes: 500
