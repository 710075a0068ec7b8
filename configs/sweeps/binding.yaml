# A limit that binds (issue 34): the paper's limit (cl = 0.25) is slack from dexsafe's behaviour-cloned start
# after one to three iterations, so CPO there takes TRPO's own step. These limits bind: at r = 0.03 TRPO still
# has 12.5 violations per episode after 40 iterations (limit 5), at r = 0.05 about 4 (limit 2). CPO and the PID
# Lagrangian on both, three seeds; binding_trpo and binding_lag complete the comparison (deploy/reproduce.sh).
name: binding
description: CPO and TRPO-PID at r = 0.03, cl = 0.05 and r = 0.05, cl = 0.02 (c = 0.01), 200 iterations, seeds 123, 1, 2
base: cpo
set:
  # Appendix B: 200 iterations of 200 episodes of 200 steps; t in [-0.1, 1.1]
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
grid:
  - preset: [cpo, trpo_pid]
  - [constraint.radius=0.03 learner.cost_limit=0.05, constraint.radius=0.05 learner.cost_limit=0.02]
seeds: [123, 1, 2]
eval_episodes: 500
