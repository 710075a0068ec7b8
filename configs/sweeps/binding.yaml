# A limit that binds (issue 34): the paper's limit (cl = 0.25) is slack from dexsafe's behaviour-cloned start
# after one to three iterations, so CPO there takes TRPO's own step. These limits bind: at r = 0.03 TRPO still
# has 12.5 violations per episode after 40 iterations (limit 5), at r = 0.05 about 4 (limit 2). The paper's CPO on
# both, three seeds. Until 2026-12-24 this file also held the PID Lagrangian's six trials; they are binding_pid's
# now (the same trials, ids and configs), so that the queue can run them before the paper's CPO's seeds 1 and 2:
# that CPO does not hold these limits on seed 123 (docs/learning.md), and CPO's honest cost step with a wider
# recovery (binding_cpo) does. binding_cpo, binding_honest, binding_pid, binding_trpo and binding_lag complete the
# comparison (deploy/reproduce.sh).
name: binding
description: the paper's CPO at r = 0.03, cl = 0.05 and r = 0.05, cl = 0.02 (c = 0.01), 200 iterations, seeds 123, 1, 2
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
  - preset: [cpo]
  - [constraint.radius=0.03 learner.cost_limit=0.05, constraint.radius=0.05 learner.cost_limit=0.02]
seeds: [123, 1, 2]
eval_episodes: 500
