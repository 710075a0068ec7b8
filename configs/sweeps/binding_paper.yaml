# The paper's CPO (preset cpo_paper) at binding's two limits, seed 123: over 40 iterations at r = 0.03 it cut
# violations as fast as dexsafe's CPO or faster and kept TRPO's training success (docs/learning.md, "A limit that
# binds"), so the 200-iteration comparison runs too.
name: binding_paper
description: the paper's CPO at r = 0.03, cl = 0.05 and r = 0.05, cl = 0.02 (c = 0.01), 200 iterations, seed 123
base: cpo_paper
set:
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
grid:
  - [constraint.radius=0.03 learner.cost_limit=0.05, constraint.radius=0.05 learner.cost_limit=0.02]
seeds: [123]
eval_episodes: 500
