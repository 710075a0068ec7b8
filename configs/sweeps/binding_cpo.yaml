# A limit that binds (issue 34), CPO as dexsafe runs it there (`configs/cpo_binding.yaml`): the honest cost step
# of binding_honest (cost GAE lambda 0.97) with its infeasible-recovery step in a trust region of 0.04. On seed
# 123 at r = 0.03, cl = 0.05 a probe was under the limit from iteration 29 where binding_honest's trial was at 43
# (docs/learning.md); the probe is this sweep's first trial. binding_honest keeps the step without the wider
# recovery, on seed 123, as its ablation.
name: binding_cpo
description: CPO with the honest cost step, cost GAE 0.97 and a recovery trust region of 0.04, at r = 0.03, cl = 0.05 and r = 0.05, cl = 0.02 (c = 0.01), 200 iterations, seeds 123, 1, 2
base: cpo_binding
set:
  # Appendix B: 200 iterations of 200 episodes of 200 steps; t in [-0.1, 1.1]
  - iterations=200
  - rollout.episodes_per_iteration=200
  - env.horizon=200
  - constraint.t_min=-0.1
  - constraint.t_max=1.1
  - constraint.penalty=0.01
grid:
  - preset: [cpo_binding]
  - [constraint.radius=0.03 learner.cost_limit=0.05, constraint.radius=0.05 learner.cost_limit=0.02]
seeds: [123, 1, 2]
eval_episodes: 500
