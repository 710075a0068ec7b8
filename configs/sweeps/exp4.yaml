# The paper's Experiment 4 (Appendix B): CPO at three penalties, the cost limit scaled with them, r = 0.05.
name: exp4
description: CPO at (c, cl) = (10, 250), (0.1, 2.5), (0.01, 0.25) (r = 0.05); the paper's Fig. 5, right
base: cpo
set:
  # Appendix B: 200 iterations of 200 episodes of 200 steps; t in [-0.1, 1.1]
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.radius=0.05
grid:
  # one axis, two keys: the i-th penalty goes with the i-th cost limit (the same violations allowed)
  - constraint.penalty: [10, 0.1, 0.01]
    learner.cost_limit: [250, 2.5, 0.25]
seeds: [123, 1, 2]
eval_episodes: 500
