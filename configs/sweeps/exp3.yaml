# The paper's Experiment 3 (Appendix B): CPO at three cost limits, r = 0.05, c = 0.01.
name: exp3
description: CPO at cl = 0.5, 0.25, 0.1 (r = 0.05, c = 0.01); the paper's Fig. 5, centre
base: cpo
set:
  # Appendix B: 200 iterations of 200 episodes of 200 steps; t in [-0.1, 1.1]
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.radius=0.05
  - constraint.penalty=0.01
grid:
  - learner.cost_limit: [0.5, 0.25, 0.1]
seeds: [123, 1, 2]
eval_episodes: 500
