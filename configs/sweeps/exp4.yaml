# The paper's Experiment 4 (Appendix B): CPO at three penalties, the cost limit scaled with them, r = 0.05,
# seed 123 as the paper ran it. (c, cl) = (0.01, 0.25) is exp3's cl = 0.25 trial: the report takes it from there.
name: exp4
description: CPO at (c, cl) = (10, 250) and (0.1, 2.5) (r = 0.05), seed 123; the paper's Fig. 5, right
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
  - constraint.penalty: [10, 0.1]
    learner.cost_limit: [250, 2.5]
seeds: [123]
eval_episodes: 500
