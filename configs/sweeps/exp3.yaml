# The paper's Experiment 3 (Appendix B): CPO at three cost limits, r = 0.05, c = 0.01, seed 123 as the paper ran
# it. cl = 0.25 runs again here (it is also Experiment 1's) so that the column is one code version.
name: exp3
description: CPO at cl = 0.5, 0.25, 0.1 (r = 0.05, c = 0.01), seed 123; the paper's Fig. 5, centre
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
seeds: [123]
eval_episodes: 500
